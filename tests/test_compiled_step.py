"""
The policy actor's compiled learning step (``native.py``, ``_policy_step.cpp``) against the eager step
it replaces: the same actions, traces, parameters, average and feature statistics, to float32's
rounding, over every option it covers; and the configurations it does not cover keep the eager step.
(The numpy reference of the policy actor's episode, ``test_maths.py``, runs through the compiled step.)
"""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import SelfReflectAC, SelfReflectionCallback
from sb3_selfreflect.selfreflect_ac._policy_step import PolicyStep
from sb3_selfreflect.selfreflect_ac.native import uncovered

CANDIDATE: dict[str, Any] = dict(
    policy_kwargs=dict(actor_output="policy", layer_norm=True), policy_kappa=0.3, learning_rate="lin_1.0"
)


class EagerSelfReflectAC(SelfReflectAC):
    """The same algorithm with the compiled step left unbound: every step by tensor operations."""

    def _bind_compiled_step(self) -> None:
        self._compiled_step = None


class Record(BaseCallback):
    """Each step's action, TD error and entropy, and the tensors after its update."""

    def __init__(self) -> None:
        super().__init__()
        self.steps: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        model = self.model
        self.steps.append(
            dict(
                action=int(self.locals["action"]),
                td_error=float(self.locals["td_error"]),
                theta=model._actor_flat.numpy().copy(),
                value_trace=model.actor_trace.trace.numpy().copy(),
                policy_trace=model.policy_trace.trace.numpy().copy(),
                learning_trace=model.actor_learning_trace.numpy().copy(),
                state=np.concatenate([v.double().reshape(-1).numpy() for v in model.policy.state_dict().values()]),
                average=None
                if model.averaged_policy is None
                else np.concatenate(
                    [v.double().reshape(-1).numpy() for v in model.averaged_policy.state_dict().values()]
                ),
            )
        )
        return True


def run_both(
    env_id: str, steps: int, **kwargs: Any
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], SelfReflectAC]:
    records = []
    for algo in (EagerSelfReflectAC, SelfReflectAC):
        model = algo("BlendedPolicy", gym.make(env_id), seed=1, **kwargs)
        record = Record()
        model.learn(steps, callback=[record, SelfReflectionCallback()])
        records.append(record.steps)
    assert model._compiled_step is not None, uncovered(model)
    return records[0], records[1], model


def assert_same_learning(eager: list[dict[str, Any]], compiled: list[dict[str, Any]]) -> None:
    assert [step["action"] for step in compiled] == [step["action"] for step in eager]
    for t, (want, got) in enumerate(zip(eager, compiled, strict=True)):
        # Float32 rounding, not the same bits: the eager step's kernels sum in another order. δ is a
        # difference of values of order 1, and π near one-hot leaves few digits in one-hot(a) − π.
        assert got["td_error"] == pytest.approx(want["td_error"], rel=1e-5, abs=1e-4), f"step {t}"
        for key in ("theta", "value_trace", "policy_trace", "learning_trace", "state", "average"):
            if want[key] is not None:
                scale = float(np.abs(want[key]).max())
                np.testing.assert_allclose(
                    got[key], want[key], rtol=1e-3, atol=1e-4 * scale, err_msg=f"step {t}: {key}"
                )


@pytest.mark.parametrize(
    "options",
    [
        dict(),  # the candidate: two hidden layers of 64 with layer norm and tanh, the average, both bounds
        dict(policy_kwargs=dict(actor_output="policy", layer_norm=True, activation_fn=th.nn.ReLU, with_bias=False)),
        dict(policy_kwargs=dict(actor_output="policy", activation_fn=th.nn.Sigmoid, net_arch=[16])),
        dict(policy_kwargs=dict(actor_output="policy", net_arch=[], normalize_features=False), average_share=None),
        dict(kappa=None, policy_kappa=None, learning_rate=0.01, ent_coef=0.2, trace_lambda=0.5),
    ],
    ids=["candidate", "relu-no-bias", "sigmoid-one-layer", "linear-raw-features", "unbounded"],
)
def test_the_compiled_step_learns_what_the_eager_step_learns(options: dict[str, Any]) -> None:
    eager, compiled, model = run_both("CartPole-v1", 600, **{**CANDIDATE, **options})
    assert_same_learning(eager, compiled)
    assert len({step["action"] for step in compiled}) == 2 and model.n_reflected + model.n_rewound > 0
    assert np.abs(compiled[-1]["theta"] - compiled[0]["theta"]).max() > 1e-3  # it learnt


