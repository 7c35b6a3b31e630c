"""
Eligibility traces of one parameter group: accumulating (fixed λ) or conjugate-gradient (λ_t from β_t).

The conjugate form follows the paper's eq. (7), (11), (12): the squared TD error
Err² = δ² has the gradient g_t = −2 δ_t ∇V(s_t); a conjugate-gradient rule gives β_t; the trace
decays by γλ_t with λ_t = β_t / (γ |δ_t|) (eq. 12's Err_t, the error's size), bounded to
[0, λ_max] (unbounded, the implied λ_t is negative or far above 1 most of the time).
``docs/ALGORITHM.md`` writes the whole step out.

β is computed in float64 from the float32 gradients. For PR and FR a ‖g_{t−1}‖² ≤ 1e−12 (the
first step of an episode) gives β = 0; for HS, whose denominator (g_t − g_{t−1})ᵀ p_{t−1} is a
difference of large terms, one within ``HS_RELATIVE_GUARD`` ‖g_t − g_{t−1}‖ ‖p_{t−1}‖ is
rounding noise and gives β = 0 (a steepest-descent restart). A relative guard for PR and FR too
was measured and not kept (``docs/history/BENCHMARKS.md``).
"""

from collections.abc import Callable
from typing import Literal

import torch as th

TraceMode = Literal["accumulating", "conjugate"]
BetaRule = Literal["PR", "FR", "HS"]
TRACE_MODES: tuple[str, ...] = ("accumulating", "conjugate")

# The float32 gradients carry ~1e-7 relative error; an HS denominator below this share of the norms
# it is made of cannot be told from zero.
HS_RELATIVE_GUARD = 1e-6
# ‖g_{t−1}‖² below this is treated as zero by PR and FR.
_TINY_NORM = 1e-12
# |δ| below this is treated as this, so that λ_t = β_t / (γ|δ_t|) stays finite (then clipped).
_TINY_TD = 1e-12


def _over_previous_norm(numerator: float, prev_gradient: th.Tensor) -> float:
    """numerator / ‖g_{t−1}‖², 0 when ‖g_{t−1}‖² ≤ 1e−12 (the first step of an episode)."""
    denominator = float(prev_gradient.dot(prev_gradient))
    return 0.0 if denominator <= _TINY_NORM else numerator / denominator


def beta_polak_ribiere(gradient: th.Tensor, prev_gradient: th.Tensor, prev_direction: th.Tensor) -> float:
    """PR+: max(0, (g_t − g_{t−1})ᵀ g_t / g_{t−1}ᵀ g_{t−1}); arguments as for :func:`beta_hestenes_stiefel`."""
    return max(0.0, _over_previous_norm(float((gradient - prev_gradient).dot(gradient)), prev_gradient))


def beta_fletcher_reeves(gradient: th.Tensor, prev_gradient: th.Tensor, prev_direction: th.Tensor) -> float:
    """FR: g_tᵀ g_t / g_{t−1}ᵀ g_{t−1}; arguments as for :func:`beta_hestenes_stiefel`."""
    return _over_previous_norm(float(gradient.dot(gradient)), prev_gradient)


def beta_hestenes_stiefel(gradient: th.Tensor, prev_gradient: th.Tensor, prev_direction: th.Tensor) -> float:
    """
    HS: (g_t − g_{t−1})ᵀ g_t / (g_t − g_{t−1})ᵀ p_{t−1}, 0 when the denominator is rounding noise.

    :param gradient: g_t (float64)
    :param prev_gradient: g_{t−1}
    :param prev_direction: p_{t−1} (HS only; PR and FR take it and ignore it)
    :return: β_t
    """
    change = gradient - prev_gradient
    denominator = float(change.dot(prev_direction))
    scale = float(change.norm() * prev_direction.norm())
    if abs(denominator) <= HS_RELATIVE_GUARD * scale or scale == 0.0:
        return 0.0
    return float(change.dot(gradient)) / denominator


