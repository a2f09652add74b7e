"""Tune's PopulationBasedTraining with synchronous mode surviving a restore."""

from ray.tune.schedulers import PopulationBasedTraining


class ResumablePBT(PopulationBasedTraining):
    """On restore Tune rebuilds the scheduler from its initial state while the trials come
    back at later iterations. Synchronous PBT then sets its next sync point to the furthest
    trial's time; only trials strictly behind it may run, so that trial and, once the
    others finish, every trial stays PAUSED for good (ray PR #48616, not merged). Keep the
    next sync point a perturbation interval past the furthest trial."""

    def on_trial_result(self, tune_controller, trial, result):
        sync_before = self._next_perturbation_sync
        decision = super().on_trial_result(tune_controller, trial, result)
        if self._synch and self._next_perturbation_sync != sync_before:  # a perturbation step ran
            furthest = max(state.last_train_time for state in self._trial_state.values())
            if self._next_perturbation_sync <= furthest:
                self._next_perturbation_sync = furthest + self._perturbation_interval
        return decision
