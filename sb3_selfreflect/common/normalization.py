"""Streaming statistics for the online learner: a running mean and variance, and reward scaling by it."""

import math

import torch as th
from torch import nn


class RunningMeanVar(nn.Module):
    """
    Welford's running mean and sample variance of a stream, one sample at a time, kept as torch
    buffers (so that they are saved with the module). The variance is 1 until two samples came.

    :param shape: shape of one sample (``()`` for a scalar)
    :param epsilon: added to the variance before its square root
    """

    count: th.Tensor
    mean: th.Tensor
    m2: th.Tensor

    def __init__(self, shape: tuple[int, ...] = (), epsilon: float = 1e-8) -> None:
        super().__init__()
        self.epsilon = epsilon
        self.register_buffer("count", th.zeros((), dtype=th.float64))
        self.register_buffer("mean", th.zeros(shape, dtype=th.float64))
        self.register_buffer("m2", th.zeros(shape, dtype=th.float64))
        self._std: tuple[tuple[int, int], th.Tensor] | None = None

    def update(self, sample: th.Tensor) -> None:
        """:param sample: one sample of ``shape``"""
        # In place: an augmented assignment to a buffer would go through nn.Module.__setattr__ each step.
        sample = sample.detach().to(th.float64)
        self.count.add_(1)
        delta = sample - self.mean
        self.mean.add_(delta / self.count)
        self.m2.add_(delta * (sample - self.mean))

    @property
    def var(self) -> th.Tensor:
        """The sample variance (1 before two samples)."""
        count = float(self.count)
        if count < 2:
            return th.ones_like(self.m2)
        return self.m2 / (count - 1)

    def std(self) -> th.Tensor:
        """:return: √(variance + ε)"""
        return th.sqrt(self.var + self.epsilon)

    def forget_std(self) -> None:
        """Drop the cached standard deviation: the statistics were written where torch counts no version
        (the policy actor's compiled step writes them through numpy views)."""
        self._std = None

    def normalize(self, x: th.Tensor) -> th.Tensor:
        """:return: (x − mean) / √(variance + ε), in the dtype of ``x``"""
        # The standard deviation once per change of the statistics (this runs twice per learning step):
        # every change (update, load, an average's lerp) is in place on the count and bumps its version.
        key = (id(self.count), self.count._version)
        if self._std is None or self._std[0] != key:
            self._std = (key, self.std())
        return ((x - self.mean) / self._std[1]).to(x.dtype)


class RewardScaler:
    """
    Scale rewards by the running standard deviation of the discounted return, as streaming deep RL
    does (Elsayed, Vasan & Mahmood 2024, "ScaleReward"): within an episode u ← γ u + r, then
    r / max(√(Var[u] + ε), ``min_scale``), the variance running over every step seen (Welford's,
    1 before two samples). Not centred: the sign of every reward is kept. The state is plain
    floats, as this runs once per learning step (the Welford update of :class:`RunningMeanVar`
    without a tensor operation per step); the algorithm pickles it with its data.

    :param gamma: the discount factor of the return
    :param min_scale: the divisor is at least this (``1.0``: rewards are only ever scaled down, so
        a sparse goal's first reward, when the spread of the return is still ~1/√steps, is not blown
        up; ``0.0``: streaming deep RL's scaling)
    :param epsilon: added to the variance before its square root
    """

    def __init__(self, gamma: float, min_scale: float = 1.0, epsilon: float = 1e-8) -> None:
        self.gamma = gamma
        self.min_scale = min_scale
        self.epsilon = epsilon
        self.trace = 0.0
        self.count = 0.0
        self.mean = 0.0
        self.m2 = 0.0

    def reset(self) -> None:
        """A new episode: its return starts from 0."""
        self.trace = 0.0

    def std(self) -> float:
        """:return: √(variance of the returns seen + ε)"""
        var = self.m2 / (self.count - 1) if self.count >= 2 else 1.0
        return math.sqrt(var + self.epsilon)

    def scale(self, reward: float) -> float:
        """
        :param reward: the environment's reward
        :return: the scaled reward
        """
        self.trace = self.gamma * self.trace + reward
        self.count += 1
        delta = self.trace - self.mean
        self.mean += delta / self.count
        self.m2 += delta * (self.trace - self.mean)
        return reward / max(self.std(), self.min_scale)
