"""`drs resume`: an interrupted run continues in its own directory, from its newest
complete checkpoint, also after a kill left Tune's experiment state behind the checkpoints
on disk or the newest of them cut short; a run an older drs continued as a new run is
followed there."""

import dataclasses
import datetime
import json
import os
import pathlib
import sys
from typing import Any

# First: importing tuning.cluster sets the thread variables, before RLlib loads torch.
from tuning.cluster import init_ray

# isort: split
from tuning import checkpoints, run_record
from tuning.errors import ConfigError
from tuning.runner import import_rllib_algorithms, quiet_tune, register_env, storage_location


def resume(run_dir: str | pathlib.Path, address: str | None = None, verbose: bool = False) -> tuple[Any, str]:
    """Continue an interrupted run (a path or URI) in its own directory, from its newest
    complete checkpoint; returns Tune's ResultGrid and the run directory.

    Tune continues each trial from the checkpoint its experiment state names. After a kill
    that state can name an older checkpoint than the newest on disk (it is written every
    few seconds), and the newest can be damaged (cut short by the kill); Tune would start
    from the older one and write its next checkpoints over the newer ones. A local run's
    state is first set to its complete checkpoints (`_state_at_newest_checkpoints`). A run
    that an older drs continued as a new run (it did so then) is followed there."""
    from ray import tune

    from tuning.interrupt import checkpoint_on_interrupt
    from tuning.retries import dont_retry_training_failures

    run_dir = _continuation(storage_location(run_dir))
    if "://" not in run_dir and not pathlib.Path(run_dir).is_dir():
        raise ConfigError(f"{run_dir}: no such run directory")
    if not tune.Tuner.can_restore(run_dir):
        raise ConfigError(f"{run_dir}: not a Tune run directory (no experiment state to resume)")
    with run_record.exclusive(run_dir):  # refused while the run is still going, before Ray starts
        init_ray(address)
        import_rllib_algorithms()
        register_env()
        quiet_tune(verbose)
        dont_retry_training_failures()
        if "://" not in run_dir:
            _drop_cut_lines(pathlib.Path(run_dir))
            _state_at_newest_checkpoints(pathlib.Path(run_dir), run_record.RunRecord.read(run_dir))
        tuner = tune.Tuner.restore(run_dir, trainable="PPO", resume_unfinished=True, resume_errored=True)
        print(f"drs: resuming {run_dir}", flush=True)
        started = datetime.datetime.now().isoformat(timespec="seconds")
        run_record.start_session(run_dir, started, sys.argv)
        with checkpoint_on_interrupt():
            results = tuner.fit()
        run_record.record_outcome(run_dir, results, started, sys.argv)
        return results, run_dir


def _continuation(run_dir: str) -> str:
    """Where a run goes on: itself, or the run an older `drs resume` continued it in as a
    new one (from its newest complete checkpoint, beside it in the storage; that run's
    record has the `drs resume` command and a restore_from in this run). Found once, it is
    written into this run's record (`continued_in`), and followed from there."""
    if "://" in run_dir or not pathlib.Path(run_dir).is_dir():
        return run_dir
    record = run_record.RunRecord.read(run_dir)
    if record is None:
        return run_dir
    if record.continued_in:
        target = record.continued_in
    else:
        target = next(
            (
                str(path.parent)
                for path in sorted(pathlib.Path(run_dir).parent.glob(f"*/{run_record.RUN_RECORD_FILE}"))
                if _forked_from(run_dir, run_record.RunRecord.read(str(path.parent)))
            ),
            None,
        )
        if target is None:
            return run_dir
        with run_record.exclusive(run_dir):  # not while a drs process writes it
            dataclasses.replace(record, continued_in=target).write(run_dir)
    print(f"drs: {run_dir} was continued in {target} by an earlier drs resume; resuming that", flush=True)
    return _continuation(target)


def _forked_from(run_dir: str, record: run_record.RunRecord | None) -> bool:
    """Whether `record` is of the run an older `drs resume` of run_dir started."""
    if record is None or not record.restored_from:
        return False
    return record.command[1:2] == ["resume"] and pathlib.Path(record.restored_from).is_relative_to(run_dir)


