"""
One builder of a learner from its name and keywords, for the protocol, the benchmarks and the
searches: SelfReflectAC and SB3's algorithms by their rl-zoo3 names, or any algorithm of a registry
given (rl-zoo3's ``ALGOS``, which ``experiments.zoo`` passes).
"""

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3 import A2C, DQN, PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_selfreflect.common.schedules import as_schedule
from sb3_selfreflect.experiments.keywords import literal_keywords
from sb3_selfreflect.selfreflect_ac import SelfReflectAC

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"selfreflect_ac": SelfReflectAC, "a2c": A2C, "ppo": PPO, "dqn": DQN}


def make_algorithm(
    algo: str,
    env: gym.Env | VecEnv,
    seed: int | None = None,
    algorithms: Mapping[str, type[BaseAlgorithm]] = ALGORITHMS,
    **hyperparameters: Any,
) -> BaseAlgorithm:
    """
    :param algo: the algorithm's rl-zoo3 name (``selfreflect_ac``, ``a2c``, ``ppo``, ``dqn``, or one of ``algorithms``)
    :param env: its environment
    :param seed: its seed
    :param algorithms: the registry to look ``algo`` up in
    :param hyperparameters: its keywords as an rl-zoo3 entry writes them: ``policy`` (default:
        ``BlendedPolicy`` for SelfReflectAC, ``MlpPolicy`` for the others), ``policy_kwargs`` as a
        dict or a string of keyword literals (``nn.<class>`` allowed, nothing evaluated),
        ``learning_rate`` a number, a schedule or ``"lin_<initial>"``; on the CPU
    :raises ValueError: naming an unknown algorithm or a keyword string that is not literals
    """
    if algo not in algorithms:
        raise ValueError(f"algo={algo!r} is unknown; expected one of {sorted(algorithms)}")
    algorithm = algorithms[algo]
    hyperparameters = dict(hyperparameters)
    policy = hyperparameters.pop("policy", "BlendedPolicy" if issubclass(algorithm, SelfReflectAC) else "MlpPolicy")
    if isinstance(hyperparameters.get("policy_kwargs"), str):
        hyperparameters["policy_kwargs"] = literal_keywords(hyperparameters["policy_kwargs"], {"nn": th.nn})
    if isinstance(hyperparameters.get("learning_rate"), str):
        hyperparameters["learning_rate"] = as_schedule(hyperparameters["learning_rate"], "learning_rate")
    hyperparameters.setdefault("device", "cpu")
    return algorithm(policy, env, seed=seed, **hyperparameters)
