"""A trial that fails on its own training is not retried, whatever max_failures says.

Tune retries a failed trial up to FailureConfig.max_failures times from its last
checkpoint, whatever the error. That is right when a node or a trial's process was lost
(RayActorError), and useless for a TrainingFailure (tuning/callbacks.py: non-finite losses
or weights, every env runner dead, nothing sampled): restarted from the same checkpoint
with the same seed, it fails again at the same iteration, max_failures times over. Tune
has no setting for which errors to retry; `dont_retry_training_failures` makes its failure
handling see max_failures = 0 for a TrainingFailure alone.
"""

from typing import Any

from tuning.callbacks import TrainingFailure

_PATCHED = "_drs_training_failures_not_retried"


def is_training_failure(error: BaseException | None) -> bool:
    """Whether a trial's error (Tune gets the trainable's exception as a RayTaskError whose
    `cause` is the original) is a TrainingFailure."""
    return isinstance(getattr(error, "cause", error), TrainingFailure)


def dont_retry_training_failures() -> None:
    """Wrap TuneController._process_trial_failure (where Tune counts a failure and asks
    Trial.should_recover): during a TrainingFailure's handling the trial's max_failures is
    0, so that it ends in ERROR at once; every other error is handled as Tune does."""
    from ray.tune.execution.tune_controller import TuneController

    process = TuneController._process_trial_failure
    if getattr(process, _PATCHED, False):
        return

    def process_trial_failure(self: Any, trial: Any, exception: BaseException) -> None:
        if not is_training_failure(exception):
            return process(self, trial, exception)
        allowed, trial.max_failures = trial.max_failures, 0
        try:
            return process(self, trial, exception)
        finally:
            trial.max_failures = allowed

    setattr(process_trial_failure, _PATCHED, True)
    TuneController._process_trial_failure = process_trial_failure
