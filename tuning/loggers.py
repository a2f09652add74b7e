"""Tune's result writers: result.json and progress.csv without losing a restarted trial's
rows, and TensorBoard with a dashboard.

The dashboard (TensorBoard's Custom Scalars tab, LAYOUT): the scalars Tune writes under
ray/tune/<result key>, grouped as Outcome, Return and reward terms, Policy, Critic and PBT
schedule, and the main curves once more over env steps (env_steps/<name>, ENV_STEP_CURVES)
where the Scalars tab's x-axis is the iteration. `drs tensorboard` writes the same tags
and layout from committed learning curves.

Tune's driver writes each trial's result.json and progress.csv into a staging directory
(/tmp/ray/session_*/.../driver_artifacts/<trial>) and syncs it to the run directory every
so often. Whenever a trial that has a checkpoint starts (a PBT exploit, a retried
failure, a resumed run), Ray 2.61's JSON and CSV logger callbacks copy the run
directory's copy of the file over the staging one (`LoggerCallback._restore_from_remote`).
In the driver that wrote it, that copy is the last one synced, so every row written since
was lost, in the staging file and, at the next sync, in the run directory too: a PBT
trial exploited at iteration 2 kept iterations 3-6 only (tests/test_pbt.py caught it).

The copy is needed only where the driver has no file of its own: a run resumed in a new
process (`drs resume`). These callbacks copy then, and otherwise keep the driver's file.
"""

import csv
import math
import os
import pathlib
import shutil
from typing import Any

from ray.tune import Callback
from ray.tune.logger import CSVLoggerCallback, JsonLoggerCallback, TBXLoggerCallback
from ray.tune.result import EXPR_PROGRESS_FILE
from ray.tune.utils import flatten_dict

from tuning.entropy import result_value

TAG_PREFIX = "ray/tune/"  # where Tune's TensorBoard logger puts every result key
RUNNERS, EVALUATION = TAG_PREFIX + "env_runners/", TAG_PREFIX + "evaluation/env_runners/"
LEARNER, HYPER = TAG_PREFIX + "learners/default_policy/", TAG_PREFIX + "drs/hyperparameters/"


def _chart(*tags: str) -> list:
    return ["Multiline", [f"^{tag}$" for tag in tags]]


LAYOUT = {
    "Outcome": {
        "success, training episodes (stochastic policy, last 100)": _chart(RUNNERS + "success_rate"),
        "success, evaluation (deterministic policy, rough / flat)": _chart(
            EVALUATION + "rough/success_rate", EVALUATION + "flat/success_rate"
        ),
        "falling": _chart(RUNNERS + "falling_rate", EVALUATION + "falling_rate"),
        "distance (m)": _chart(RUNNERS + "distance", EVALUATION + "distance"),
        "x velocity (m/s)": _chart(RUNNERS + "mean_x_velocity"),
    },
    "Return and reward terms": {
        "episode return (mean, min, max)": _chart(
            *(RUNNERS + f"episode_return_{s}" for s in ("mean", "min", "max"))
        ),
        "evaluation return": _chart(EVALUATION + "episode_return_mean"),
        "reward terms (sum per episode)": ["Multiline", [f"^{RUNNERS}reward/"]],
        "episode length": _chart(RUNNERS + "episode_len_mean"),
    },
    "Policy": {
        "entropy": _chart(LEARNER + "entropy"),
        "KL and its coefficient": _chart(LEARNER + "mean_kl_loss", LEARNER + "curr_kl_coeff"),
        "policy loss": _chart(LEARNER + "policy_loss"),
        "entropy slope (algorithm 4)": _chart(TAG_PREFIX + "drs/entropy_slope"),
    },
    "Critic": {
        "explained variance (whole batch)": _chart(LEARNER + "vf_explained_var_batch"),
        "value loss (clipped, unclipped)": _chart(LEARNER + "vf_loss", LEARNER + "vf_loss_unclipped"),
        "share of samples the value clip cut": _chart(LEARNER + "vf_clipped_fraction"),
    },
    "PBT schedule": {
        "learning rate": _chart(HYPER + "lr"),
        "clip, lambda, value-loss coefficient": _chart(
            HYPER + "clip_param", HYPER + "lambda", HYPER + "vf_loss_coeff"
        ),
        "entropy coefficient, KL target": _chart(HYPER + "entropy_coeff", HYPER + "kl_target"),
        "epochs, minibatch size": _chart(HYPER + "num_epochs", HYPER + "minibatch_size"),
    },
}
# The main curves over env steps: name -> path in a result.
ENV_STEP_CURVES = {
    "episode_return_mean": ("env_runners", "episode_return_mean"),
    "success_rate": ("env_runners", "success_rate"),
    "falling_rate": ("env_runners", "falling_rate"),
    "distance": ("env_runners", "distance"),
    "vf_explained_var_batch": ("learners", "default_policy", "vf_explained_var_batch"),
    "evaluation_success_rate_rough": ("evaluation", "env_runners", "rough", "success_rate"),
    "evaluation_success_rate_flat": ("evaluation", "env_runners", "flat", "success_rate"),
}
ENV_STEPS_PATH = ("num_env_steps_sampled_lifetime",)
LAYOUT["By env steps"] = {name.replace("_", " "): _chart(f"env_steps/{name}") for name in ENV_STEP_CURVES}


