"""One PBT member's hyperparameter schedule replayed on a run of its own (issue 30: a
sweep's final values alone need not reproduce what its member reached).

    scheduler:
      type: PopulationBasedTrainingReplay
      policy_file: results/pbt_refine/pbt_policies/member1.txt   # Tune's pbt_policy_<trial>.txt

Tune's PopulationBasedTrainingReplay sets the recorded member's whole config at each change,
its seed included. This replay changes only the hyperparameters PBT moved (the keys whose
values differ between the recorded configs, the seed aside) and keeps the rest of the run's
own config: its seed, env and evaluation. Weights are not copied: the schedule trains one
policy from scratch.
"""

from ray.tune.experiment import Trial
from ray.tune.schedulers import PopulationBasedTrainingReplay

from tuning.pbt_block import read_schedule
from tuning.synchronous_pbt import drop_stale_decision


class ScheduleReplay(PopulationBasedTrainingReplay):
    """Tune's replay (at the result of a recorded iteration: checkpoint, pause, restart with
    the new values), with only the replayed keys taken from the policy file. A trial that
    comes back from `drs resume` starts with the values in force at its iteration. Tune's
    replay pauses the trial while its save is in flight, which leaves a STOP that ended the
    first pbt_refine_replay run at its next checkpoint (iteration 110): dropped."""

    def __init__(self, policy_file: str) -> None:
        super().__init__(policy_file)
        self.start_values, self.changes = read_schedule(policy_file)

    def on_trial_add(self, tune_controller, trial: Trial) -> None:
        if self._trial:
            raise ValueError("a schedule replay trains one trial (num_samples 1)")
        self._trial = trial
        done = (trial.last_result or {}).get("training_iteration", 0)
        in_force = self.start_values
        for step, values in self.changes:
            if step <= done:
                in_force = values
        self.config = self.current_config = {**trial.config, **in_force}
        self._policy = [(step, {**trial.config, **values}) for step, values in self.changes if step > done]
        self._policy_iter = iter(self._policy)
        self._next_policy = next(self._policy_iter, None)
        trial.set_config(self.config)

    def on_trial_result(self, tune_controller, trial: Trial, result: dict) -> str:
        changes = self._num_perturbations
        decision = super().on_trial_result(tune_controller, trial, result)
        if self._num_perturbations != changes:
            drop_stale_decision(tune_controller, trial)
        return decision
