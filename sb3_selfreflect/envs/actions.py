"""
The one action vocabulary of the homing robots (GridHoming, VisualHoming, the NXT robot and its
twin): action ids, their names, and the random exploration walk of the paper's exploratory run.
"""

import numpy as np

FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2
ACTION_NAMES: tuple[str, ...] = ("forward", "left", "right")
# The exploratory run drives forward more often than it turns, so that it covers the arena.
FORWARD_SHARE = 0.6


def action_name(action: int) -> str:
    """
    :param action: an action id
    :return: its name (``"forward"``, ``"left"``, ``"right"``), or ``"action_<id>"`` beyond them
    """
    return ACTION_NAMES[action] if 0 <= action < len(ACTION_NAMES) else f"action_{action}"


def exploration_action(rng: np.random.Generator, bumped: bool = False) -> int:
    """
    One step of the exploration walk: forward with probability :data:`FORWARD_SHARE`, otherwise a
    turn left or right at random; always a turn after a bump.

    :param rng: the walk's random generator (a bump draws nothing from it for the forward choice)
    :param bumped: the last step hit something
    :return: the action id
    """
    if bumped or rng.random() > FORWARD_SHARE:
        return int(rng.integers(TURN_LEFT, TURN_RIGHT + 1))
    return FORWARD