BETA_RULES: dict[str, Callable[[th.Tensor, th.Tensor, th.Tensor], float]] = {
    "PR": beta_polak_ribiere,
    "FR": beta_fletcher_reeves,
    "HS": beta_hestenes_stiefel,
}


class EligibilityTrace:
    """
    The eligibility trace e of one parameter group (the critic's w or the actor's θ), as a flat vector.

    Each step: ``e ← γλ_t e + ∇V(s_t)``. With ``mode="accumulating"`` λ_t = ``trace_lambda``; with
    ``mode="conjugate"`` λ_t = clip(β_t / (γ|δ_t|), 0, ``lambda_max``) and the conjugate direction
    p_t = −g_t + β_t p_{t−1} is carried (float64) for the Hestenes–Stiefel rule.

    :param size: number of parameters in the group
    :param gamma: discount factor γ
    :param trace_lambda: λ of the accumulating trace
    :param mode: ``"accumulating"`` or ``"conjugate"``
    :param beta_rule: ``"PR"`` (Polak–Ribière, clipped at 0), ``"FR"`` (Fletcher–Reeves) or ``"HS"``
        (Hestenes–Stiefel); conjugate mode only
    :param lambda_max: upper bound of the conjugate λ_t
    :param device: torch device of the vectors
    """

    def __init__(
        self,
        size: int,
        gamma: float,
        trace_lambda: float,
        mode: TraceMode = "accumulating",
        beta_rule: BetaRule = "PR",
        lambda_max: float = 1.0,
        device: th.device | str = "cpu",
    ) -> None:
        if mode not in TRACE_MODES:
            raise ValueError(f"trace_mode={mode!r} is unknown; expected one of {TRACE_MODES}")
        if beta_rule not in BETA_RULES:
            raise ValueError(f"beta_rule={beta_rule!r} is unknown; expected one of {tuple(BETA_RULES)}")
        self.gamma = gamma
        self.trace_lambda = trace_lambda
        self.mode = mode
        self.beta_rule = beta_rule
        self.lambda_max = lambda_max
        self._beta_fn = BETA_RULES[beta_rule]
        self.trace = th.zeros(size, device=device)
        self.prev_gradient = th.zeros(size, dtype=th.float64, device=device)
        self.prev_direction = th.zeros(size, dtype=th.float64, device=device)
        # Values of the last step, for logging: β, λ, and whether λ was clipped to 0 or to λ_max.
        self.beta = 0.0
        self.lambda_t = trace_lambda if mode == "accumulating" else 0.0
        self.clipped_low = self.clipped_high = False

    def reset(self) -> None:
        """Zero the trace and the conjugate-gradient memory (start of an episode)."""
        self.trace.zero_()
        self.prev_gradient.zero_()
        self.prev_direction.zero_()
        self.beta = 0.0

    def step(self, value_gradient: th.Tensor, td_error: float) -> th.Tensor:
        """
        Decay the trace and add the gradient of this step.

        :param value_gradient: ∇V(s_t) with respect to this group, flat
        :param td_error: δ_t of this step (used by the conjugate mode)
        :return: the updated trace e_t (the object's own tensor, updated in place)
        """
        if self.mode == "accumulating":
            decay = self.gamma * self.trace_lambda
        else:
            gradient = -2.0 * td_error * value_gradient.to(th.float64)
            beta = self._beta_fn(gradient, self.prev_gradient, self.prev_direction)
            scale = self.gamma * max(abs(td_error), _TINY_TD)
            raw = beta / scale
            self.clipped_low, self.clipped_high = raw <= 0.0, raw >= self.lambda_max
            self.lambda_t = min(max(raw, 0.0), self.lambda_max)
            decay = self.gamma * self.lambda_t
            self.prev_direction.mul_(beta).sub_(gradient)
            self.prev_gradient.copy_(gradient)
            self.beta = beta
        return self.trace.mul_(decay).add_(value_gradient)
