"""The run record, `drs_run.yaml`: what training writes beside its trials and what
evaluation and the tables read back, so that nothing downstream reconstructs it.

    <run dir>/drs_run.yaml                      written by `drs run`, updated by `drs resume`
    <run dir>/<trial>/checkpoint_000099/        a checkpoint finds the record two levels up,
    results/<row>/checkpoint_000099/            or one level up in a committed results dir

It holds the experiment's name and resolved entry (env_config included), the seed, the
versions and commit, the outcome of each trial and one line per session that trained it;
RunRecord reads and writes it.
"""

import contextlib
import copy
import dataclasses
import datetime
import fcntl
import os
import pathlib
import platform
import re
from collections.abc import Iterator
from typing import Any

import yaml

from tuning.errors import ConfigError, RunInUse
from tuning.experiment import RESTORE_KEY, Experiment

RUN_RECORD_FILE = "drs_run.yaml"
# The timestamp `drs run` appends to a run directory's name when the name is taken.
UNIQUE_SUFFIX = re.compile(r"_\d{4}-\d{2}-\d{2}_\d{2}-\d{2}-\d{2}$")
# Held (flock) by the one drs process that writes a local run directory; the kernel
# releases it when that process ends, however it ends.
LOCK_FILE = ".drs.lock"
# How far above a checkpoint its record may be: <run dir>/<trial>/<checkpoint>.
RECORD_SEARCH_DEPTH = 2


def git_commit() -> str | None:
    """The commit of the code that runs (None outside a git checkout)."""
    import subprocess

    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=pathlib.Path(__file__).parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def filesystem(location: str, argument: str = ""):
    """The pyarrow filesystem and path of a storage location (Tune's own abstraction): a
    URI (s3://...), or a local path, relative ones to the working directory. `argument`
    (e.g. "--storage") names where the user gave it, in the error."""
    import pyarrow
    import pyarrow.fs

    uri = location if "://" in str(location) else str(pathlib.Path(location).expanduser().resolve())
    try:
        return pyarrow.fs.FileSystem.from_uri(uri)
    except (pyarrow.ArrowInvalid, pyarrow.ArrowNotImplementedError) as error:
        where = f"{argument} {location}" if argument else str(location)
        raise ConfigError(f"{where}: not a directory or URI Tune can use ({error})") from None


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """A run's drs_run.yaml: the fields drs reads back, typed; `written` is the record as it
    was written, every key in its order (also those only people read: when and where the
    run trained, versions, notes), so that writing it back changes only what changed."""

    name: str  # the run directory's name: the experiment's, made unique
    entry: dict  # the experiment's resolved entry, as recorded (older records omit defaults)
    seed: int | None = None
    sessions: tuple[dict, ...] = ()  # one line per session that trained the run
    outcome: dict | None = None  # each trial's iterations, algorithm 4, last checkpoint
    continued_in: str | None = None  # the run an older `drs resume` continued this one as
    written: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_dict(cls, record: Any, where: str = "the run record") -> "RunRecord":
        """The record a mapping holds; ConfigError for one that is not a run record."""
        if not isinstance(record, dict) or not isinstance(record.get("name"), str):
            raise ConfigError(f"{where}: damaged (not a mapping with the run's name)")
        return cls(
            name=record["name"],
            entry=record.get("experiment") or {},
            seed=record.get("seed"),
            sessions=tuple(record.get("sessions") or ()),
            outcome=record.get("outcome"),
            continued_in=record.get("continued_in"),
            written=record,
        )

    def to_dict(self) -> dict[str, Any]:
        """The record as drs_run.yaml holds it: the written keys in their order, the typed
        fields in their places (one never set is left out)."""
        typed = {
            "name": self.name,
            "experiment": self.entry,
            "seed": self.seed,
            "outcome": self.outcome,
            "sessions": list(self.sessions),
            "continued_in": self.continued_in,
        }
        record = dict(self.written)
        for key, value in typed.items():
            if key in record or value not in (None, []):
                record[key] = value
        return record

    @staticmethod
    def is_run_dir(run_dir: str | pathlib.Path) -> bool:
        """Whether a local directory holds a run record."""
        return (pathlib.Path(run_dir) / RUN_RECORD_FILE).is_file()

    @classmethod
    def read(cls, run_dir: str) -> "RunRecord | None":
        """The record of a run directory (path or URI), None if it has none."""
        import pyarrow.fs

        fs, path = filesystem(run_dir)
        if fs.get_file_info(f"{path}/{RUN_RECORD_FILE}").type == pyarrow.fs.FileType.NotFound:
            return None
        with fs.open_input_stream(f"{path}/{RUN_RECORD_FILE}") as stream:
            return cls.from_dict(yaml.safe_load(stream.read().decode()), f"{run_dir}/{RUN_RECORD_FILE}")

    @classmethod
    def of_checkpoint(cls, checkpoint: pathlib.Path) -> "RunRecord | None":
        """The record of the run a local checkpoint belongs to (record_path_of)."""
        path = record_path_of(checkpoint)
        return cls.read(str(path.parent)) if path else None

    def write(self, run_dir: str) -> None:
        """Replace the record whole, so that an interruption or a value YAML cannot hold
        leaves the old one intact: on a local disk written beside it and renamed over it;
        elsewhere in one upload (an object store replaces an object whole; some cannot
        rename)."""
        import pyarrow.fs

        text = yaml.safe_dump(self.to_dict(), sort_keys=False).encode()
        fs, path = filesystem(run_dir)
        fs.create_dir(path, recursive=True)
        local = isinstance(fs, pyarrow.fs.LocalFileSystem)
        target = f"{path}/{RUN_RECORD_FILE}"
        with fs.open_output_stream(f"{target}.partial" if local else target) as stream:
            stream.write(text)
        if local:
            os.replace(f"{target}.partial", target)

    @property
    def experiment_name(self) -> str:
        """The experiment's name in its file (records written before `experiment_name` was
        recorded have only the run directory's name)."""
        return self.written.get("experiment_name") or UNIQUE_SUFFIX.sub("", self.name)

    def experiment(self) -> Experiment:
        """The experiment the record holds (validated when it was written; older records
        leave out the keys that had their default)."""
        return Experiment(name=self.experiment_name, **copy.deepcopy(self.entry))

    @property
    def command(self) -> list[str]:
        return list(self.written.get("command") or [])

    @property
    def restored_from(self) -> str | None:
        """The checkpoint the run started from (drs run --restore), if any."""
        return self.entry.get("config", {}).get("learner_config_dict", {}).get(RESTORE_KEY)

    def with_session_started(self, started: str, command: list[str]) -> "RunRecord":
        """This session's line, written as it starts (`ended: null`), so that a record
        copied while the run trains (`drs publish --checkpoint-only`) names it;
        `with_outcome` completes it. A session killed outright keeps `ended: null`."""
        opened = {"started": started, "ended": None, "command": command, "iterations_reached": None}
        return dataclasses.replace(self, sessions=(*self.sessions, opened))

    def with_outcome(self, results: Any, started: str, command: list[str]) -> "RunRecord":
        """Each trial's outcome (iterations reached, the first iteration algorithm 4 fired
        at, -1 for never, what ran the learner's update, the last checkpoint) and this
        session's line completed."""
        trials, reached = {}, []
        for result in results:
            metrics = result.metrics or {}
            reached.append(metrics.get("training_iteration", 0))
            trials[pathlib.PurePosixPath(result.path).name] = {
                "iterations": metrics.get("training_iteration", 0),
                "entropy_converged_at": metrics.get("drs", {}).get("entropy_converged_at"),
                # what ran the learner's update (tuning/learner.py): jax, torch-compiled, ...
                "learner_update": metrics.get("drs", {}).get("learner_update"),
                "checkpoint": location_of(result.checkpoint) if result.checkpoint else None,
            }
        now = datetime.datetime.now().isoformat(timespec="seconds")
        session = {
            "started": started,
            "ended": now,
            "command": command,
            "iterations_reached": max(reached, default=0),
        }
        sessions = list(self.sessions)
        opened = [index for index, line in enumerate(sessions) if line.get("started") == started]
        if opened:
            sessions[opened[-1]] = session
        else:  # a session started by code that did not write its line first
            sessions.append(session)
        return dataclasses.replace(
            self, outcome={"recorded": now, "trials": trials}, sessions=tuple(sessions)
        )


