"""Test worlds and an independent numpy reference of the SelfReflectAC step."""

import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

# VisualHoming-v0's earlier default world (2.4 m, a 0.2 m barrier, 0.25 m steps, home within 0.2 m):
# the geometry the world's and the features' tests were worked out in. The registered defaults, the
# paper's world, are tested in test_protocol.py.
WIDE_WORLD: dict[str, Any] = dict(
    arena_size=2.4, barrier_gap=0.9, barrier_height=0.2, forward_step=0.25, goal_radius=0.2
)


class ScriptedFeatureEnv(gym.Env):
    """
    Plays a fixed sequence of feature vectors and rewards whatever the actions are.

    :param features: (T + 1, K) observations: the reset one, then one after each step
    :param rewards: (T,) rewards
    :param truncate: end the episode by truncation (bootstrap) rather than termination
    :param n_actions: size of the Discrete action space
    """

    def __init__(self, features: np.ndarray, rewards: np.ndarray, truncate: bool = False, n_actions: int = 3) -> None:
        self.features = np.asarray(features, np.float32)
        self.rewards = np.asarray(rewards, np.float64)
        self.truncate = truncate
        self.observation_space = spaces.Box(0.0, 1.0, (self.features.shape[1],), np.float32)
        self.action_space = spaces.Discrete(n_actions)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self.features[0].copy(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        last = self.t == len(self.rewards)
        return (
            self.features[self.t].copy(),
            float(self.rewards[self.t - 1]),
            last and not self.truncate,
            last and self.truncate,
            {},
        )


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def reference_beta(rule: str, g: np.ndarray, g_prev: np.ndarray, p_prev: np.ndarray) -> float:
    """
    β of eq. (7), written from the paper independently of sb3_selfreflect.selfreflect_ac.traces, with
    the guards docs/ALGORITHM.md states: β = 0 for ‖g_{t−1}‖² ≤ 1e-12 (PR, FR) and for an HS
    denominator below 1e-6 of ‖g_t − g_{t−1}‖ ‖p_{t−1}‖.
    """
    if rule in ("FR", "PR"):
        den = g_prev @ g_prev
        if den <= 1e-12:
            return 0.0
        return (g @ g) / den if rule == "FR" else max(0.0, ((g - g_prev) @ g) / den)
    den = (g - g_prev) @ p_prev
    scale = np.linalg.norm(g - g_prev) * np.linalg.norm(p_prev)
    return 0.0 if scale == 0.0 or abs(den) <= 1e-6 * scale else ((g - g_prev) @ g) / den


def reference_episode(
    theta: np.ndarray,
    w: np.ndarray,
    features: np.ndarray,
    rewards: np.ndarray,
    truncate: bool,
    gamma: float,
    alpha_w: float,
    alpha_theta: float,
    mode: str,
    lam: float,
    beta_rule: str,
    lambda_max: float,
    winner: bool,
    actions: list[int] | None = None,
) -> list[dict[str, Any]]:
    """
    The paper's online learning (docs/ALGORITHM.md) in float64 numpy, with the closed-form gradients
    ∂V/∂w(i) = V(1−V) Q(i) and ∂V/∂θ(i,k) = V(1−V) w(i) Q(i)(1−Q(i)) F(k). One episode, from
    zero traces.

    :param actions: the actions taken (exploration); ``None``: greedy
    :return: one record per step: action, δ, traces, parameters after the update, and the
        learning traces L_w, L_θ (sums of the updates so far)
    """
    theta, w = theta.astype(np.float64).copy(), w.astype(np.float64).copy()
    e_w, e_t = np.zeros_like(w), np.zeros_like(theta)
    learned_w, learned_t = np.zeros_like(w), np.zeros_like(theta)
    memory = {"w": (np.zeros(w.size), np.zeros(w.size)), "t": (np.zeros(theta.size), np.zeros(theta.size))}
    records = []
    for t, reward in enumerate(rewards):
        f = features[t].astype(np.float64)
        q = sigmoid(theta @ f)
        v = sigmoid(w @ q)
        action = int(np.argmax(q)) if actions is None else actions[t]
        grad_w = v * (1 - v) * q
        grad_t = (v * (1 - v) * w * q * (1 - q))[:, None] * f[None, :]
        if winner:
            mask = np.zeros_like(grad_t)
            mask[action] = 1.0
            grad_t = grad_t * mask
        last = t == len(rewards) - 1
        if last and not truncate:
            v_next = 0.0
        else:
            v_next = sigmoid(w @ sigmoid(theta @ features[t + 1].astype(np.float64)))
        delta = reward + gamma * v_next - v
        lambdas = {}
        for key, grad in (("w", grad_w), ("t", grad_t)):
            trace = e_w if key == "w" else e_t
            if mode == "accumulating":
                decay = gamma * lam
                lambdas[key] = lam
            else:
                g = (-2.0 * delta * grad).ravel()
                g_prev, p_prev = memory[key]
                beta = reference_beta(beta_rule, g, g_prev, p_prev)
                lam_t = float(np.clip(beta / max(gamma * abs(delta), 1e-12), 0.0, lambda_max))
                decay = gamma * lam_t
                lambdas[key] = lam_t
                memory[key] = (g, -g + beta * p_prev)
            trace *= decay
            trace += grad
        learned_w = learned_w + alpha_w * delta * e_w
        learned_t = learned_t + alpha_theta * delta * e_t
        w = w + alpha_w * delta * e_w
        theta = theta + alpha_theta * delta * e_t
        records.append(
            dict(
                action=action,
                delta=delta,
                e_w=e_w.copy(),
                e_theta=e_t.copy(),
                w=w.copy(),
                theta=theta.copy(),
                lambda_critic=lambdas["w"],
                lambda_actor=lambdas["t"],
                learned_w=learned_w.copy(),
                learned_theta=learned_t.copy(),
            )
        )
    return records


def reference_q_lambda_episode(
    theta: np.ndarray,
    features: np.ndarray,
    rewards: np.ndarray,
    actions: list[int],
    gamma: float,
    alpha: float,
    lam: float,
    kappa: float,
    min_reward_scale: float | None = None,
) -> list[dict[str, Any]]:
    """
    The action-value configuration (linear actor units, ``critic_head="unit"`` without bias,
    accumulating traces cut on exploration, the overshoot bound α / max(1, α κ ‖e‖₂ ‖∇Q(s_t, a_t)‖₂))
    in float64 numpy: Watkins's Q(λ) on Q(i) = θ(i)·F. One episode ending in termination, from zero traces.

    :param min_reward_scale: learn from r / max(std(u), this), u the discounted return so far and
        std over every step; ``None``: the rewards as they are

    :param actions: the actions taken; one that differs from argmax_i Q(i) cuts the trace first
    :return: one record per step: action, δ, trace and θ after the update
    """
    theta = theta.astype(np.float64).copy()
    trace = np.zeros_like(theta)
    records = []
    returns, u = [], 0.0
    for t, (reward, action) in enumerate(zip(rewards, actions)):
        if min_reward_scale is not None:
            u = gamma * u + reward
            returns.append(u)
            spread = np.sqrt((np.var(returns, ddof=1) if len(returns) > 1 else 1.0) + 1e-8)
            reward = reward / max(spread, min_reward_scale)
        f = features[t].astype(np.float64)
        q = theta @ f
        if action != int(np.argmax(q)):
            trace[:] = 0.0
        last = t == len(rewards) - 1
        v_next = 0.0 if last else float(np.max(theta @ features[t + 1].astype(np.float64)))
        delta = reward + gamma * v_next - q[action]
        trace *= gamma * lam
        trace[action] += f
        step = alpha / max(1.0, alpha * kappa * np.linalg.norm(trace) * np.linalg.norm(f))
        theta = theta + step * delta * trace
        records.append(dict(action=action, reward=reward, delta=delta, e_theta=trace.copy(), theta=theta.copy()))
    return records


def reference_policy_episode(
    theta: np.ndarray,
    features: np.ndarray,
    rewards: np.ndarray,
    actions: list[int],
    gamma: float,
    lam: float,
    alpha: float,
    kappa: float,
    policy_alpha: float,
    policy_kappa: float,
    ent_coef: float,
    critic_init: float,
) -> list[dict[str, Any]]:
    """
    The policy actor (``actor_output="policy"``, linear preferences P(i) = θ(i)·F without bias, the
    mean head V = c (1/n) Σ_i P(i)) in float64 numpy, written from the update's definition: one
    episode ending in termination, from zero traces::

        δ = r + γ V(s') − V(s)
        e_v ← γλ e_v + ∇V(s),                         ∇V(s) = (c/n) 1 ⊗ F
        e_π ← γλ e_π + ∇[log π(a|s) + c_H sign(δ) H],  at the preferences one-hot(a) − π − c_H sign(δ) π (log π + H)
        θ ← θ + α_v δ e_v + α_π δ e_π,  α_v = α / max(1, α κ ‖e_v‖ ‖∇V‖),
                                        α_π = α' / max(1, α' κ' max(1, |δ|) ‖e_π‖₁)  (ObGD)

    :return: one record per step: π, δ, both traces and θ after the update
    """
    theta = theta.astype(np.float64).copy()
    n = theta.shape[0]
    e_value, e_policy = np.zeros_like(theta), np.zeros_like(theta)
    records = []
    for t, (reward, action) in enumerate(zip(rewards, actions)):
        f = features[t].astype(np.float64)
        preferences = theta @ f
        probs = np.exp(preferences - preferences.max())
        probs /= probs.sum()
        value = critic_init * preferences.mean()
        last = t == len(rewards) - 1
        v_next = 0.0 if last else critic_init * float((theta @ features[t + 1].astype(np.float64)).mean())
        delta = reward + gamma * v_next - value
        g_value = np.outer(np.full(n, critic_init / n), f)
        entropy = -(probs * np.log(probs)).sum()
        top = -probs - ent_coef * np.sign(delta) * probs * (np.log(probs) + entropy)
        top[action] += 1.0
        g_policy = np.outer(top, f)
        e_value = gamma * lam * e_value + g_value
        e_policy = gamma * lam * e_policy + g_policy
        a_value = alpha / max(1.0, alpha * kappa * np.linalg.norm(e_value) * np.linalg.norm(g_value))
        bound = policy_kappa * max(1.0, abs(delta)) * np.abs(e_policy).sum()
        a_policy = policy_alpha / max(1.0, policy_alpha * bound)
        theta = theta + a_value * delta * e_value + a_policy * delta * e_policy
        records.append(
            dict(probs=probs, delta=delta, e_value=e_value.copy(), e_policy=e_policy.copy(), theta=theta.copy())
        )
    return records


class Corridor(gym.Env):
    """
    A corridor of ``length`` cells, a pit at cell 0 (ends the episode), the start at cell 1, the
    goal at the last cell; actions 0 = left, 1 = right; observation: the cell (``Discrete``). One
    world for each of the reward conventions a user may bring:

    - ``"sparse"``: 1 at the goal, 0 otherwise;
    - ``"step_cost"``: −1 per step, the goal ends the episode (cell 0 is a wall: a pit would be the
      cheaper way out);
    - ``"penalty"``: −1 per step and −100 for the pit;
    - ``"per_step"``: +1 per step and no goal (the last cell is a wall): survive until truncation.

    :param convention: one of the four above
    :param length: number of cells
    """

    CONVENTIONS = ("sparse", "step_cost", "penalty", "per_step")

    def __init__(self, convention: str, length: int = 6) -> None:
        assert convention in self.CONVENTIONS, convention
        self.convention, self.length = convention, length
        self.observation_space = spaces.Discrete(length)
        self.action_space = spaces.Discrete(2)
        self.cell = 1

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.cell = 1
        return self.cell, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        last = self.length - 1
        self.cell = min(max(self.cell + (1 if action == 1 else -1), 0), last)
        pit = self.cell == 0 and self.convention != "step_cost"
        goal = self.cell == last and self.convention != "per_step"
        reward = {
            "sparse": float(goal),
            "step_cost": -1.0,
            "penalty": -100.0 if pit else -1.0,
            "per_step": 1.0,
        }[self.convention]
        return self.cell, reward, pit or goal, False, {"is_success": goal or None}


def rewritten(source: Path, target: Path, member: str, content: bytes) -> None:
    """Copy the model archive ``source`` to ``target`` with ``member`` replaced by ``content``."""
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w") as copy:
        for name in original.namelist():
            copy.writestr(name, content if name == member else original.read(name))
