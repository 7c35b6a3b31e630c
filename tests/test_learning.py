"""SelfReflectAC learns: a greedy policy that finds home on the grid world, for fixed seeds."""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit
from helpers import Corridor
from stable_baselines3.common.evaluation import evaluate_policy

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import SelfReflectAC, SelfReflectionCallback, paper_hyperparameters

pytestmark = pytest.mark.slow

# The paper's configuration needs its reward shifted into the sigmoid critic's range (step_reward);
# the defaults learn from the world's own sparse 0/1 reward.
# Each: hyperparameters, world, steps, seeds, the share of greedy episodes home it must reach.
CONFIGURATIONS: dict[str, tuple[dict[str, Any], dict[str, Any], int, int, float]] = {
    "paper": (paper_hyperparameters(), dict(step_reward=0.07), 5000, 5, 0.9),
    # A2C's share on this world over 10 seeds (docs/RESULTS.md); the defaults reach 8 of 10.
    "defaults": ({}, {}, 10_000, 10, 0.7),
}


# The defaults with the reflection callback reach home from 4 of 10 seeds on this world, behind
# A2C's 7 (docs/history/BENCHMARKS.md: the paper's rule rewinds the failed episodes Q-learning leaves its
# loops by); that open gap is the benchmark's, not a test's to hide, so it is not asserted here.
@pytest.mark.parametrize(("configuration", "with_reflection"), [("paper", False), ("paper", True), ("defaults", False)])
def test_greedy_policy_reaches_home(configuration: str, with_reflection: bool) -> None:
    hyperparameters, env_kwargs, steps, seeds, share = CONFIGURATIONS[configuration]
    successes, lengths = [], []
    for seed in range(seeds):
        model = SelfReflectAC("BlendedPolicy", gym.make("GridHoming-v0", **env_kwargs), seed=seed, **hyperparameters)
        model.learn(steps, callback=SelfReflectionCallback() if with_reflection else None)
        _, episode_lengths = evaluate_policy(
            model, gym.make("GridHoming-v0", **env_kwargs), n_eval_episodes=2, return_episode_rewards=True, warn=False
        )
        successes += [n < 100 for n in episode_lengths]
        lengths += list(episode_lengths)
        if with_reflection:
            assert model.n_reflected > 0
    oracle = gym.make("GridHoming-v0").unwrapped.oracle_steps
    assert np.mean(successes) >= share
    assert np.median(lengths) <= 1.5 * oracle


@pytest.mark.parametrize("convention", Corridor.CONVENTIONS)
def test_the_defaults_learn_every_reward_convention(convention: str) -> None:
    # One default configuration for a sparse goal, a step cost, a large penalty and a per-step reward.
    # 6000 steps: with the penalty, the reward scale grows once the pit is found, and values learned
    # before at the smaller scale take a while to be relearned (seed 2 still loops after 3000 steps).
    steps = 20
    for seed in range(3):
        model = SelfReflectAC("BlendedPolicy", TimeLimit(Corridor(convention), steps), seed=seed)
        model.learn(6000, callback=SelfReflectionCallback())
        env = TimeLimit(Corridor(convention), steps)
        cell, _ = env.reset()
        length, terminated, truncated = 0, False, False
        while not (terminated or truncated):
            cell, _, terminated, truncated, _ = env.step(int(model.predict(cell, deterministic=True)[0]))
            length += 1
        if convention == "per_step":
            assert truncated and cell != 0, seed  # survived the whole episode
        else:  # the shortest way to the goal
            assert terminated and cell == env.unwrapped.length - 1 and length == env.unwrapped.length - 2, seed
