"""A trial restarted in the driver that wrote its result.json and progress.csv keeps their
rows (Ray 2.61's loggers replaced them with the last synced copy); a run resumed in a new
driver still gets them from the run directory."""

import json
import pathlib
import types

import pandas as pd
import pyarrow.fs
import pytest
from ray.tune.logger import CSVLoggerCallback, JsonLoggerCallback

from tuning.loggers import CsvLogger, JsonLogger


class _Trial:
    """What the loggers read of a Tune trial: its staging dir, its run-dir copy, a checkpoint."""

    def __init__(self, staging: pathlib.Path, storage: pathlib.Path) -> None:
        staging.mkdir(parents=True, exist_ok=True)
        self.local_path, self.config = str(staging), {"seed": 0}
        self.checkpoint = object()  # it has one: Tune then restores its files from storage
        self.storage = types.SimpleNamespace(
            trial_fs_path=str(storage), storage_filesystem=pyarrow.fs.LocalFileSystem()
        )

    def init_local_path(self) -> None:
        pathlib.Path(self.local_path).mkdir(parents=True, exist_ok=True)


def _rows(path: pathlib.Path) -> list[int]:
    return [json.loads(line)["training_iteration"] for line in path.read_text().splitlines()]


@pytest.mark.parametrize("ours, expected", [(False, [3]), (True, [1, 2, 3])])
def test_a_restarted_trial_keeps_the_rows_written_since_the_last_sync(tmp_path, ours, expected):
    staging, storage = tmp_path / "staging", tmp_path / "run"
    storage.mkdir()
    (storage / "result.json").write_text("")  # synced when the trial started, empty
    trial = _Trial(staging, storage)
    logger = JsonLogger() if ours else JsonLoggerCallback()
    for iteration in (1, 2):
        logger.log_trial_result(iteration, trial, {"training_iteration": iteration})
    logger.log_trial_end(trial)  # an exploit stops it and starts it again before the next sync
    logger.log_trial_start(trial)
    logger.log_trial_result(3, trial, {"training_iteration": 3})
    logger.on_experiment_end([trial])
    assert _rows(staging / "result.json") == expected  # Tune's own: rows 1 and 2 lost


def test_the_progress_csv_keeps_its_rows_too(tmp_path):
    staging, storage = tmp_path / "staging", tmp_path / "run"
    storage.mkdir()
    (storage / "progress.csv").write_text("")
    trial = _Trial(staging, storage)
    for logger_class, kept in ((CSVLoggerCallback, 1), (CsvLogger, 3)):
        (staging / "progress.csv").unlink(missing_ok=True)
        logger = logger_class()
        for iteration in (1, 2):
            logger.log_trial_result(iteration, trial, {"training_iteration": iteration})
        logger.log_trial_end(trial)
        logger.log_trial_start(trial)
        logger.log_trial_result(3, trial, {"training_iteration": 3})
        logger.on_experiment_end([trial])
        lines = (staging / "progress.csv").read_text().splitlines()
        assert len(lines) - 1 == kept, (logger_class, lines)


@pytest.mark.parametrize("ours", [False, True])
def test_a_resumed_trial_whose_columns_change_keeps_one_header_that_pandas_reads(tmp_path, ours):
    staging, storage = tmp_path / "staging", tmp_path / "run"
    storage.mkdir()
    trial = _Trial(staging, storage)
    results = [
        {"training_iteration": 1, "loss": 0.1, "env_runners": {"return": 10.0}},
        {"training_iteration": 2, "loss": 0.2, "env_runners": {"return": 20.0}},
        # resumed: the first result after the restore has the lr it applied, and no loss
        {"training_iteration": 3, "drs": {"lr_applied": 5e-5}, "env_runners": {"return": 30.0}},
        {"training_iteration": 4, "loss": 0.4, "env_runners": {"return": 40.0}},
        {
            "training_iteration": 5,
            "loss": 0.5,
            "env_runners": {"return": 50.0},
            "evaluation": {"success": 1.0},
        },
    ]
    logger_class = CsvLogger if ours else CSVLoggerCallback
    for session in (results[:2], results[2:]):  # a driver each
        logger = logger_class()
        for result in session:
            logger.log_trial_result(result["training_iteration"], trial, result)
        logger.on_experiment_end([trial])
    frame = pd.read_csv(staging / "progress.csv")
    if not ours:  # Tune's: the resumed rows in the order of their session's first, misaligned
        assert frame.loc[2, "loss"] == 5e-5 and "evaluation/success" not in frame
        return
    assert frame["training_iteration"].tolist() == [1, 2, 3, 4, 5]
    assert frame["env_runners/return"].tolist() == [10.0, 20.0, 30.0, 40.0, 50.0]
    assert frame["loss"].fillna(-1).tolist() == [0.1, 0.2, -1, 0.4, 0.5]
    assert frame["drs/lr_applied"].fillna(-1).tolist() == [-1, -1, 5e-5, -1, -1]
    assert frame["evaluation/success"].fillna(-1).tolist() == [-1, -1, -1, -1, 1.0]  # new mid-session


