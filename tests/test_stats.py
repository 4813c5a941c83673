"""ctoprl.stats against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from ctoprl.report import stats


def test_iqm_of_known_arrays():
    # 8 values: the middle 50% are 3, 4, 5, 6.
    assert stats.iqm([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)
    # 5 values: int(0.25 * 5) = 1 cut at each end -> mean(2, 3, 4); the outlier is ignored.
    assert stats.iqm(np.array([4, 1, 100, 3, 2])) == pytest.approx(3.0)
    # Per-task arrays of different lengths are pooled (runs x tasks).
    assert stats.iqm([[1, 8, 2], [7, 3, 6, 4, 5]]) == pytest.approx(4.5)
    # NaN runs (no score yet) are dropped.
    assert stats.iqm([1, 2, 3, 4, 5, 6, 7, 8, np.nan]) == pytest.approx(4.5)


def test_iqm_of_nothing_raises():
    with pytest.raises(ValueError):
        stats.iqm([])


def test_mann_whitney_probability_counts_ties_half():
    # pairs: (1,1) tie, (1,0) win, (2,1) win, (2,0) win -> 3.5 / 4
    assert stats.mann_whitney_probability([1, 2], [1, 0]) == pytest.approx(0.875)
    assert stats.mann_whitney_probability([1], [1]) == pytest.approx(0.5)
    assert stats.mann_whitney_probability([0, 0], [1, 2]) == pytest.approx(0.0)


def test_probability_of_improvement_averages_tasks():
    # task 1: 0.875, task 2: 3 < 4 -> 0; mean 0.4375
    assert stats.probability_of_improvement([[1, 2], [3]], [[1, 0], [4]]) == pytest.approx(0.4375)
    # a task where one side has no runs is skipped
    assert stats.probability_of_improvement([[1, 2], []], [[1, 0], [4]]) == pytest.approx(0.875)
    with pytest.raises(ValueError):
        stats.probability_of_improvement([[]], [[1.0]])
    with pytest.raises(ValueError):
        stats.probability_of_improvement([[1.0]], [[1.0], [2.0]])


def test_percentile_interval():
    assert stats.percentile_interval(np.arange(101), 0.9) == pytest.approx((5.0, 95.0))
    with pytest.raises(ValueError):
        stats.percentile_interval([1.0, 2.0], 1.5)


def test_stratified_resample_stays_within_tasks():
    rng = np.random.default_rng(0)
    a, b = stats.stratified_resample([[0.0, 1.0, 2.0], [10.0, 11.0]], reps=50, rng=rng)
    assert a.shape == (50, 3) and b.shape == (50, 2)
    assert set(np.unique(a)) <= {0.0, 1.0, 2.0}
    assert set(np.unique(b)) <= {10.0, 11.0}


def test_iqm_ci_contains_point_and_is_deterministic():
    tasks = [[1.0, 2.0, 3.0, 4.0, 5.0], [2.0, 4.0, 6.0], [0.5, 1.5, 2.5, 9.0]]
    e1 = stats.iqm_ci(tasks, reps=500, seed=3)
    e2 = stats.iqm_ci(tasks, reps=500, seed=3)
    e3 = stats.iqm_ci(tasks, reps=500, seed=4)
    assert e1 == e2
    assert e1 != e3
    assert e1.value == pytest.approx(stats.iqm(tasks))
    assert e1.low < e1.value < e1.high
    assert e1.contains(e1.value)


def test_iqm_ci_of_constant_scores_is_a_point():
    e = stats.iqm_ci([[2.0, 2.0], [2.0, 2.0, 2.0]], reps=100)
    assert (e.value, e.low, e.high) == (2.0, 2.0, 2.0)


def test_probability_of_improvement_ci():
    x = [[5.0, 6.0, 7.0], [1.0, 2.0, 3.0]]
    y = [[4.0, 5.0, 6.0], [1.0, 2.0, 3.0]]
    e = stats.probability_of_improvement_ci(x, y, reps=500, seed=1)
    # task 1: wins 6 of 9 pairs, ties 2 -> (6 + 1) / 9; task 2: identical -> 0.5
    assert e.value == pytest.approx((7 / 9 + 0.5) / 2)
    assert 0.0 <= e.low <= e.value <= e.high <= 1.0
    assert e == stats.probability_of_improvement_ci(x, y, reps=500, seed=1)
    # complete separation: every replicate is 1
    e = stats.probability_of_improvement_ci([[10.0, 11.0]], [[0.0, 1.0]], reps=100)
    assert (e.value, e.low, e.high) == (1.0, 1.0, 1.0)
