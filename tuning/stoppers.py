"""Tune stoppers: the entropy-convergence test of algorithm 4 and plain result limits."""

from collections import defaultdict, deque

import numpy as np
from ray.tune import Stopper

ENTROPY_PATH = ("learners", "default_policy", "entropy")


def entropy_has_converged(entropies: list[float] | np.ndarray, window: int, threshold: float) -> bool:
    """Algorithm 4, hasEntropyConverged: with at least `window` values, the slope of the
    least-squares line through the last `window` of them is below `threshold` in size."""
    if len(entropies) < window:
        return False
    recent = np.asarray(entropies[-window:], dtype=np.float64)
    slope = np.polyfit(np.arange(window), recent, deg=1)[0]
    return bool(abs(slope) < threshold)


class EntropyConvergenceStopper(Stopper):
    """Stops a trial once its policy entropy has converged (algorithm 4, appendix A.2:
    window S = 500 iterations, threshold 0.025 per iteration)."""

    def __init__(self, window: int = 500, threshold: float = 0.025) -> None:
        if window < 2:
            raise ValueError(f"entropy_convergence.window must be at least 2, got {window}")
        if not 0 < threshold < 1:
            raise ValueError(f"entropy_convergence.threshold must be in (0, 1), got {threshold}")
        self.window, self.threshold = window, threshold
        self._entropies: dict[str, deque] = defaultdict(lambda: deque(maxlen=window))

    def __call__(self, trial_id: str, result: dict) -> bool:
        entropy = result
        for key in ENTROPY_PATH:
            entropy = entropy.get(key) if isinstance(entropy, dict) else None
        if entropy is None:  # no learner update in this result
            return False
        history = self._entropies[trial_id]
        history.append(float(entropy))
        return entropy_has_converged(list(history), self.window, self.threshold)

    def stop_all(self) -> bool:
        return False

    def __getstate__(self) -> dict:  # a defaultdict of a lambda does not pickle
        return {"window": self.window, "threshold": self.threshold, "entropies": dict(self._entropies)}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["window"], state["threshold"])
        self._entropies.update(state["entropies"])


class ResultLimitStopper(Stopper):
    """Stops a trial once a top-level result value reaches a limit (e.g. env steps)."""

    def __init__(self, key: str, limit: float) -> None:
        self.key, self.limit = key, limit

    def __call__(self, trial_id: str, result: dict) -> bool:
        value = result.get(self.key)
        return value is not None and value >= self.limit

    def stop_all(self) -> bool:
        return False
