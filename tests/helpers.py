"""Test worlds and an independent numpy reference of the SelfReflectAC step."""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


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
