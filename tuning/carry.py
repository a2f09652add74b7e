"""A run carried to another machine as one archive: `drs pack` at the end of a session,
`drs resume ARCHIVE` at the start of the next, where the run directory is gone.

    drs pack runs/pbt --out results/pbt/run.tar.xz    # the run: 16.9 MB for 4 x 1000 iterations
    drs resume results/pbt/run.tar.xz                  # unpacked to runs/pbt, then resumed

The archive is the run directory (Tune's experiment state, the run record, each trial's
results, TensorBoard files and parameters) with only the checkpoints Tune would continue
from: each trial's latest in Tune's newest experiment state, which for a PBT member that
was just exploited lies in its donor's directory. The state written into the archive lists
only those checkpoints, so that Tune does not later try to delete the ones left out. A run
unpacked elsewhere than it was packed has its checkpoint paths moved with it (Tune moves a
trial's own checkpoints, not a donor's). Pack a run that is not running: after Ctrl-C, or
after it ended."""

import json
import pathlib
import shutil
import tarfile
from typing import Any

from tuning.errors import ConfigError

ARCHIVE_SUFFIX = ".tar.xz"
PACK_FILE = "drs_pack.json"  # in the archive: where the run was packed from
PARTIAL = ".drs-partial"


def is_archive(location: str) -> bool:
    return location.endswith(ARCHIVE_SUFFIX) and "://" not in location


def pack(run_dir: pathlib.Path, out: pathlib.Path) -> dict[str, Any]:
    """Write `run_dir` as an archive at `out`; returns what went in (trials, checkpoints,
    bytes)."""
    run_dir = run_dir.resolve()
    if not out.name.endswith(ARCHIVE_SUFFIX):
        raise ConfigError(f"--out {out}: an archive name ends with {ARCHIVE_SUFFIX}")
    if out.resolve().is_relative_to(run_dir):
        raise ConfigError(f"--out {out}: inside the run directory; choose results/<row>/run{ARCHIVE_SUFFIX}")
    from tuning import run_record

    with run_record.exclusive(str(run_dir)):  # refused while the run is still going
        return _pack(run_dir, out, skip={run_record.LOCK_FILE})


def _pack(run_dir: pathlib.Path, out: pathlib.Path, skip: set[str]) -> dict[str, Any]:
    state_file = _newest_state(run_dir)
    state = json.loads(state_file.read_text())
    kept = {path for trial in state["trial_data"] if (path := _latest_checkpoint(*trial))}
    missing = sorted(path for path in kept if not pathlib.Path(path).is_dir())
    if missing:
        raise ConfigError(f"{run_dir}: Tune's state names checkpoints that are not there: {missing}")
    outside = sorted(path for path in kept if not pathlib.Path(path).is_relative_to(run_dir))
    if outside:
        raise ConfigError(f"{run_dir}: checkpoints outside the run directory cannot be packed: {outside}")
    state["trial_data"] = [_keeping(kept, *trial) for trial in state["trial_data"]]
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + PARTIAL)
    with tarfile.open(partial, "w:xz") as archive:
        for path in sorted(run_dir.rglob("*")):
            parts = path.relative_to(run_dir).parts  # TRIAL/checkpoint_N/... for a checkpoint's files
            in_checkpoint = len(parts) > 2 and parts[1].startswith("checkpoint_")
            if path.is_dir() or path.name in skip:
                continue
            if in_checkpoint and str(run_dir / parts[0] / parts[1]) not in kept:
                continue
            name = f"{run_dir.name}/{path.relative_to(run_dir)}"
            if path == state_file:
                _add_text(archive, name, json.dumps(state))
            else:
                archive.add(path, name, recursive=False)
        origin = {"run_dir": str(run_dir), "state": state_file.name}
        _add_text(archive, f"{run_dir.name}/{PACK_FILE}", json.dumps(origin))
    partial.replace(out)
    return {"trials": len(state["trial_data"]), "checkpoints": len(kept), "bytes": out.stat().st_size}


