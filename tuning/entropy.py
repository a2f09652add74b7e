"""Algorithm 4 (hasEntropyConverged, appendix A.2) and its per-iteration monitor: pure
numbers, below the Tune stoppers (tuning/stoppers.py), the RLlib callback that reports it
(tuning/callbacks.py) and the experiment validation that checks its parameters."""

from collections import deque
from dataclasses import dataclass, field

import numpy as np

ENTROPY_PATH = ("learners", "default_policy", "entropy")
ENTROPY_WINDOW, ENTROPY_THRESHOLD = 500, 0.025  # appendix A.2: S and threshold
NOT_CONVERGED = -1  # drs/entropy_converged_at until algorithm 4 first fires


def entropy_slope(entropies: list[float] | np.ndarray, window: int) -> float:
    """Slope per iteration of the least-squares line through the last `window` values
    (NaN with fewer)."""
    if len(entropies) < window:
        return float("nan")
    recent = np.asarray(list(entropies)[-window:], dtype=np.float64)
    return float(np.polyfit(np.arange(window), recent, deg=1)[0])


def entropy_has_converged(entropies: list[float] | np.ndarray, window: int, threshold: float) -> bool:
    """Algorithm 4, hasEntropyConverged: with at least `window` values, the slope of the
    least-squares line through the last `window` of them is below `threshold` in size."""
    return bool(abs(entropy_slope(entropies, window)) < threshold)  # NaN (too few) -> False


def result_value(result: dict, path: tuple[str, ...]) -> float | None:
    """The number at `path` of a (nested) training result, None where it has none."""
    value = result
    for key in path:
        value = value.get(key) if isinstance(value, dict) else None
    return None if value is None else float(value)


def result_entropy(result: dict) -> float | None:
    """The policy entropy of a training result, None without a learner update."""
    return result_value(result, ENTROPY_PATH)


@dataclass
class EntropyConvergence:
    """Algorithm 4 evaluated after every iteration: the entropy window, and the first
    iteration at which it fired (NOT_CONVERGED until then)."""

    window: int = ENTROPY_WINDOW
    threshold: float = ENTROPY_THRESHOLD
    entropies: deque = field(default_factory=deque)
    converged_at: int = NOT_CONVERGED

    def __post_init__(self) -> None:
        if not isinstance(self.window, int) or self.window < 2:
            raise ValueError(f"entropy_convergence.window must be an integer, at least 2, got {self.window}")
        if not 0 < self.threshold < 1:
            raise ValueError(f"entropy_convergence.threshold must be in (0, 1), got {self.threshold}")
        self.entropies = deque(self.entropies, maxlen=self.window)

    def update(self, iteration: int, entropy: float) -> dict[str, float]:
        self.entropies.append(entropy)
        if self.converged_at == NOT_CONVERGED and entropy_has_converged(
            self.entropies, self.window, self.threshold
        ):
            self.converged_at = iteration
        slope = entropy_slope(self.entropies, self.window)
        return {"entropy_slope": slope, "entropy_converged_at": self.converged_at}

    def replay(self, history: list[tuple[int, float]]) -> None:
        """Rebuild the window (and the first firing) from (iteration, entropy) pairs of
        the iterations before a restore, in order."""
        for iteration, entropy in history:
            self.update(iteration, entropy)
