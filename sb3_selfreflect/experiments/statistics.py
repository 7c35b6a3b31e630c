"""
Statistics of per-seed results by rliable (Agarwal et al. 2021, "Deep RL at the Edge of the
Statistical Precipice"): interquartile mean and other aggregates with stratified bootstrap
confidence intervals, probability of improvement, performance profiles.

Scores are ``(runs, tasks)`` matrices, one row per seed; a single task is one column.
"""

import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from rliable import library, metrics

# Bootstrap resamples: rliable's 50 000 default is slow for many small matrices; 2 000 keeps the
# 95 % bounds steady to about ±0.01 on success rates.
REPS = 2000
AGGREGATES: dict[str, Callable[[np.ndarray], float]] = {
    "iqm": metrics.aggregate_iqm,
    "mean": metrics.aggregate_mean,
    "median": metrics.aggregate_median,
}


class Estimate(NamedTuple):
    """A point estimate and its 95 % confidence interval."""

    point: float
    low: float
    high: float

    def __str__(self) -> str:
        return f"{self.point:.2f} [{self.low:.2f}, {self.high:.2f}]"


def as_matrix(scores: np.ndarray | Sequence[float]) -> np.ndarray:
    """One value per seed → a ``(runs, 1)`` matrix; a matrix is kept (``(runs, tasks)``)."""
    matrix = np.asarray(scores, dtype=float)
    if matrix.ndim == 1:
        matrix = matrix[:, None]
    if matrix.ndim != 2 or matrix.shape[0] == 0:
        raise ValueError(f"scores must be one value per run or a (runs, tasks) matrix, got shape {matrix.shape}")
    return matrix


def _random_state(seed: int) -> np.random.RandomState:
    return np.random.RandomState(seed)  # rliable hands arch a legacy RandomState


def _estimates(scores: Mapping[str, Any], function: Callable[..., Any], reps: int, seed: int) -> tuple[dict, dict]:
    """
    rliable's interval estimates, drawn from ``seed``, without arch's warning about how rliable
    passes its generator. rliable's ``StratifiedBootstrap`` resamples by the global
    ``np.random.choice`` (rliable 1.2, ``library.py``), not by the ``random_state`` it hands arch,
    so the global generator is seeded here and given back as it was.
    """
    caller = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
            return library.get_interval_estimates(scores, function, reps=reps, random_state=_random_state(seed))
    finally:
        np.random.set_state(caller)


def aggregate(
    scores: Mapping[str, np.ndarray | Sequence[float]], statistic: str = "iqm", reps: int = REPS, seed: int = 0
) -> dict[str, Estimate]:
    """
    :param scores: per variant, its scores (one per run, or a ``(runs, tasks)`` matrix)
    :param statistic: ``"iqm"``, ``"mean"`` or ``"median"`` over all runs and tasks
    :param reps: bootstrap resamples (stratified over tasks)
    :param seed: the resampling seed
    :return: per variant, the statistic and its 95 % percentile interval
    """
    if statistic not in AGGREGATES:
        raise ValueError(f"unknown statistic {statistic!r}; expected one of {sorted(AGGREGATES)}")
    function = AGGREGATES[statistic]
    matrices = {name: as_matrix(values) for name, values in scores.items()}
    points, intervals = _estimates(matrices, lambda x: np.array([function(x)]), reps, seed)
    return {name: Estimate(float(points[name][0]), *map(float, intervals[name][:, 0])) for name in matrices}


def iqm(scores: np.ndarray | Sequence[float], reps: int = REPS, seed: int = 0) -> Estimate:
    """The interquartile mean of one variant's scores and its 95 % stratified bootstrap interval."""
    return aggregate({"scores": scores}, "iqm", reps, seed)["scores"]


def probability_of_improvement(
    x: np.ndarray | Sequence[float], y: np.ndarray | Sequence[float], reps: int = REPS, seed: int = 0
) -> Estimate:
    """
    P(X > Y): the chance that a run of X scores above a run of Y on the same task (ties count
    half), averaged over tasks, with a 95 % interval from resampling X's and Y's runs independently.
    """
    pair = (as_matrix(x), as_matrix(y))
    points, intervals = _estimates({"pair": pair}, metrics.probability_of_improvement, reps, seed)
    return Estimate(float(points["pair"]), *map(float, np.ravel(intervals["pair"])))


def paired_difference(
    x: np.ndarray | Sequence[float], y: np.ndarray | Sequence[float], reps: int = REPS, seed: int = 0
) -> Estimate:
    """The mean of X − Y over seeds paired by index, with a 95 % interval from resampling the pairs."""
    x, y = as_matrix(x), as_matrix(y)
    if x.shape != y.shape:
        raise ValueError(f"paired scores need the same shape, got {x.shape} and {y.shape}")
    return aggregate({"difference": x - y}, "mean", reps, seed)["difference"]


def performance_profiles(
    scores: Mapping[str, np.ndarray | Sequence[float]], taus: np.ndarray, reps: int = REPS, seed: int = 0
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """
    Run-score distributions: per variant, the share of runs scoring above each τ, with its
    ``(2, len(taus))`` 95 % band (rliable's profile, with a seeded bootstrap).
    """
    taus = np.asarray(taus, dtype=float)
    matrices = {name: as_matrix(values) for name, values in scores.items()}
    return _estimates(matrices, lambda x: (x[..., None] > taus).mean(axis=(0, 1)), reps, seed)


def plot_performance_profiles(
    scores: Mapping[str, np.ndarray | Sequence[float]], taus: np.ndarray, axis: Any, xlabel: str, seed: int = 0
) -> None:
    """Draw :func:`performance_profiles` on a matplotlib axis with rliable's plotting."""
    from rliable import plot_utils

    profiles, bands = performance_profiles(scores, taus, seed=seed)
    plot_utils.plot_performance_profiles(
        profiles,
        np.asarray(taus),
        performance_profile_cis=bands,
        ax=axis,
        xlabel=xlabel,
        ylabel="share of runs with score > τ",
        labelsize="medium",
        ticklabelsize="small",
    )
    axis.legend(fontsize=7, loc="lower left")  # the lines carry the variants' names; the bands none
