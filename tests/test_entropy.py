"""Algorithm 4 (tuning/entropy.py): the entropy convergence test and its monitor."""

import pickle

import numpy as np

from tuning.entropy import NOT_CONVERGED, EntropyConvergence, entropy_has_converged


def test_entropy_convergence_needs_a_full_window():
    assert not entropy_has_converged([2.0] * 499, window=500, threshold=0.025)
    assert entropy_has_converged([2.0] * 500, window=500, threshold=0.025)


def test_entropy_convergence_uses_the_slope_of_the_last_window():
    rng = np.random.default_rng(0)
    falling = 10.0 - 0.05 * np.arange(600)  # slope -0.05 per iteration
    assert not entropy_has_converged(falling, window=500, threshold=0.025)
    plateau = np.concatenate([falling, 2.0 + rng.normal(0, 0.05, 500)])  # flat + noise
    assert entropy_has_converged(plateau, window=500, threshold=0.025)
    slow = 5.0 - 0.02 * np.arange(500)  # |slope| 0.02 < 0.025
    assert entropy_has_converged(slow, window=500, threshold=0.025)


def entropies_falling_then_flat(iterations: int = 30) -> list[float]:
    return [5.0 - 0.1 * i if i < 15 else 3.5 for i in range(iterations)]


def test_entropy_monitor_reports_the_first_iteration_it_fires_and_keeps_it():
    monitor = EntropyConvergence(window=10, threshold=0.025)
    reports = [monitor.update(i + 1, e) for i, e in enumerate(entropies_falling_then_flat())]
    first = reports[-1]["entropy_converged_at"]
    assert 16 <= first <= 25  # not while falling at 0.1 per iteration; once on the plateau
    assert all(r["entropy_converged_at"] == NOT_CONVERGED for r in reports[: first - 1])
    assert all(r["entropy_converged_at"] == first for r in reports[first - 1 :])
    assert np.isnan(reports[0]["entropy_slope"]) and abs(reports[-1]["entropy_slope"]) < 0.025
    assert pickle.loads(pickle.dumps(monitor)).converged_at == first


def test_entropy_monitor_replayed_from_history_continues_as_if_never_interrupted():
    history = list(enumerate(entropies_falling_then_flat(), start=1))
    straight = EntropyConvergence(window=10, threshold=0.025)
    expected = [straight.update(i, e) for i, e in history]
    resumed = EntropyConvergence(window=10, threshold=0.025)
    resumed.replay(history[:12])  # a checkpoint at iteration 12
    assert [resumed.update(i, e) for i, e in history[12:]] == expected[12:]
