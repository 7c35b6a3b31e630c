"""Summaries of per-seed results: the interquartile mean and its bootstrap confidence interval."""

from collections.abc import Callable

import numpy as np


def iqm(values: np.ndarray | list[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (the plain mean for fewer than 3 values)."""
    ordered = np.sort(np.asarray(values, dtype=float))
    cut = len(ordered) // 4
    return float(ordered[cut : len(ordered) - cut].mean()) if len(ordered) > 2 else float(ordered.mean())


def bootstrap_ci(
    values: np.ndarray | list[float],
    statistic: Callable[[np.ndarray], float],
    rng: np.random.Generator,
    n: int = 2000,
) -> tuple[float, float]:
    """
    :param values: one value per seed
    :param statistic: e.g. :func:`iqm` or ``np.mean``
    :param rng: the resampling generator
    :param n: bootstrap resamples
    :return: the 95 % percentile interval of ``statistic`` over resamples of the seeds
    """
    values = np.asarray(values, dtype=float)
    samples = [statistic(rng.choice(values, len(values))) for _ in range(n)]
    return float(np.percentile(samples, 2.5)), float(np.percentile(samples, 97.5))
