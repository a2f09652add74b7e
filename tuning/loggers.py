"""Tune's result.json and progress.csv writers, without losing a restarted trial's rows.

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

import pathlib
from typing import Any

from ray.tune.logger import CSVLoggerCallback, JsonLoggerCallback


class _KeepsTheDriversRows:
    def _restore_from_remote(self, file_name: str, trial: Any) -> None:
        if pathlib.Path(trial.local_path, file_name).exists():
            return  # this driver's own file: newer than, or as new as, the synced copy
        super()._restore_from_remote(file_name, trial)  # type: ignore[misc]


class JsonLogger(_KeepsTheDriversRows, JsonLoggerCallback):
    """Tune's JsonLoggerCallback (result.json, params.json), keeping a restarted trial's rows."""


class CsvLogger(_KeepsTheDriversRows, CSVLoggerCallback):
    """Tune's CSVLoggerCallback (progress.csv), keeping a restarted trial's rows."""


def result_loggers() -> list:
    """The logger callbacks to give Tune; it then adds no JSON or CSV logger of its own
    (and still its TensorBoard one)."""
    return [JsonLogger(), CsvLogger()]
