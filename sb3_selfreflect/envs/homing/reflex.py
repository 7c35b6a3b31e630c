"""
The robot's reactive behaviour (*Self-reflective Deep Reinforcement Learning*, §II-F): when a move
runs it into something, it backs off and turns away before it takes its next action. Shared by the
simulated world (:class:`sb3_selfreflect.envs.homing.visual_homing.VisualHomingEnv`) and the real robot
(:class:`sb3_selfreflect.envs.nxt.robot.NXTRobotVecEnv`).
"""

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

REFLEX_SIDES: tuple[str, ...] = ("random", "away", "freer")


@dataclass(frozen=True)
class Reflex:
    """
    Back off, then turn in place, after a bump.

    :param backoff: metres driven backwards
    :param turn: degrees turned after backing off
    :param side: which way it turns: ``"random"`` (a coin; needs no sensor), ``"away"`` (away from
        the side of the obstacle it touched: a bumper split in two touch sensors) or ``"freer"``
        (towards the side with more free space: a distance sensor looking left and right)
    """

    backoff: float = 0.05
    turn: float = 90.0
    side: str = "random"

    def __post_init__(self) -> None:
        if not 0 <= self.backoff < math.inf:
            raise ValueError(f"reflex backoff={self.backoff!r} must be a finite number >= 0 metres")
        if not 0 < self.turn <= 180:
            raise ValueError(f"reflex turn={self.turn!r} must lie in (0, 180] degrees")
        if self.side not in REFLEX_SIDES:
            raise ValueError(f"reflex side={self.side!r} is unknown; expected one of {REFLEX_SIDES}")

    @classmethod
    def make(cls, value: "Reflex | dict[str, Any] | None") -> "Reflex | None":
        """
        :param value: a reflex, the keyword arguments of one (as YAML gives them), or None (no reflex)
        :return: the reflex, or None
        """
        if value is None or isinstance(value, Reflex):
            return value
        if not isinstance(value, dict):
            raise ValueError(f"reflex={value!r} must be a Reflex, a dict of its fields or None")
        unknown = set(value) - {"backoff", "turn", "side"}
        if unknown:
            raise ValueError(f"reflex has unknown keys {sorted(unknown)}; expected backoff, turn, side")
        return cls(**value)

    def turn_sign(self, rng: np.random.Generator, rects: np.ndarray, pose: np.ndarray) -> int:
        """
        Which way to turn, by :attr:`side`.

        :param rng: draws the coin of ``"random"`` (the other rules draw nothing)
        :param rects: (n, 4) solid rectangles (xmin, ymin, xmax, ymax) around the robot
        :param pose: (x, y, heading) after backing off
        :return: +1 (left) or −1 (right)
        """
        if self.side == "random":
            return 1 if rng.random() < 0.5 else -1
        if self.side == "away":
            return -1 if obstacle_bearing(rects, pose) > 0 else 1
        left, right = (clearance(rects, pose, side * np.pi / 2) for side in (1, -1))
        return 1 if left >= right else -1


# The reflex the worlds and the robot have unless told otherwise: back off 5 cm, turn 90° to a random side.
DEFAULT_REFLEX = Reflex()


def obstacle_bearing(rects: np.ndarray, pose: np.ndarray) -> float:
    """
    :param rects: (n, 4) solid rectangles
    :param pose: (x, y, heading)
    :return: the bearing of the nearest point of any rectangle from the heading, radians in [−π, π)
        (positive: on the left)
    """
    point = np.asarray(pose[:2], dtype=np.float64)
    nearest = np.clip(point, rects[:, :2], rects[:, 2:])
    dx, dy = (nearest[np.argmin(np.hypot(*(nearest - point).T))] - point).tolist()
    return float((np.arctan2(dy, dx) - pose[2] + np.pi) % (2 * np.pi) - np.pi)


def clearance(rects: np.ndarray, pose: np.ndarray, angle: float) -> float:
    """
    :param rects: (n, 4) solid rectangles; the robot must be outside them all
    :param pose: (x, y, heading)
    :param angle: direction of the ray from the heading, radians
    :return: metres from the robot's centre to the first rectangle along the ray (inf if none)
    """
    direction = np.array([np.cos(pose[2] + angle), np.sin(pose[2] + angle)])
    with np.errstate(divide="ignore", invalid="ignore"):
        low = (rects[:, :2] - np.asarray(pose[:2])) / direction
        high = (rects[:, 2:] - np.asarray(pose[:2])) / direction
    near = np.nanmax(np.minimum(low, high), axis=1)
    far = np.nanmin(np.maximum(low, high), axis=1)
    hit = (far >= near) & (near > 0)
    return float(near[hit].min()) if hit.any() else float("inf")
