"""The Tune stoppers, algorithm 4 (tuning/entropy.py) among them as an opt-in.

The thesis's experiments end at N_train = 1000 iterations (sections 4.2.2.1, 4.5). As
implemented here algorithm 4 (S = 500, |slope| < 0.025 per iteration) fires at iteration
500 for any entropy that falls slower than 0.025 per iteration, e.g. 11.7 -> 2 over 900
iterations, so it would end every run at half the thesis's length. It is therefore
evaluated every iteration and reported (`drs/entropy_slope`, `drs/entropy_converged_at`,
see tuning/callbacks.py); stopping on it is an explicit opt-in (`stop.entropy_converged`).
"""

from ray.tune import Stopper

from tuning.entropy import NOT_CONVERGED


class EntropyConvergedStopper(Stopper):
    """Opt-in (`stop.entropy_converged: true`): stops a trial once algorithm 4 has fired,
    as the callback reports it in `drs/entropy_converged_at`."""

    def __call__(self, trial_id: str, result: dict) -> bool:
        return result.get("drs", {}).get("entropy_converged_at", NOT_CONVERGED) != NOT_CONVERGED

    def stop_all(self) -> bool:
        return False


class CriticCollapsedStopper(Stopper):
    """Opt-in (`stop.critic_collapsed: true`): stops a trial whose critic has collapsed
    (tuning/collapse.py), so that a campaign spends its hours on another seed."""

    def __call__(self, trial_id: str, result: dict) -> bool:
        return bool(result.get("drs", {}).get("critic_collapsed", 0))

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
