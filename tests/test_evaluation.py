"""One greedy episode (experiments.evaluation): what it returns, and that it acts as the model says."""

import gymnasium as gym
import numpy as np

from sb3_selfreflect.experiments.evaluation import greedy_episode


class Always:
    """A model whose deterministic action is always ``action``; it counts the greedy calls."""

    def __init__(self, action: int) -> None:
        self.action, self.greedy_calls = action, 0

    def predict(self, observation, deterministic: bool = False) -> tuple[np.ndarray, None]:
        self.greedy_calls += bool(deterministic)
        return np.array(self.action), None


def test_an_episode_that_ends_reports_its_return_length_and_last_info() -> None:
    env = gym.make("FrozenLake-v1", map_name="4x4", is_slippery=False)
    # Down from the start: 0 → 4 → 8 → 12, a hole, in three steps.
    model = Always(1)
    end = greedy_episode(model, env)
    assert (end.length, end.episode_return, end.terminated, end.truncated) == (3, 0.0, True, False)
    assert end.info == {"prob": 1.0} and model.greedy_calls == 3


def test_an_episode_cut_at_the_cap_is_truncated_and_the_seed_fixes_it() -> None:
    env = gym.make("CliffWalking-v1", max_episode_steps=7)
    end = greedy_episode(Always(0), env, seed=3)  # up against the top edge until the cap
    assert (end.length, end.episode_return, end.terminated, end.truncated) == (7, -7.0, False, True)
    slippery = gym.make("FrozenLake-v1", map_name="8x8", is_slippery=True)
    runs = [greedy_episode(Always(2), slippery, seed=11) for _ in range(2)]
    assert runs[0] == runs[1] and runs[0] != greedy_episode(Always(2), slippery, seed=12)
