"""GridHoming-v0: layout checks, the robot's moves and turns, rewards, the oracle, the checkers."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect.envs.actions import FORWARD, TURN_LEFT, TURN_RIGHT
from sb3_selfreflect.envs.grid.grid_homing import GridHomingEnv

NORTH, EAST, SOUTH, WEST = range(4)


def test_spaces_registration_and_checkers() -> None:
    env = gym.make("GridHoming-v0")
    assert env.spec is not None and env.spec.max_episode_steps == 100
    assert env.observation_space.shape == (5 * 5 * 4,) and env.action_space == gym.spaces.Discrete(3)
    gym_check_env(env.unwrapped)
    sb3_check_env(GridHomingEnv(random_start_heading=True, slip_prob=0.2), warn=False)


@pytest.mark.parametrize(
    ("layout", "message"),
    [
        (("S.x", "..G"), "equal-length rows of"),
        (("S..", "..G."), "equal-length rows of"),
        (("S..", "..."), "exactly one start 'S' and one home 'G'"),
        (("S.G", "S.."), "exactly one start 'S' and one home 'G'"),
        (("S#.", "##G"), "home cannot be reached from the start"),
    ],
)
def test_bad_layouts_are_named(layout: tuple[str, ...], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        GridHomingEnv(layout=layout)


def test_turns_and_moves_follow_the_heading() -> None:
    env = GridHomingEnv(layout=("....", ".S..", "...G"))
    _, info = env.reset(seed=0)
    assert info["position"] == (1, 1) and info["heading"] == NORTH
    moves = [
        (TURN_LEFT, (1, 1), WEST),
        (FORWARD, (1, 0), WEST),
        (TURN_RIGHT, (1, 0), NORTH),
        (TURN_RIGHT, (1, 0), EAST),
        (FORWARD, (1, 1), EAST),
        (TURN_RIGHT, (1, 1), SOUTH),
        (FORWARD, (2, 1), SOUTH),
    ]
    for action, position, heading in moves:
        observation, _, _, _, info = env.step(action)
        assert (info["position"], info["heading"]) == (position, heading), action
        assert observation.sum() == 1 and observation[(position[0] * 4 + position[1]) * 4 + heading] == 1


def test_rewards_bumps_and_the_goal() -> None:
    env = GridHomingEnv(layout=(".G", "S#"), step_reward=-0.1, turn_reward=-0.05, bump_reward=-1.0, goal_reward=2.0)
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(TURN_RIGHT)  # facing the wall
    assert reward == pytest.approx(-0.15) and not terminated and not info["collided"]
    _, reward, _, _, info = env.step(FORWARD)  # into the wall: stays put
    assert reward == pytest.approx(-1.1) and info["collided"] and info["position"] == (1, 0)
    env.step(TURN_LEFT)
    _, reward, terminated, _, info = env.step(FORWARD)
    assert reward == pytest.approx(-0.1) and not terminated and info["position"] == (0, 0)
    env.step(TURN_RIGHT)
    _, reward, terminated, _, info = env.step(FORWARD)
    assert terminated and info["is_success"] and reward == pytest.approx(-0.1 + 2.0)


def test_oracle_counts_the_fewest_actions_around_the_barrier() -> None:
    env = GridHomingEnv()
    _, info = env.reset(seed=0)
    # Around the barrier: 10 cells forward (3 east, 4 north, 3 west) and 3 turns.
    assert info["oracle_steps"] == env.oracle_steps == 13
    assert env.shortest_path_length((0, 1), WEST) == 1 and env.shortest_path_length((0, 1), EAST) == 3


def test_the_oracle_counts_the_cells_and_the_fewest_turns_from_every_cell_and_heading() -> None:
    # An open 7 × 7 grid, home in the middle: |Δrow| + |Δcolumn| forward steps, and the turns to face
    # one needed direction (0, 1 or 2), or to face one of two and then the other (+1).
    env = GridHomingEnv(layout=["." * 7] * 3 + ["...G..."] + ["." * 7] * 2 + ["S......"])
    goal = np.array(env.goal)

    def turns(heading: int, direction: int) -> int:
        return min((heading - direction) % 4, (direction - heading) % 4)

    for row in range(7):
        for column in range(7):
            d_row, d_column = goal - (row, column)
            needed = [NORTH if d_row < 0 else SOUTH] * bool(d_row) + [WEST if d_column < 0 else EAST] * bool(d_column)
            for heading in range(4):
                turning = min((turns(heading, d) for d in needed), default=0) + (len(needed) == 2)
                expected = abs(d_row) + abs(d_column) + turning
                assert env.shortest_path_length((row, column), heading) == expected, (row, column, heading)


def test_slip_and_random_start_heading_are_seeded() -> None:
    headings = {GridHomingEnv(random_start_heading=True).reset(seed=s)[1]["heading"] for s in range(20)}
    assert headings == {NORTH, EAST, SOUTH, WEST}
    runs = []
    for _ in range(2):
        env = GridHomingEnv(slip_prob=0.5)
        env.reset(seed=3)
        runs.append([env.step(FORWARD)[4]["position"] for _ in range(4)])
    assert runs[0] == runs[1] and len(set(runs[0])) < 4, "some forward steps slipped, the same ones each time"


def test_render_draws_the_grid() -> None:
    env = GridHomingEnv(render_mode="rgb_array")
    env.reset(seed=0)
    image = env.render()
    assert image is not None and image.shape == (120, 120, 3) and image.dtype == np.uint8
    assert (image == (70, 70, 70)).all(axis=2).sum() == 3 * 24 * 24  # the three barrier cells
    assert GridHomingEnv().render() is None
