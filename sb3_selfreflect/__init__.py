"""sb3-selfreflect: self-reflective deep reinforcement learning for robot navigation, on Stable-Baselines3."""

from sb3_selfreflect.common.episodes import EpisodeRecord
from sb3_selfreflect.selfreflect_ac import (
    BlendedPolicy,
    EligibilityTrace,
    PaperRule,
    SelfReflectAC,
    SelfReflectionCallback,
    paper_hyperparameters,
)

__version__ = "0.2.0"

__all__ = [
    "BlendedPolicy",
    "EligibilityTrace",
    "EpisodeRecord",
    "PaperRule",
    "SelfReflectAC",
    "SelfReflectionCallback",
    "paper_hyperparameters",
]