def test_the_compiled_step_reads_one_hot_observations_and_keeps_its_cool_down_traces() -> None:
    # FrozenLake's Discrete observation becomes a one-hot feature vector before the step reads it.
    eager, compiled, _ = run_both("FrozenLake-v1", 600, **CANDIDATE)
    assert_same_learning(eager, compiled)
    # A cool-down with learning traces: the step is computed into them and not applied.
    for algo in (EagerSelfReflectAC, SelfReflectAC):
        model = algo("BlendedPolicy", gym.make("FrozenLake-v1"), seed=2, **CANDIDATE)
        model.learn(300)
        before = model._actor_flat.clone()
        model.learning_enabled, model.cooldown_learning_traces = False, True
        model.learn(40, reset_num_timesteps=False)
        assert th.equal(model._actor_flat, before)
        traces = (model.actor_learning_trace.clone(), model.policy_trace.trace.clone())
        if algo is EagerSelfReflectAC:
            want = traces
    assert any(float(trace.abs().sum()) > 0 for trace in traces)
    for got, expected in zip(traces, want):
        np.testing.assert_allclose(got.numpy(), expected.numpy(), rtol=1e-4, atol=1e-6)


def test_predict_after_compiled_steps_standardises_by_the_new_statistics() -> None:
    model = SelfReflectAC("BlendedPolicy", gym.make("CartPole-v1"), seed=0, **CANDIDATE)
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(5, 4)), dtype=th.float32)
    for policy in (model.policy, model.averaged_policy):
        policy.q_values(obs)  # caches the standard deviation of no statistics yet
    model.learn(300)
    assert float(model.policy.feature_normalizer.count) == 300
    for policy in (model.policy, model.averaged_policy):
        normaliser = policy.feature_normalizer
        var = normaliser.m2 / (normaliser.count - 1)
        want = ((obs.double() - normaliser.mean) / th.sqrt(var + normaliser.epsilon)).float()
        np.testing.assert_allclose(normaliser.normalize(obs).numpy(), want.numpy(), rtol=1e-6)


@pytest.mark.parametrize(
    ("options", "reason"),
    [
        (dict(policy_kwargs=dict()), "action values"),
        (dict(policy_kwargs=dict(actor_output="policy", activation_fn=th.nn.ELU)), "no closed-form gradient"),
        (dict(policy_kwargs=dict(actor_output="policy", critic_head="weighted")), "a critic that learns"),
        (dict(policy_kwargs=dict(actor_output="policy", actor_activation="sigmoid")), "squashed actor layer"),
        (dict(policy_kwargs=dict(actor_output="policy"), trace_mode="conjugate"), "conjugate traces"),
    ],
)
def test_configurations_the_compiled_step_does_not_cover_keep_the_eager_step(options: dict, reason: str) -> None:
    model = SelfReflectAC("BlendedPolicy", gym.make("CartPole-v1"), seed=0, **options)
    assert reason in str(uncovered(model))
    model.learn(50)
    assert model._compiled_step is None


def test_the_compiled_step_refuses_a_policy_that_overflowed_and_arrays_it_cannot_read() -> None:
    model = SelfReflectAC("BlendedPolicy", gym.make("CartPole-v1"), seed=0, **CANDIDATE)
    with th.no_grad():
        model.policy.actor_layer().bias.fill_(np.nan)
    with pytest.raises(ValueError, match="probabilities are not finite"):
        model.learn(10)
    step = model._compiled_step
    assert step is not None
    with pytest.raises(ValueError, match="features: 3 elements, expected 4"):
        step.act(np.zeros(3, dtype=np.float32), True, 0.5)
    with pytest.raises(ValueError, match="features: a C-contiguous array of the expected dtype"):
        step.value(np.zeros(4, dtype=np.float64))
    flat = model._actor_flat.numpy()
    with pytest.raises(ValueError, match="value trace: 3 elements"):
        PolicyStep(flat, flat[:3], flat, flat, None, [(0, 4, 2, 0, -1, 0.0)], 1.0, 0.8, 1.0, 1.0, [], [])
    with pytest.raises(ValueError, match="layer 0 does not fit theta"):  # a weight past theta's end
        PolicyStep(flat, flat, flat, flat, None, [(0, 4, 2, len(flat) - 4, -1, 0.0)], 1.0, 0.8, 1.0, 1.0, [], [])