def record_path_of(checkpoint: pathlib.Path) -> pathlib.Path | None:
    """The record of the run a local checkpoint belongs to, found by looking upward."""
    directory = pathlib.Path(checkpoint).resolve()
    for _ in range(RECORD_SEARCH_DEPTH):
        directory = directory.parent
        if (directory / RUN_RECORD_FILE).is_file():
            return directory / RUN_RECORD_FILE
    return None


def start_session(run_dir: str, started: str, command: list[str]) -> None:
    """This session's line in a run directory's record (RunRecord.with_session_started)."""
    record = RunRecord.read(run_dir)
    if record is not None:
        record.with_session_started(started, command).write(run_dir)


def record_outcome(run_dir: str, results: Any, started: str, command: list[str]) -> None:
    """The session's outcome in a run directory's record (RunRecord.with_outcome)."""
    record = RunRecord.read(run_dir)
    if record is not None:
        record.with_outcome(results, started, command).write(run_dir)


@contextlib.contextmanager
def exclusive(run_dir: str) -> Iterator[None]:
    """Hold a local run directory for this process: a second `drs run` of the same
    directory, or `drs resume` of a run that is still going, gets RunInUse. (A run on a
    URI, s3:// and the like, is not locked: there is no shared lock to take.)"""
    if "://" in run_dir:
        yield
        return
    directory = pathlib.Path(run_dir)
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / LOCK_FILE, "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "a process"
            raise RunInUse(f"{run_dir} is being written by another drs process ({holder})") from None
        handle.seek(0)
        handle.truncate()
        handle.write(
            f"pid {os.getpid()} on {platform.node()}, since {datetime.datetime.now():%Y-%m-%d %H:%M:%S}"
        )
        handle.flush()
        yield


def location_of(checkpoint: Any) -> str:
    """Where a Tune Checkpoint is, as the user gives it: a path, or a URI (Tune keeps the
    path on its filesystem without the scheme: bucket/runs/...)."""
    import pyarrow.fs

    if isinstance(checkpoint.filesystem, pyarrow.fs.LocalFileSystem):
        return checkpoint.path
    return f"{checkpoint.filesystem.type_name}://{checkpoint.path}"
