"""rliable's statistics as the benchmarks use them, against examples worked by hand."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from sb3_selfreflect.experiments import statistics


def test_iqm_is_the_mean_of_the_middle_half() -> None:
    # Skewed, so that the mean (15.2) is not the IQM (a symmetric sample cannot tell them apart).
    values = np.array([100.0, 0.0, 5.0, 1.0, 6.0, 2.0, 4.5, 3.0])
    estimate = statistics.iqm(values)
    assert estimate.point == pytest.approx((2 + 3 + 4.5 + 5) / 4)
    assert 0.0 <= estimate.low <= estimate.point <= estimate.high <= 100.0
    # Two tasks pool their runs: the middle half of all eight values.
    matrix = np.array([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0], [3.0, 13.0]])
    assert statistics.aggregate({"m": matrix})["m"].point == pytest.approx((2 + 3 + 10 + 11) / 4)
    assert statistics.aggregate({"m": matrix}, "median")["m"].point == pytest.approx(6.5)


def test_constant_scores_have_a_zero_width_interval() -> None:
    assert tuple(statistics.iqm([0.8] * 10)) == pytest.approx((0.8, 0.8, 0.8))


def test_the_interval_is_the_seeds_on_every_call_and_leaves_numpys_generator_alone() -> None:
    # rliable resamples by the global np.random (not the random_state it is given): unseeded, the
    # same scores gave a new interval on each call (0.5525, then 0.5566, then 0.5558 for these).
    scores = [0.51, 0.735, 0.49, 0.735, 0.715, 0.61, 0.47, 0.705, 0.73, 0.715]
    np.random.seed(123)
    expected_draw = np.random.random()
    np.random.seed(123)
    first = statistics.iqm(scores)
    assert np.random.random() == expected_draw
    np.random.random(5)  # the caller's generator moves on: the interval does not
    assert statistics.iqm(scores) == first
    assert statistics.iqm(scores, seed=1) != first
    pair = statistics.probability_of_improvement(scores, scores[::-1], reps=200)
    assert statistics.probability_of_improvement(scores, scores[::-1], reps=200) == pair


def test_paired_difference_interval_by_hand() -> None:
    # Nine gains of 1 and one 0: a resampled mean is 1 − (zeros drawn)/10 with zeros ~ Binomial(10, 0.1).
    # P(mean <= 0.6) = P(zeros >= 4) = 0.013 < 2.5 % <= P(zeros >= 3) = 0.070, so the lower bound is 0.7;
    # P(mean = 1) = 0.9^10 = 0.35 > 2.5 %, so the upper bound is 1.
    full, ablation = np.ones(10), np.zeros(10)
    full[3] = 0.0
    estimate = statistics.paired_difference(full, ablation)
    assert tuple(estimate) == pytest.approx((0.9, 0.7, 1.0))
    with pytest.raises(ValueError, match="same shape"):
        statistics.paired_difference([1.0, 0.0], [1.0])


def test_probability_of_improvement_by_hand() -> None:
    # Pairs (x, y) with x > y: 1>0; 2>0; 3>0, 3>2, 3>2 → 5 wins, plus 2 ties (2 vs 2) at half: 6 / 9.
    estimate = statistics.probability_of_improvement([1.0, 2.0, 3.0], [0.0, 2.0, 2.0], reps=300)
    assert estimate.point == pytest.approx(6 / 9)
    assert 0.0 <= estimate.low <= estimate.point <= estimate.high <= 1.0
    assert statistics.probability_of_improvement([1.0, 1.0], [1.0, 1.0], reps=10).point == 0.5
    assert statistics.probability_of_improvement([1.0, 1.0], [0.0, 0.0], reps=10).point == 1.0


def test_performance_profile_is_the_share_of_runs_above_tau(tmp_path) -> None:
    taus = np.array([0.0, 0.5, 1.0])
    profiles, bands = statistics.performance_profiles({"a": [0.0, 0.5, 1.0, 1.0]}, taus)
    assert profiles["a"] == pytest.approx([0.75, 0.5, 0.0])
    assert bands["a"].shape == (2, 3)
    assert np.all(bands["a"][0] <= profiles["a"]) and np.all(profiles["a"] <= bands["a"][1])
    figure = Figure()
    statistics.plot_performance_profiles({"a": [0, 1], "b": [0.5, 0.5]}, np.linspace(0, 1, 5), figure.subplots(), "x")
    figure.savefig(tmp_path / "profile.png")
    assert (tmp_path / "profile.png").stat().st_size > 1000


def test_bad_scores_and_statistics_are_named() -> None:
    with pytest.raises(ValueError, match="one value per run or a \\(runs, tasks\\) matrix"):
        statistics.iqm(np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="unknown statistic 'mode'"):
        statistics.aggregate({"a": [1.0]}, "mode")
