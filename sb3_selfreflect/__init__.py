"""sb3-selfreflect: self-reflective deep reinforcement learning for robot navigation, on Stable-Baselines3."""

from sb3_selfreflect.episodes import EpisodeRecord
from sb3_selfreflect.policies import BlendedPolicy
from sb3_selfreflect.reflection import PaperRule, SelfReflectionCallback
from sb3_selfreflect.selfreflect_ac import SelfReflectAC
from sb3_selfreflect.traces import EligibilityTrace

__version__ = "0.1.0"

__all__ = [
    "BlendedPolicy",
    "EligibilityTrace",
    "EpisodeRecord",
    "PaperRule",
    "SelfReflectAC",
    "SelfReflectionCallback",
]
