"""The compiled module's interface (_policy_step.cpp); native.py builds its one class."""

import numpy as np

class PolicyStep:
    def __init__(
        self,
        theta: np.ndarray,
        value_trace: np.ndarray,
        policy_trace: np.ndarray,
        learning_trace: np.ndarray,
        normaliser: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None,
        layers: list[tuple[int, int, int, int, int, float]],
        critic_weight: float,
        gamma_lambda: float,
        kappa: float,
        policy_kappa: float,
        averages: list[np.ndarray],
        onlines: list[np.ndarray],
    ) -> None: ...
    def act(self, features: np.ndarray, learning: bool, uniform: float) -> tuple[int, float]: ...
    def value(self, features: np.ndarray) -> float: ...
    def learn(self, td: float, alpha: float, alpha_policy: float, ent_coef: float, apply: bool) -> float: ...
    def average(self, rate: float) -> None: ...