def _drop_cut_lines(run_dir: pathlib.Path) -> None:
    """A kill while a trial appended its result leaves half a line at the end of
    result.json / progress.csv; Tune would append the next result to it, and both lines
    would be lost to every reader. The half line goes (its iteration is redone)."""
    for path in [*run_dir.glob("*/result.json"), *run_dir.glob("*/progress.csv")]:
        data = path.read_bytes()
        if data and not data.endswith(b"\n"):
            path.write_bytes(data[: data.rfind(b"\n") + 1])
            print(f"drs: {path}: dropped a line cut short by the interruption", flush=True)


def _state_at_newest_checkpoints(run_dir: pathlib.Path, record: run_record.RunRecord | None) -> None:
    """Each trial's checkpoints in Tune's newest experiment state made the complete ones on
    disk (their metrics from result.json), its next checkpoint numbered past every
    checkpoint directory (a damaged one stays as it is), so that Tune continues from the
    newest complete one. The state is rewritten, through a rename, only where that changes
    it. Not for a population (PBT moves checkpoints between trials) or a run without its
    record (which would say whether it is one)."""
    from ray.tune.execution.experiment_state import _find_newest_experiment_checkpoint

    if record is None or record.experiment().scheduler:
        return
    state_path = _find_newest_experiment_checkpoint(str(run_dir))
    if state_path is None:
        return
    state_file = pathlib.Path(state_path)
    state = json.loads(state_file.read_text())
    changed = [_trial_at_newest_checkpoint(run_dir, *trial) for trial in state["trial_data"]]
    if not any(changed):
        return
    state["trial_data"] = [new or old for new, old in zip(changed, state["trial_data"], strict=True)]
    partial = state_file.with_name(f".{state_file.name}.drs-partial")
    partial.write_text(json.dumps(state))
    os.replace(partial, state_file)


def _trial_at_newest_checkpoint(
    run_dir: pathlib.Path, trial_json: str, metadata_json: str
) -> list[str] | None:
    """A trial's state (Tune's two JSON strings) with its complete checkpoints on disk;
    None where Tune's state has them already."""
    import pyarrow.fs
    from ray.train import Checkpoint
    from ray.train._internal.checkpoint_manager import _CheckpointManager
    from ray.train._internal.session import _TrainingResult
    from ray.tune.experiment import Trial

    trial = Trial.from_json_state(trial_json, stub=True)  # stub: no trainable lookup
    trial.restore_run_metadata(metadata_json)
    trial_dir = run_dir / trial.storage.trial_dir_name
    found = sorted(path for path in trial_dir.glob("checkpoint_*") if path.is_dir())
    complete = [path for path in found if checkpoints.is_complete(path)]
    for checkpoint in found:
        if checkpoint not in complete:
            print(
                f"drs: {checkpoint}: incomplete or damaged (cut short by the interruption?); skipped",
                flush=True,
            )
    manager = trial.run_metadata.checkpoint_manager
    known = manager.latest_checkpoint_result
    known_name = pathlib.PurePosixPath(known.checkpoint.path).name if known else None
    newest_name = complete[-1].name if complete else None
    last_index = max((int(path.name.removeprefix("checkpoint_")) for path in found), default=-1)
    if newest_name == known_name and last_index <= trial.storage.current_checkpoint_index:
        return None
    results = _results_by_iteration(trial_dir / "result.json")
    rebuilt = _CheckpointManager(manager._checkpoint_config)
    for checkpoint in complete:
        iteration = checkpoints.training_iteration(checkpoint)
        rebuilt.register_checkpoint(
            _TrainingResult(
                checkpoint=Checkpoint(str(checkpoint.resolve()), filesystem=pyarrow.fs.LocalFileSystem()),
                metrics=results.get(iteration, {"training_iteration": iteration}),
            )
        )
    trial.run_metadata.checkpoint_manager = rebuilt
    trial.storage.current_checkpoint_index = max(last_index, trial.storage.current_checkpoint_index)
    trial.stub = json.loads(trial_json)["stub"]
    if newest_name != known_name:
        newest = (
            f"the newest complete one is {newest_name} (iteration "
            f"{checkpoints.training_iteration(complete[-1])}): continuing from it"
            if complete
            else "none is complete: starting again from iteration 1"
        )
        print(
            f"drs: {trial_dir.name}: Tune's state names {known_name or 'no checkpoint'}, {newest}", flush=True
        )
    return list(trial.get_json_state())


def _results_by_iteration(path: pathlib.Path) -> dict[int, dict]:
    """result.json's last result of each iteration (a resumed trial may repeat some)."""
    results = {}
    for line in path.read_text().splitlines() if path.is_file() else []:
        result = json.loads(line)
        results[result["training_iteration"]] = result
    return results
