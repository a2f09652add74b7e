"""Tune's PopulationBasedTraining with two bugs of its synchronous mode worked around, and
no exploit of a member whose critic has collapsed."""

from ray.tune.experiment import Trial
from ray.tune.schedulers import PopulationBasedTraining

from tuning.collapse import EXPLAINED_VARIANCE_PATH, THRESHOLD


def _explained_variance(result: dict) -> float:
    """The critic's explained variance over the batch in a (flattened) result; 0 without."""
    value = result.get("/".join(EXPLAINED_VARIANCE_PATH))
    return 0.0 if value is None else float(value)


class SynchronousPBT(PopulationBasedTraining):
    """No donor with a collapsed critic. PBT copies the upper quantile's members into the
    lower one's. A member whose critic explains less than `donor_min_explained_variance`
    (default tuning/collapse.py's THRESHOLD) of the return's variance (explained variance
    over the batch, its latest result) may
    score well on the training return for a while, but a copy of it keeps a critic that
    gives PPO a constant baseline (results/pbt/, session 14: both members whose critics
    had learned were replaced by such copies). Such members stay in the population and can
    be replaced, but are never donors; with no donor left, no member is replaced.

    1. After a restore. Tune rebuilds the scheduler from its initial state while the
    trials come back at later iterations. Synchronous PBT then sets its next sync point to
    the furthest trial's time; only trials strictly behind it may run, so that trial and,
    once the others finish, every trial stays PAUSED for good (ray PR #48616, not merged).
    Keep the next sync point a perturbation interval past the furthest trial.

    2. An exploit during a save. The first trial at a sync point is paused with a
    checkpoint; when the last one arrives before that save is done and the paused trial is
    in the lower quantile, PBT pauses it again without a checkpoint. Tune then cancels the
    save but caches a STOP for when it would have finished, and the trial's next save,
    after the exploit, terminates it early without an error (ray issue #57906, PR #61448
    not merged). Drop that stale decision: the trial is PAUSED, its actor gone."""

    def on_trial_result(self, tune_controller, trial, result):
        sync_before = self._next_perturbation_sync
        decision = super().on_trial_result(tune_controller, trial, result)
        if self._synch and self._next_perturbation_sync != sync_before:  # a perturbation step ran
            furthest = max(state.last_train_time for state in self._trial_state.values())
            if self._next_perturbation_sync <= furthest:
                self._next_perturbation_sync = furthest + self._perturbation_interval
        return decision

    def __init__(self, *args, donor_min_explained_variance: float = THRESHOLD, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.donor_min_explained_variance = donor_min_explained_variance

    def _quantiles(self) -> tuple[list[Trial], list[Trial]]:
        lower, upper = super()._quantiles()
        floor = self.donor_min_explained_variance
        donors = [t for t in upper if _explained_variance(self._trial_state[t].last_result or {}) >= floor]
        return (lower, donors) if donors else ([], [])

    def _exploit(self, tune_controller, trial: Trial, trial_to_clone: Trial) -> None:
        pausing_during_save = trial.status != Trial.PAUSED and trial.is_saving
        super()._exploit(tune_controller, trial, trial_to_clone)
        if pausing_during_save:
            # The scheduler gets a wrapper around the controller, which holds the decisions.
            tune_controller._tune_controller._cached_trial_decisions.pop(trial.trial_id, None)
