"""The benchmarks' tasks: their success rules, the greedy evaluation that applies them, the learners compared."""

import gymnasium as gym
import numpy as np
import pytest

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import SelfReflectAC, SelfReflectionCallback
from sb3_selfreflect.experiments.tasks import LEARNERS, TASKS, greedy_rate, make_learner


class TablePolicy:
    """A policy that looks its action up by state (anything else: ``default``), as a model's ``predict``."""

    def __init__(self, table: dict[int, int], default: int) -> None:
        self.table, self.default = table, default

    def predict(self, observation, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.array(self.table.get(int(observation), self.default)), None


def test_a_return_rule_scores_the_goal_and_not_the_cap() -> None:
    task = TASKS["FrozenLake-4x4"]
    # Down, down, right, right, down, right: the holes' way round to the goal.
    path = TablePolicy({0: 1, 4: 1, 8: 2, 9: 2, 10: 1, 14: 2}, default=0)
    assert greedy_rate(path, task.make(), task) == 1.0
    assert greedy_rate(TablePolicy({}, default=0), task.make(), task) == 0.0  # pressed left until the cap


def test_a_length_rule_scores_ending_before_the_cap() -> None:
    task = TASKS["CliffWalking"]
    # Up from the start (36), right along row 2 (24 ... 34), down into the goal: 13 steps.
    along = TablePolicy({36: 0, **{24 + column: 1 for column in range(11)}, 35: 2}, default=0)
    assert greedy_rate(along, task.make(), task) == 1.0
    assert greedy_rate(TablePolicy({}, default=0), task.make(), task) == 0.0  # up for ever: cut at the cap


def test_a_stochastic_task_is_scored_over_its_seeded_episodes() -> None:
    task = TASKS["FrozenLake-4x4, slippery"]
    assert task.stochastic and task.eval_episodes == 200
    policy = TablePolicy({0: 1, 4: 1, 8: 2, 9: 2, 10: 1, 14: 2}, default=0)
    first, again = greedy_rate(policy, task.make(), task), greedy_rate(policy, task.make(), task)
    assert first == again  # every episode seeded: the same 200 episodes for every learner
    assert 0.0 < first < task.optimum  # the slippery ice defeats the deterministic path now and then


def test_the_learners_are_built_with_their_defaults_and_callbacks() -> None:
    env = gym.make("GridHoming-v0")
    model, callback = make_learner("SelfReflectAC", env, 0, {"gamma": 0.9}, {"replay_sweeps": 2})
    assert isinstance(model, SelfReflectAC) and model.gamma == 0.9 and isinstance(callback, SelfReflectionCallback)
    assert make_learner("SelfReflectAC, no reflection", env, 0, {}, {})[1] is None
    assert {type(make_learner(name, env, 0, {}, {})[0]).__name__ for name in LEARNERS[2:]} == {"A2C", "PPO", "DQN"}
    with pytest.raises(ValueError, match="learner 'SARSA' is unknown"):
        make_learner("SARSA", env, 0, {}, {})
