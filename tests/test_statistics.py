"""analysis/statistics.py against numbers worked out by hand or published."""

import numpy as np
import pytest

from analysis import statistics


def test_boschloo_separates_what_overlapping_wilson_intervals_do_not():
    # exp5 against exp6 falling on flat, seed 0 (issue 29): the intervals overlap.
    assert statistics.boschloo(8, 100, 2, 100) == pytest.approx(0.0562, abs=5e-4)
    assert statistics.boschloo(50, 100, 50, 100) > 0.9  # no evidence of a difference
    assert statistics.boschloo(90, 100, 10, 100) < 1e-20
    # Both none or both all: no difference, where scipy's statistic is undefined (NaN).
    assert statistics.boschloo(0, 100, 0, 100) == 1.0 and statistics.boschloo(100, 100, 50, 50) == 1.0
    with pytest.raises(ValueError, match="successes"):
        statistics.boschloo(101, 100, 2, 100)


def test_probability_of_improvement_counts_pairs_and_halves_ties():
    assert statistics.probability_of_improvement([0.68, 0.80, 0.49], [0.42, 0.21, 0.0]) == 1.0
    assert statistics.probability_of_improvement([0.5], [0.5]) == 0.5
    # 0.6 beats 0.4 and ties 0.6 (1.5 of 2), 0.2 beats neither: 1.5 / 4
    assert statistics.probability_of_improvement([0.6, 0.2], [0.4, 0.6]) == pytest.approx(0.375)
    low, high = statistics.probability_of_improvement_interval([0.6, 0.2], [0.4, 0.6], resamples=2000)
    assert 0.0 <= low <= 0.375 <= high <= 1.0


def test_permutation_test_is_exact_and_three_seeds_a_side_cannot_reach_5_percent():
    # Completely separated: the 2 most extreme of the C(6, 3) = 20 splits.
    assert statistics.permutation_test([3.0, 4.0, 5.0], [0.0, 1.0, 2.0]) == pytest.approx(2 / 20)
    assert statistics.smallest_permutation_p(3, 3) == pytest.approx(0.1)
    assert statistics.smallest_permutation_p(5, 5) == pytest.approx(2 / 252)
    assert statistics.permutation_test([1.0, 2.0], [1.0, 2.0]) == 1.0
    rng = np.random.default_rng(0)
    separated = statistics.permutation_test(rng.normal(5, 1, 6), rng.normal(0, 1, 6))
    assert separated == pytest.approx(2 / 924)


def test_verdicts():
    assert statistics.verdict(0.01, as_claimed=True) == "holds"
    assert statistics.verdict(0.01, as_claimed=False) == "does not hold"
    assert statistics.verdict(0.1, as_claimed=True) == "cannot be told with these seeds"
