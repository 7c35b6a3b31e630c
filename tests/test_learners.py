"""The one builder of a learner: by rl-zoo3 name, with the keywords an rl-zoo3 entry writes."""

import gymnasium as gym
import pytest
import torch as th
from rl_zoo3.utils import linear_schedule
from sb3_contrib import RecurrentPPO

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import BlendedPolicy, SelfReflectAC
from sb3_selfreflect.experiments.learners import make_algorithm


def test_each_learner_gets_its_own_default_policy_and_the_entrys_keywords() -> None:
    env = gym.make("GridHoming-v0")
    model = make_algorithm("selfreflect_ac", env, 0, gamma=0.9)
    assert isinstance(model, SelfReflectAC) and isinstance(model.policy, BlendedPolicy) and model.gamma == 0.9
    a2c = make_algorithm(
        "a2c", env, 0, learning_rate="lin_0.001", policy_kwargs="dict(net_arch=[8], activation_fn=nn.ReLU)"
    )
    assert type(a2c).__name__ == "A2C" and a2c.device.type == "cpu"
    assert a2c.policy.activation_fn is th.nn.ReLU and a2c.policy.net_arch == [8]
    for progress in (1.0, 0.5, 0.1):
        assert a2c.lr_schedule(progress) == pytest.approx(linear_schedule(1e-3)(progress))
    lstm = make_algorithm("ppo_lstm", env, 0, algorithms={"ppo_lstm": RecurrentPPO}, policy="MlpLstmPolicy", n_steps=16)
    assert isinstance(lstm, RecurrentPPO) and lstm.n_steps == 16


def test_an_unknown_learner_or_a_keyword_string_that_is_code_is_refused() -> None:
    env = gym.make("GridHoming-v0")
    with pytest.raises(
        ValueError, match=r"algo='sac2' is unknown; expected one of \['a2c', 'dqn', 'ppo', 'selfreflect_ac'\]"
    ):
        make_algorithm("sac2", env)
    with pytest.raises(ValueError, match="is not a literal"):
        make_algorithm("ppo", env, policy_kwargs="dict(net_arch=open('x').read())")