def test_a_new_driver_gets_the_rows_from_the_run_directory(tmp_path):
    staging, storage = tmp_path / "new_session_staging", tmp_path / "run"
    storage.mkdir()
    (storage / "result.json").write_text(
        "".join(json.dumps({"training_iteration": i}) + "\n" for i in (1, 2))
    )
    trial = _Trial(staging, storage)
    logger = JsonLogger()
    logger.log_trial_start(trial)  # drs resume: no file of its own yet
    logger.log_trial_result(3, trial, {"training_iteration": 3})
    logger.on_experiment_end([trial])
    assert _rows(staging / "result.json") == [1, 2, 3]


def _events(run: pathlib.Path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (event_file,) = run.glob("events.out.tfevents.*")
    accumulator = EventAccumulator(str(event_file), size_guidance={"scalars": 0})
    accumulator.Reload()
    return accumulator


def test_the_dashboard_logger_writes_the_layout_and_the_curves_over_env_steps(tmp_path):
    from tuning.loggers import DashboardLogger

    trial = _Trial(tmp_path / "staging", tmp_path / "storage")
    logger = DashboardLogger()
    logger.log_trial_start(trial)
    for iteration, evaluated_at in ((1, -1), (2, 2), (3, 2)):
        result = {
            "training_iteration": iteration,
            "num_env_steps_sampled_lifetime": 4000 * iteration,
            "env_runners": {"success_rate": 0.1 * iteration, "episode_return_mean": -100.0},
            "evaluation": {"env_runners": {"rough": {"success_rate": 0.5}, "flat": {"success_rate": 0.7}}},
            "drs": {"evaluated_at": evaluated_at, "hyperparameters": {"lr": 5e-5}},
        }
        logger.log_trial_result(iteration, trial, result)
    logger._trial_writer[trial].close()
    events = _events(pathlib.Path(trial.local_path))
    assert [(e.step, round(e.value, 3)) for e in events.Scalars("env_steps/success_rate")] == [
        (4000, 0.1),
        (8000, 0.2),
        (12000, 0.3),
    ]
    # The evaluation over env steps only where it ran; Tune's own tag has every iteration.
    assert [e.step for e in events.Scalars("env_steps/evaluation_success_rate_flat")] == [8000]
    assert len(events.Scalars("ray/tune/drs/hyperparameters/lr")) == 3
    assert "custom_scalars__config__" in events.PluginTagToContent("custom_scalars")


def test_drs_tensorboard_turns_committed_curves_into_runs_with_the_same_tags(tmp_path, capsys):
    from analysis import cli

    results = tmp_path / "results"
    for row in ("exp6", "exp6_seed1"):
        (results / row).mkdir(parents=True)
        curve = pathlib.Path("results", row, "learning_curve.csv").read_text().splitlines()
        (results / row / "learning_curve.csv").write_text("\n".join(curve[:6]) + "\n")  # 5 iterations
    out = tmp_path / "board"
    assert cli.main(["tensorboard", str(results), "--out", str(out)]) == 0
    assert cli.main(["tensorboard", str(results), "--out", str(out)]) == 0  # again: replaced, not doubled
    assert sorted(p.name for p in out.iterdir()) == ["exp6", "exp6_seed1"]
    events = _events(out / "exp6")
    success = events.Scalars("ray/tune/env_runners/success_rate")  # the tag a live run has
    assert [e.step for e in success] == [1, 2, 3, 4, 5]
    env_steps = pd.read_csv(results / "exp6" / "learning_curve.csv")["env_steps"].tolist()
    assert [e.step for e in events.Scalars("env_steps/episode_return_mean")] == env_steps
    assert "ray/tune/env_runners/reward/velocity" in events.Tags()["scalars"]
    assert "tensorboard --logdir" in capsys.readouterr().out
    assert cli.main(["tensorboard", str(tmp_path / "board"), "--out", str(tmp_path / "x")]) == 2
    assert "no learning_curve.csv" in capsys.readouterr().err
