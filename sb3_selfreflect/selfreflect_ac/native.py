"""
The policy actor's compiled learning step (``_policy_step.cpp``): the eager step's arithmetic for one
observation in a few calls, bound to the algorithm's own tensors.

An eager step of the layer-norm policy actor is ~140 small tensor operations whose cost is PyTorch's
dispatch, not their arithmetic; it ran at 1.01× SB3 A2C, the compiled step at several times that
(``docs/RESULTS.md``, "Speed"). It covers the policy actor the algorithm builds from its own options;
anything else keeps the eager step (:func:`uncovered` says which and why).
"""

from typing import TYPE_CHECKING

import torch as th
from torch import nn

from sb3_selfreflect.selfreflect_ac._policy_step import PolicyStep
from sb3_selfreflect.selfreflect_ac.policies import CLOSED_FORM_ACTIVATIONS

if TYPE_CHECKING:
    from sb3_selfreflect.selfreflect_ac.selfreflect_ac import SelfReflectAC

# The layer kinds of _policy_step.cpp.
_LINEAR, _NORM = 0, 1
_ACTIVATIONS: dict[type[nn.Module], int] = {nn.Tanh: 2, nn.Sigmoid: 3, nn.ReLU: 4, nn.Identity: 5}
assert set(_ACTIVATIONS) == set(CLOSED_FORM_ACTIVATIONS)


def uncovered(model: "SelfReflectAC") -> str | None:
    """:return: why the compiled step does not cover ``model``'s configuration, or ``None`` if it does"""
    policy = model.policy
    reasons = {
        "the actor layer holds action values": not model.policy_actor,
        "the network has no closed-form gradient (autograd differentiates it)": policy._layers is None,
        "a features extractor other than flattening": not policy._flattens,
        "a critic that learns or is not linear (the mean head is covered)": policy.critic_head != "mean"
        or policy.critic_activation != "linear",
        "a squashed actor layer": policy.actor_activation != "linear",
        "conjugate traces": model.trace_mode != "accumulating",
        "a device other than the CPU": model.device.type != "cpu",
    }
    return next((reason for reason, holds in reasons.items() if holds), None)


def compiled_step(model: "SelfReflectAC") -> PolicyStep | None:
    """
    :param model: the algorithm, whose tensors the step reads and writes in place
    :return: its :class:`PolicyStep`, or ``None`` where :func:`uncovered` names a reason
    """
    if uncovered(model) is not None:
        return None
    policy = model.policy
    assert policy._layers is not None and model.policy_trace is not None
    flat = model._actor_flat

    def offset(tensor: th.Tensor | None) -> int:
        if tensor is None:
            return -1
        return (tensor.data_ptr() - flat.data_ptr()) // flat.element_size()

    layers = []
    for layer in policy._layers:
        if layer.kind == "linear":
            weight = layer.weight
            assert weight is not None
            layers.append((_LINEAR, weight.shape[1], weight.shape[0], offset(weight), offset(layer.bias), 0.0))
        else:
            size = layers[-1][2]
            if layer.kind == "norm":
                layers.append((_NORM, size, size, -1, -1, float(layer.module.eps)))  # type: ignore[arg-type]
            else:
                layers.append((_ACTIVATIONS[type(layer.module)], size, size, -1, -1, 0.0))
    critic = policy.critic_net.weight.detach()
    if not bool((critic == critic[0, 0]).all()):
        raise ValueError(f"the mean head's critic weights differ ({critic}): a mean has one weight")
    normaliser = policy.feature_normalizer
    statistics = (
        None
        if normaliser is None
        else (normaliser.count.numpy(), normaliser.mean.numpy(), normaliser.m2.numpy(), normaliser.epsilon)
    )
    averages, onlines = model._averaging
    return PolicyStep(
        flat.numpy(), model.actor_trace.trace.numpy(), model.policy_trace.trace.numpy(),
        model.actor_learning_trace.numpy(), statistics, layers, float(critic[0, 0]),
        model.gamma * model.trace_lambda, -1.0 if model.kappa is None else model.kappa,
        -1.0 if model.policy_kappa is None else model.policy_kappa,
        [tensor.numpy() for tensor in averages], [tensor.numpy() for tensor in onlines],
    )  # fmt: skip
