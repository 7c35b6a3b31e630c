"""
gymnasium's small tasks the benchmarks score learners on (``scripts/bench_general.py``,
``scripts/diagnose_general.py``): each task's world, budget and success rule, the learners compared
with their defaults, and the greedy evaluation that scores them.

The evaluation is not SB3's ``evaluate_policy``: it seeds every episode itself (10 000, 10 001, ...),
so that every learner meets the same episodes of a stochastic task, and it tells an episode that
ended from one cut at the cap (CliffWalking's success).
"""

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import PolicyPredictor

from sb3_selfreflect.experiments.evaluation import greedy_episode
from sb3_selfreflect.experiments.learners import make_algorithm
from sb3_selfreflect.selfreflect_ac import SelfReflectionCallback


@dataclass(frozen=True)
class Task:
    """
    :param env_id: gymnasium id
    :param steps: training budget
    :param min_return: a greedy episode succeeds at this return or more ...
    :param max_length: ... or (when set) by ending before this many steps
    :param env_kwargs: keyword arguments of the env
    :param eval_episodes: greedy episodes per evaluation
    :param min_success_rate: a seed solves the task when this share of them succeeds (1: all of them)
    :param sticky_actions: probability that the world repeats the previous action instead
        (the Arcade Learning Environment's sticky actions, gymnasium's ``StickyAction``)
    :param optimum: the best possible success rate, where it is below 1 (computed by value iteration)
    """

    env_id: str
    steps: int
    min_return: float | None = None
    max_length: int | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_episodes: int = 1
    min_success_rate: float = 1.0
    sticky_actions: float = 0.0
    optimum: float | None = None

    @property
    def stochastic(self) -> bool:
        """Scored by the success rate (its IQM over seeds), not by solved or not."""
        return self.min_success_rate < 1.0

    def make(self) -> gym.Env:
        env = gym.make(self.env_id, **self.env_kwargs)
        return gym.wrappers.StickyAction(env, self.sticky_actions) if self.sticky_actions else env


# Slippery FrozenLake's optimum within its step cap (100 and 200 steps): 0.744 and 0.913 by finite-horizon
# value iteration on the env's own transition table; solved at 90 % of it over 200 greedy episodes.
TASKS: dict[str, Task] = {
    "FrozenLake-4x4": Task("FrozenLake-v1", 20_000, min_return=1.0, env_kwargs=dict(map_name="4x4", is_slippery=False)),
    "FrozenLake-8x8": Task("FrozenLake-v1", 60_000, min_return=1.0, env_kwargs=dict(map_name="8x8", is_slippery=False)),
    "CliffWalking": Task("CliffWalking-v1", 30_000, max_length=200, env_kwargs=dict(max_episode_steps=200)),
    "CartPole": Task("CartPole-v1", 50_000, min_return=195.0, eval_episodes=5),
    "GridHoming": Task("GridHoming-v0", 10_000, min_return=1.0),
    "FrozenLake-4x4, slippery": Task(
        "FrozenLake-v1", 60_000, min_return=1.0, env_kwargs=dict(map_name="4x4", is_slippery=True),
        eval_episodes=200, min_success_rate=0.9 * 0.744, optimum=0.744,
    ),
    "FrozenLake-8x8, slippery": Task(
        "FrozenLake-v1", 150_000, min_return=1.0, env_kwargs=dict(map_name="8x8", is_slippery=True),
        eval_episodes=200, min_success_rate=0.9 * 0.913, optimum=0.913,
    ),
    "CliffWalking, sticky": Task(
        "CliffWalking-v1", 50_000, max_length=200, env_kwargs=dict(max_episode_steps=200),
        eval_episodes=100, min_success_rate=0.9, sticky_actions=0.25,
    ),
    "GridHoming, sticky": Task(
        "GridHoming-v0", 20_000, min_return=1.0, eval_episodes=100, min_success_rate=0.9, sticky_actions=0.25
    ),
    "Acrobot": Task("Acrobot-v1", 100_000, min_return=-100.0, eval_episodes=20, min_success_rate=0.9),
}  # fmt: skip
LEARNERS = ("SelfReflectAC", "SelfReflectAC, no reflection", "A2C", "PPO", "DQN")


def make_learner(
    name: str, env: gym.Env, seed: int, kwargs: dict[str, Any], reflection: dict[str, Any]
) -> tuple[BaseAlgorithm, BaseCallback | None]:
    """
    A learner of :data:`LEARNERS` with its defaults, and the callback it learns with.

    :param name: one of :data:`LEARNERS`
    :param kwargs: SelfReflectAC's hyperparameters on top of its defaults (ignored by SB3's)
    :param reflection: keyword arguments of its ``SelfReflectionCallback``
    """
    if name not in LEARNERS:
        raise ValueError(f"learner {name!r} is unknown; expected one of {LEARNERS}")
    if name.startswith("SelfReflectAC"):
        callback = None if "no reflection" in name else SelfReflectionCallback(**reflection)
        return make_algorithm("selfreflect_ac", env, seed, **kwargs), callback
    return make_algorithm(name.lower(), env, seed), None


def greedy_rate(model: PolicyPredictor, env: gym.Env, task: Task) -> float:
    """
    The share of ``task.eval_episodes`` greedy episodes (seeded 10 000, 10 001, ...) that succeed
    by the task's own rule: a return, or ending before a length. Not
    :func:`~sb3_selfreflect.common.episodes.episode_success`: CartPole succeeds by lasting to the
    cap, which a goal-reaching world counts a failure.
    """
    reached = 0
    for episode in range(task.eval_episodes):
        end = greedy_episode(model, env, seed=10_000 + episode)
        reached += (task.min_return is None or end.episode_return >= task.min_return) and (
            task.max_length is None or (end.terminated and end.length < task.max_length)
        )
    return reached / task.eval_episodes
