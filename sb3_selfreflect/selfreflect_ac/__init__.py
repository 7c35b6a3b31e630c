"""The algorithm: SelfReflectAC, its blended policy, its eligibility traces and self-reflection."""

from sb3_selfreflect.selfreflect_ac.configurations import paper_hyperparameters
from sb3_selfreflect.selfreflect_ac.policies import BlendedPolicy
from sb3_selfreflect.selfreflect_ac.reflection import PaperRule, SelfReflectionCallback
from sb3_selfreflect.selfreflect_ac.selfreflect_ac import SelfReflectAC
from sb3_selfreflect.selfreflect_ac.traces import EligibilityTrace

__all__ = [
    "BlendedPolicy",
    "EligibilityTrace",
    "PaperRule",
    "SelfReflectAC",
    "SelfReflectionCallback",
    "paper_hyperparameters",
]
