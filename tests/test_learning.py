"""SelfReflectAC learns: a greedy policy that finds home on the grid world, for fixed seeds."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy

import envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import SelfReflectAC, SelfReflectionCallback

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("with_reflection", [False, True])
def test_greedy_policy_reaches_home_after_5000_steps(with_reflection: bool) -> None:
    successes, lengths = [], []
    for seed in range(5):
        env = gym.make("GridHoming-v0", step_reward=0.07)
        model = SelfReflectAC("BlendedPolicy", env, seed=seed)
        model.learn(5000, callback=SelfReflectionCallback() if with_reflection else None)
        _, episode_lengths = evaluate_policy(
            model,
            gym.make("GridHoming-v0", step_reward=0.07),
            n_eval_episodes=2,
            return_episode_rewards=True,
            warn=False,
        )
        successes += [n < 100 for n in episode_lengths]
        lengths += list(episode_lengths)
        if with_reflection:
            assert model.n_reflected > 0
    oracle = gym.make("GridHoming-v0").unwrapped.oracle_steps
    assert np.mean(successes) >= 0.9
    assert np.median(lengths) <= 1.5 * oracle
