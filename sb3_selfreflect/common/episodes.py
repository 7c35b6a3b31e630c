"""The one record of a finished episode, kept by the algorithm, the protocol, the robot and the figures."""

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

Decision = Literal["reflect", "rewind"] | None
Phase = Literal["train", "cooldown"]


def _plain(value: Any) -> Any:
    """A JSON-ready copy of an ``info`` value: numpy arrays become lists, numpy scalars Python ones."""
    if isinstance(value, np.ndarray):
        return [round(float(v), 3) for v in value.ravel()]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def episode_success(info: dict[str, Any], truncated: bool, key: str | None = "is_success") -> bool:
    """
    Whether an episode succeeded, from its last ``info``: the one definition of success that the
    algorithm, the protocol, the robot and the benchmarks share. An episode cut by the step cap
    never succeeded (the paper: "allowed to run for a 500 steps before the episode is considered a
    failure"; a robot that wanders into the goal at the cap without stopping has not arrived); one
    that ended before it succeeded when ``info[key]`` says so, or, when the world gives no such key
    (or ``key`` is ``None``), by ending: terminated, not truncated.

    :param info: the episode's last ``info``
    :param truncated: the episode was ended by the time limit
    :param key: the ``info`` key of success (SB3's ``"is_success"``); ``None``: ending is success
    """
    if truncated:
        return False
    return True if key is None else bool(info.get(key, True))


@dataclass
class EpisodeRecord:
    """
    One finished episode.

    :param index: 0-based episode number (:attr:`number` counts from 1, as the paper does)
    :param length: number of steps
    :param episode_return: sum of rewards
    :param success: reached the goal, as the world reports it (:func:`episode_success` by
        ``info["is_success"]``: in a simulation, ground truth)
    :param truncated: ended by the time limit rather than by the task
    :param learned: learning was enabled during the episode (a cool-down episode is not)
    :param end_timestep: ``num_timesteps`` of the model when the episode ended (``None``: not counted)
    :param decision: what was done with its learning afterwards: ``"reflect"``, ``"rewind"`` or ``None``
    :param end_info: what the world reported at the end that the record keeps (e.g. the ground
        truth ``distance_to_home`` of a simulation), JSON-ready
    :param judged_success: success as the learner judged it, by its own ``success_key``
        (SelfReflectAC's): what its reflection decides by. It differs from :attr:`success` where the
        learner may not read the world's ground truth: a robot that stops where its home test fires
        judged its episode a success, which a false stop was not. ``None``: no learner judged it
        (an episode run outside ``learn``)
    """

    index: int
    length: int
    episode_return: float
    success: bool
    truncated: bool
    learned: bool
    end_timestep: int | None = None
    decision: Decision = None
    end_info: dict[str, Any] = field(default_factory=dict)
    judged_success: bool | None = None

    @property
    def number(self) -> int:
        """The episode's number counted from 1."""
        return self.index + 1

    @property
    def phase(self) -> Phase:
        """``"train"`` for a learning episode, ``"cooldown"`` for one that followed a fixed policy."""
        return "train" if self.learned else "cooldown"

    def to_dict(self) -> dict[str, Any]:
        """The record as JSON-ready fields, with ``episode`` (:attr:`number`) and ``phase`` first."""
        return {"episode": self.number, "phase": self.phase, **asdict(self)}

    @classmethod
    def from_dict(cls, fields: dict[str, Any]) -> "EpisodeRecord":
        """The inverse of :meth:`to_dict`."""
        return cls(**{k: v for k, v in fields.items() if k not in ("episode", "phase")})

    @classmethod
    def from_info(
        cls,
        index: int,
        info: dict[str, Any],
        truncated: bool,
        learned: bool,
        end_timestep: int | None = None,
        keep: Sequence[str] = (),
    ) -> "EpisodeRecord":
        """
        The record of an episode from its last ``info``, which SB3's ``Monitor`` completed with
        ``info["episode"]`` (``"l"`` steps, ``"r"`` return).

        :param index: 0-based episode number
        :param info: the last ``info`` of the episode
        :param truncated: the episode was ended by the time limit
        :param learned: learning was on during the episode
        :param end_timestep: the model's ``num_timesteps`` at the end
        :param keep: the ``info`` keys to keep in :attr:`end_info` (those present)
        """
        return cls(
            index=index,
            length=int(info["episode"]["l"]),
            episode_return=float(info["episode"]["r"]),
            success=episode_success(info, truncated),
            truncated=truncated,
            learned=learned,
            end_timestep=end_timestep,
        ).keep(info, keep)

    def keep(self, info: dict[str, Any], keys: Sequence[str]) -> "EpisodeRecord":
        """
        Keep in :attr:`end_info` those of ``keys`` that the episode's last ``info`` holds, JSON-ready.

        :return: this record
        """
        self.end_info.update({key: _plain(info[key]) for key in keys if key in info})
        return self
