"""Algorithm 4 (entropy convergence) as a monitor, and the Tune stoppers.

The thesis's experiments end at N_train = 1000 iterations (sections 4.2.2.1, 4.5). As
implemented here algorithm 4 (S = 500, |slope| < 0.025 per iteration) fires at iteration
500 for any entropy that falls slower than 0.025 per iteration, e.g. 11.7 -> 2 over 900
iterations, so it would end every run at half the thesis's length. It is therefore
evaluated every iteration and reported (`drs/entropy_slope`, `drs/entropy_converged_at`,
see tuning/callbacks.py); stopping on it is an explicit opt-in (`stop.entropy_converged`).
"""

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from ray.tune import Stopper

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


def result_entropy(result: dict) -> float | None:
    """The policy entropy of a (nested) training result, None without a learner update."""
    value = result
    for key in ENTROPY_PATH:
        value = value.get(key) if isinstance(value, dict) else None
    return None if value is None else float(value)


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


class EntropyConvergedStopper(Stopper):
    """Opt-in (`stop.entropy_converged: true`): stops a trial once algorithm 4 has fired,
    as the callback reports it in `drs/entropy_converged_at`."""

    def __call__(self, trial_id: str, result: dict) -> bool:
        return result.get("drs", {}).get("entropy_converged_at", NOT_CONVERGED) != NOT_CONVERGED

    def stop_all(self) -> bool:
        return False


class ResultLimitStopper(Stopper):
    """Stops a trial once a top-level result value reaches a limit (e.g. env steps)."""

    def __init__(self, key: str, limit: float) -> None:
        self.key, self.limit = key, limit

    def __call__(self, trial_id: str, result: dict) -> bool:
        value = result.get(self.key)
        return value is not None and value >= self.limit

    def stop_all(self) -> bool:
        return False


class EntropyConvergenceStopper(Stopper):
    """What `stop.entropy_convergence` built before algorithm 4 became a monitor: kept so
    that runs started then (their tuner.pkl holds one) can still be resumed. It no longer
    stops anything; algorithm 4 is reported by the callback (drs/entropy_converged_at)."""

    def __call__(self, trial_id: str, result: dict) -> bool:
        return False

    def stop_all(self) -> bool:
        return False

    def __setstate__(self, state: dict) -> None:  # the old window, threshold, entropies
        self.__dict__.update(state)
