"""The one action vocabulary and the exploration walk, shared by the worlds, the robot and the package."""

import numpy as np

from sb3_selfreflect.envs.actions import (
    ACTION_NAMES,
    FORWARD,
    FORWARD_SHARE,
    TURN_LEFT,
    TURN_RIGHT,
    action_name,
    exploration_action,
)
from sb3_selfreflect.envs.nxt.robot import DEFAULT_ACTIONS


def test_names_and_ids_agree() -> None:
    assert (
        [action_name(a) for a in (FORWARD, TURN_LEFT, TURN_RIGHT)] == list(ACTION_NAMES) == ["forward", "left", "right"]
    )
    assert action_name(7) == "action_7"


def test_the_walk_goes_forward_at_its_share_and_always_turns_after_a_bump() -> None:
    rng = np.random.default_rng(0)
    walk = np.array([exploration_action(rng) for _ in range(20_000)])
    assert abs((walk == FORWARD).mean() - FORWARD_SHARE) < 0.01
    assert abs((walk == TURN_LEFT).mean() - (walk == TURN_RIGHT).mean()) < 0.02
    bumped = {exploration_action(rng, bumped=True) for _ in range(200)}
    assert bumped == {TURN_LEFT, TURN_RIGHT}


def test_the_robots_motor_commands_follow_the_vocabulary() -> None:
    forward, left, right = (DEFAULT_ACTIONS[a] for a in (FORWARD, TURN_LEFT, TURN_RIGHT))
    assert forward.left == forward.right > 0
    assert left.left < 0 < left.right and right.right < 0 < right.left  # a left turn drives the right wheel
