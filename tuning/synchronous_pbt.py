"""Tune's PopulationBasedTraining with three bugs of its synchronous mode worked around, and
no exploit of a member whose critic has collapsed."""

from ray.tune.experiment import Trial
from ray.tune.schedulers import PopulationBasedTraining

from tuning.collapse import EXPLAINED_VARIANCE_PATH, THRESHOLD


def _explained_variance(result: dict) -> float:
    """The critic's explained variance over the batch in a (flattened) result; 0 without."""
    value = result.get("/".join(EXPLAINED_VARIANCE_PATH))
    return 0.0 if value is None else float(value)


def drop_stale_decision(tune_controller, trial: Trial) -> None:
    """Forget the STOP Tune caches for a trial paused while it saves (ray issue #57906):
    it would end the trial, silently, at its next save after the restart."""
    # The scheduler gets a wrapper around the controller, which holds the decisions.
    tune_controller._tune_controller._cached_trial_decisions.pop(trial.trial_id, None)


class _FailedMembersLeftOut:
    """The controller as synchronous PBT sees it. Tune counts every trial that has not
    TERMINATED as live, a failed one too, so the population would wait for a failed member
    at the next sync point for good (session 22: every member PAUSED, Tune warning about
    resources once a minute)."""

    def __init__(self, controller, failed: set[str]) -> None:
        self._controller, self._failed = controller, failed

    def __getattr__(self, name: str):
        return getattr(self._controller, name)

    def get_live_trials(self) -> list[Trial]:
        return [
            t
            for t in self._controller.get_live_trials()
            if t.trial_id not in self._failed and t.status != Trial.ERROR
        ]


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
    not merged). Drop that stale decision: the trial is PAUSED, its actor gone.

    3. A member that fails for good. Tune keeps it among the live trials, and the others
    wait for it at the next sync point for ever. It leaves the population instead: never a
    donor, never compared, not waited for; where the others already wait, the perturbation
    it held back runs at once."""

    def on_trial_result(self, tune_controller, trial, result):
        sync_before = self._next_perturbation_sync
        controller = _FailedMembersLeftOut(tune_controller, self._failed)
        decision = super().on_trial_result(controller, trial, result)
        if self._synch and self._next_perturbation_sync != sync_before:  # a perturbation step ran
            furthest = max(state.last_train_time for state in self._trial_state.values())
            if self._next_perturbation_sync <= furthest:
                self._next_perturbation_sync = furthest + self._perturbation_interval
        return decision

    def __init__(self, *args, donor_min_explained_variance: float = THRESHOLD, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.donor_min_explained_variance = donor_min_explained_variance
        self._failed: set[str] = set()  # trial ids of the members that failed for good

    def on_trial_error(self, tune_controller, trial: Trial) -> None:
        super().on_trial_error(tune_controller, trial)
        if trial.should_recover():  # Tune retries it (max_failures): it stays a member
            return
        self._failed.add(trial.trial_id)
        self._trial_state[trial].last_score = float("nan")  # out of the quantiles
        if not self._synch:
            return
        live = _FailedMembersLeftOut(tune_controller, self._failed).get_live_trials()
        waiting = [
            t
            for t in live
            if t.status == Trial.PAUSED
            and self._trial_state[t].last_train_time >= self._next_perturbation_sync
        ]
        if live and len(waiting) == len(live):  # the failed member was the last one awaited
            self.on_trial_result(tune_controller, waiting[-1], self._trial_state[waiting[-1]].last_result)

    def _quantiles(self) -> tuple[list[Trial], list[Trial]]:
        lower, upper = super()._quantiles()
        floor = self.donor_min_explained_variance
        donors = [t for t in upper if _explained_variance(self._trial_state[t].last_result or {}) >= floor]
        return (lower, donors) if donors else ([], [])

    def _exploit(self, tune_controller, trial: Trial, trial_to_clone: Trial) -> None:
        pausing_during_save = trial.status != Trial.PAUSED and trial.is_saving
        super()._exploit(tune_controller, trial, trial_to_clone)
        if pausing_during_save:
            drop_stale_decision(tune_controller, trial)