def env_step_scalars(result: dict) -> dict[str, float]:
    """env_steps/<name> -> value for a result's main curves (finite values only; the
    evaluation's only in the iteration that evaluated)."""
    evaluated = result.get("drs", {}).get("evaluated_at") == result.get("training_iteration")
    scalars = {}
    for name, path in ENV_STEP_CURVES.items():
        value = result_value(result, path)
        if value is not None and math.isfinite(value) and (evaluated or path[0] != "evaluation"):
            scalars[f"env_steps/{name}"] = value
    return scalars


class _KeepsTheDriversRows:
    def _restore_from_remote(self, file_name: str, trial: Any) -> None:
        if pathlib.Path(trial.local_path, file_name).exists():
            return  # this driver's own file: newer than, or as new as, the synced copy
        super()._restore_from_remote(file_name, trial)  # type: ignore[misc]


class JsonLogger(_KeepsTheDriversRows, JsonLoggerCallback):
    """Tune's JsonLoggerCallback (result.json, params.json), keeping a restarted trial's rows."""


class CsvLogger(_KeepsTheDriversRows, CSVLoggerCallback):
    """Tune's CSVLoggerCallback (progress.csv), keeping a restarted trial's rows, and one
    header for all of them. Tune's writes the header from a trial's first result and, in a
    file it continues (a resumed or restarted trial), no header but each row in the order
    of the session's first result: a result with other keys than the file's (the first
    after a checkpoint restore adds drs/lr_applied, a newer drs may add or drop a metric)
    put its values under the wrong columns, and pandas could not read the file. Here a
    result's keys that the header lacks rewrite the file with the union of the columns
    (old rows empty in the new ones); keys a result lacks stay empty in its row."""

    def log_trial_result(self, iteration: int, trial: Any, result: dict) -> None:
        if trial not in self._trial_files:
            self._setup_trial(trial)
        keys = flatten_dict({k: v for k, v in result.items() if k != "config"}, delimiter="/")
        path = pathlib.Path(trial.local_path, EXPR_PROGRESS_FILE)
        writer = self._trial_csv[trial]
        if writer is not None:
            header = list(writer.fieldnames)
        elif self._trial_continue[trial]:
            self._trial_files[trial].flush()
            with path.open(newline="") as handle:
                header = next(csv.reader(handle), [])
        else:  # a new file: Tune writes its header from this result
            super().log_trial_result(iteration, trial, result)
            return
        missing = [key for key in keys if key not in header]
        if missing:
            header += missing
            self._rewrite(trial, path, header)
        if writer is None or missing:
            self._trial_csv[trial] = csv.DictWriter(self._trial_files[trial], header)
        super().log_trial_result(iteration, trial, result)

    def _rewrite(self, trial: Any, path: pathlib.Path, header: list[str]) -> None:
        """The file's rows under `header`, through a temporary file and a rename; the
        trial's file handle is reopened on it."""
        self._trial_files[trial].close()
        temporary = path.with_name(f".{path.name}.drs-partial")
        with path.open(newline="") as old, temporary.open("w", newline="") as new:
            rewritten = csv.DictWriter(new, header)
            rewritten.writeheader()
            rewritten.writerows(
                {k: v for k, v in row.items() if k is not None} for row in csv.DictReader(old)
            )
        os.replace(temporary, path)
        self._trial_files[trial] = path.open("at")


class DashboardLogger(TBXLoggerCallback):
    """Tune's TensorBoard logger, with LAYOUT written at every trial start and the main
    curves over env steps."""

    def log_trial_start(self, trial: Any) -> None:
        super().log_trial_start(trial)
        self._trial_writer[trial].add_custom_scalars(LAYOUT)

    def log_trial_result(self, iteration: int, trial: Any, result: dict) -> None:
        super().log_trial_result(iteration, trial, result)
        steps = result_value(result, ENV_STEPS_PATH)
        if steps is not None:
            for tag, value in env_step_scalars(result).items():
                self._trial_writer[trial].add_scalar(tag, value, global_step=int(steps))


MIRRORED = ("result.json", "progress.csv", "events.out.tfevents.*")


class WriteThrough(Callback):
    """The trial's result.json, progress.csv and TensorBoard files in the run directory hold
    every reported iteration at all times. Tune writes them into a staging directory on the
    driver and syncs that to the run directory only every 300 s (SyncConfig.sync_period):
    after a SIGKILL the run directory's result.json could be empty beside four complete
    checkpoints. After every result (the loggers above have written and flushed it) each
    file is copied over its run-directory copy, through a temporary file and a rename, so a
    kill leaves the previous complete copy. On a local run directory only; on an object
    store Tune's sync stays what there is (RunConfig's sync_period, see tuning/runner.py)."""

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        import pyarrow.fs

        storage = trial.storage
        if not isinstance(storage.storage_filesystem, pyarrow.fs.LocalFileSystem):
            return
        staging, target = pathlib.Path(trial.local_path), pathlib.Path(storage.trial_fs_path)
        if staging.resolve() == target.resolve():
            return
        target.mkdir(parents=True, exist_ok=True)
        for pattern in MIRRORED:
            for source in staging.glob(pattern):
                temporary = target / f".{source.name}.drs-partial"
                shutil.copyfile(source, temporary)
                os.replace(temporary, target / source.name)


def result_loggers() -> list:
    """The logger callbacks to give Tune, in order (it then adds none of its own), and the
    write-through copy of what they wrote."""
    return [JsonLogger(), CsvLogger(), DashboardLogger(), WriteThrough()]