def unpack(archive_path: pathlib.Path, storage: pathlib.Path) -> pathlib.Path:
    """The archive's run, extracted into `storage` and ready for Tune to resume; returns its
    directory. Refused where that directory exists (it is the run: resume it)."""
    if not archive_path.is_file():
        raise ConfigError(f"{archive_path}: no such archive")
    with tarfile.open(archive_path, "r:xz") as archive:
        names = archive.getnames()
        roots = {name.split("/", 1)[0] for name in names}
        if len(roots) != 1 or f"{next(iter(roots))}/{PACK_FILE}" not in names:
            raise ConfigError(f"{archive_path}: not an archive drs pack wrote")
        (name,) = roots
        target = (storage / name).resolve()
        if target.exists():
            raise ConfigError(f"{target} exists: it is the run, continue it with: drs resume {target}")
        staging = target.with_name(target.name + PARTIAL)
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir(parents=True)
        archive.extractall(staging, filter="data")
    origin = json.loads((staging / name / PACK_FILE).read_text())
    (staging / name / PACK_FILE).unlink()
    if origin["run_dir"] != str(target):
        _move_checkpoint_paths(staging / name / origin["state"], origin["run_dir"], str(target))
    (staging / name).rename(target)
    staging.rmdir()
    print(f"drs: {archive_path} unpacked to {target}", flush=True)
    return target


def _newest_state(run_dir: pathlib.Path) -> pathlib.Path:
    from ray.tune.execution.experiment_state import _find_newest_experiment_checkpoint

    found = _find_newest_experiment_checkpoint(str(run_dir)) if run_dir.is_dir() else None
    if found is None:
        raise ConfigError(f"{run_dir}: not a Tune run directory (no experiment state to pack)")
    return pathlib.Path(found)


def _trial(trial_json: str, metadata_json: str) -> Any:
    from ray.tune.experiment import Trial

    trial = Trial.from_json_state(trial_json, stub=True)  # stub: no trainable lookup
    trial.restore_run_metadata(metadata_json)
    return trial


def _latest_checkpoint(trial_json: str, metadata_json: str) -> str | None:
    """The checkpoint Tune continues the trial from (a donor's, after an exploit)."""
    latest = _trial(trial_json, metadata_json).run_metadata.checkpoint_manager.latest_checkpoint_result
    return latest.checkpoint.path if latest else None


def _keeping(kept: set[str], trial_json: str, metadata_json: str) -> list[str]:
    """A trial's state with only the checkpoints in `kept` on its list."""
    trial = _trial(trial_json, metadata_json)
    manager = trial.run_metadata.checkpoint_manager
    manager._checkpoint_results = [r for r in manager._checkpoint_results if r.checkpoint.path in kept]
    trial.run_metadata.invalidate_cache()
    return [trial_json, trial.run_metadata.get_json_state()]


def _move_checkpoint_paths(state_file: pathlib.Path, old: str, new: str) -> None:
    """Every checkpoint path of every trial under `old` moved under `new`."""
    from ray.train import Checkpoint

    state = json.loads(state_file.read_text())
    moved = []
    for trial_json, metadata_json in state["trial_data"]:
        trial = _trial(trial_json, metadata_json)
        manager = trial.run_metadata.checkpoint_manager
        results = {
            id(result): result for result in [*manager._checkpoint_results, manager.latest_checkpoint_result]
        }
        for result in results.values():  # each once: the latest is often on the list too
            if result is not None and result.checkpoint.path.startswith(old + "/"):
                path = new + result.checkpoint.path.removeprefix(old)
                result.checkpoint = Checkpoint(path, filesystem=result.checkpoint.filesystem)
        trial.run_metadata.invalidate_cache()
        moved.append([trial_json, trial.run_metadata.get_json_state()])
    state["trial_data"] = moved
    state_file.write_text(json.dumps(state))


def _add_text(archive: tarfile.TarFile, name: str, text: str) -> None:
    import io
    import time

    data = text.encode()
    info = tarfile.TarInfo(name)
    info.size, info.mtime = len(data), int(time.time())
    archive.addfile(info, io.BytesIO(data))
