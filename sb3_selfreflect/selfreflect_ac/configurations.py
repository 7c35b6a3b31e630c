"""
The paper's configuration of SelfReflectAC, beside the constructor's defaults.

The defaults learn wherever a user puts them (linear action values under a fixed critic readout,
Watkins's trace cut, rewards scaled down by the return's spread, an l2 overshoot bound:
``docs/ALGORITHM.md``); the paper's method, exactly as its equations write it, is
:func:`paper_hyperparameters`.
"""

from typing import Any

PAPER_POLICY_KWARGS: dict[str, Any] = dict(
    net_arch=[],
    with_bias=False,
    normalize_features=False,
    actor_activation="sigmoid",
    critic_activation="sigmoid",
    critic_head="weighted",
)
PAPER_HYPERPARAMETERS: dict[str, Any] = dict(
    learning_rate=0.5,
    actor_learning_rate=50.0,
    gamma=0.9,
    trace_lambda=0.9,
    trace_mode="conjugate",
    beta_rule="PR",
    lambda_max=0.9,
    cut_traces_on_exploration=False,
    scale_rewards=False,
    kappa=None,
    exploration_initial_eps=0.3,
    average_share=None,
)


def paper_hyperparameters(**overrides: Any) -> dict[str, Any]:
    """
    The paper's SelfReflectAC (eq. 3, 5–18): sigmoid actor units feeding a sigmoid critic that reads
    them all, conjugate-gradient traces, fixed step sizes for features of norm ≈ 1 (one-hot).

    :param overrides: hyperparameters to change; ``policy_kwargs`` are merged into the paper's
    :return: keyword arguments of :class:`SelfReflectAC` (beside ``policy`` and ``env``)
    """
    policy_kwargs = {**PAPER_POLICY_KWARGS, **overrides.pop("policy_kwargs", {})}
    return {**PAPER_HYPERPARAMETERS, **overrides, "policy_kwargs": policy_kwargs}
