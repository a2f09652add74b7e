"""A trial restarted in the driver that wrote its result.json and progress.csv keeps their
rows (Ray 2.61's loggers replaced them with the last synced copy); a run resumed in a new
driver still gets them from the run directory."""

import json
import pathlib
import types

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
