"""One episode of a trained policy acting greedily: the protocol's cool-down and the tasks' scores."""

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from stable_baselines3.common.type_aliases import PolicyPredictor


@dataclass(frozen=True)
class GreedyEpisode:
    """
    How a greedy episode ended.

    :param info: the last step's ``info``
    :param episode_return: the sum of its rewards
    :param length: its steps
    :param terminated: the world ended it
    :param truncated: the step cap cut it
    """

    info: dict[str, Any]
    episode_return: float
    length: int
    terminated: bool
    truncated: bool


def greedy_episode(model: PolicyPredictor, env: gym.Env, seed: int | None = None) -> GreedyEpisode:
    """
    Run one episode of ``model``'s deterministic policy on ``env``, learning nothing. (A car's
    evaluation on held-out maps runs through its training pipeline's vectorised wrappers instead:
    :func:`~sb3_selfreflect.experiments.zoo.evaluate_on_maps`.)

    :param model: the trained model (or anything with its ``predict(observation, deterministic=True)``)
    :param env: a gymnasium env, reset here
    :param seed: the reset's seed (``None``: the env's generator goes on)
    """
    observation, _ = env.reset(seed=seed)
    episode_return, length, terminated, truncated = 0.0, 0, False, False
    while not (terminated or truncated):
        action, _ = model.predict(observation, deterministic=True)
        observation, reward, terminated, truncated, info = env.step(int(action))
        episode_return, length = episode_return + float(reward), length + 1
    return GreedyEpisode(info, episode_return, length, terminated, truncated)
