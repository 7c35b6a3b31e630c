"""Streaming statistics for the online learner: a running mean and variance, and reward scaling by it."""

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
        self._std: dict[str, float | th.Tensor] = {}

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
        if self.count < 2:
            return th.ones_like(self.m2)
        return self.m2 / (self.count - 1)

    def std(self) -> th.Tensor:
        """:return: √(variance + ε)"""
        return th.sqrt(self.var + self.epsilon)

    def normalize(self, x: th.Tensor) -> th.Tensor:
        """:return: (x − mean) / √(variance + ε), in the dtype of ``x``"""
        # The standard deviation once per update (this runs twice per learning step), and after a load.
        count = float(self.count)
        if self._std.get("count") != count:
            self._std.update(count=count, std=self.std())
        return ((x - self.mean) / self._std["std"]).to(x.dtype)


class RewardScaler(nn.Module):
    """
    Scale rewards by the running standard deviation of the discounted return, as streaming deep RL
    does (Elsayed, Vasan & Mahmood 2024, "ScaleReward"): within an episode u ← γ u + r, then
    r / √(Var[u] + ε), the variance running over every step seen. Not centred: the sign of every
    reward is kept.

    :param gamma: the discount factor of the return
    """

    trace: th.Tensor

    def __init__(self, gamma: float) -> None:
        super().__init__()
        self.gamma = gamma
        self.stats = RunningMeanVar(())
        self.register_buffer("trace", th.zeros((), dtype=th.float64))

    def reset(self) -> None:
        """A new episode: its return starts from 0."""
        self.trace.zero_()

    def scale(self, reward: float) -> float:
        """
        :param reward: the environment's reward
        :return: the scaled reward
        """
        self.trace.mul_(self.gamma).add_(reward)
        self.stats.update(self.trace)
        return float(reward / self.stats.std())
