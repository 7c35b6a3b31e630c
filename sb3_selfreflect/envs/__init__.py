"""
Gymnasium worlds for robot navigation. Importing this package registers their ids.

The worlds know nothing of the learning algorithm: use them with any RL library.
"""

from gymnasium.envs.registration import register

from sb3_selfreflect.envs.bullet import direct_client  # noqa: F401  (imports PyBullet without its banner)
from sb3_selfreflect.envs.car.sonar_car import SonarCarEnv
from sb3_selfreflect.envs.grid.grid_homing import GridHomingEnv
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv

register(id="GridHoming-v0", entry_point="sb3_selfreflect.envs.grid.grid_homing:GridHomingEnv", max_episode_steps=100)
register(
    id="VisualHoming-v0", entry_point="sb3_selfreflect.envs.homing.visual_homing:VisualHomingEnv", max_episode_steps=500
)
register(id="SonarCar-v0", entry_point="sb3_selfreflect.envs.car.sonar_car:SonarCarEnv", max_episode_steps=400)
register(
    id="SonarCarUTrap-v0",
    entry_point="sb3_selfreflect.envs.car.sonar_car:SonarCarEnv",
    kwargs={"map": "random_u_trap", "wall_mode": "block"},
    max_episode_steps=400,
)

__all__ = ["GridHomingEnv", "SonarCarEnv", "VisualHomingEnv"]
