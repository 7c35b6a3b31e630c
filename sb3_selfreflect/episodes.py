"""The record an agent keeps of each finished episode."""

from dataclasses import dataclass
from typing import Literal

Decision = Literal["reflect", "rewind"] | None


@dataclass
class EpisodeRecord:
    """
    One finished episode, as the reflection rules see it.

    :param index: 0-based episode number since the model was created
    :param length: number of steps
    :param episode_return: sum of rewards
    :param success: reached the goal: ``info["is_success"]`` when the env gives it, else "terminated
        rather than truncated"
    :param truncated: ended by the time limit rather than by the task
    :param learned: learning was enabled during the episode (a cool-down episode is not)
    :param end_timestep: ``num_timesteps`` of the model when the episode ended
    :param decision: what was done with its learning afterwards: ``"reflect"``, ``"rewind"`` or ``None``
    """

    index: int
    length: int
    episode_return: float
    success: bool
    truncated: bool
    learned: bool
    end_timestep: int
    decision: Decision = None
