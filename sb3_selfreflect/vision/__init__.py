"""
The deep visual features of the paper (§II.E): a patch autoencoder's filters, radial-basis
similarities to goal views (DeepNRB), the home test, and the visual goal that turns a camera world
into the task.
"""

from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.home_test import HomeTest
from sb3_selfreflect.vision.visual_goal import VisualGoal, VisualGoalWrapper, VisualReward

__all__ = ["DeepNRBFeatures", "HomeTest", "VisualGoal", "VisualGoalWrapper", "VisualReward"]
