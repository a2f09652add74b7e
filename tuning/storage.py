"""Runs kept in an object store (`--storage s3://bucket/runs`): checked before Ray starts,
and read by the commands that work on files (`drs evaluate`, `drs curve`, `drs publish`)
through a mirror in the user's cache directory, what they write pushed back.

    $XDG_CACHE_HOME/drs/storage/<scheme>/<endpoint>/<bucket>/<path>   mirror of <scheme>://<bucket>/<path>

The mirror keeps a location's layout, so that a checkpoint finds its run record above it
(tuning/run_record.py) and an evaluation names its checkpoint by a relative path that holds
in the bucket too. Tune writes the runs themselves (pyarrow filesystems, as Ray does).

An S3-compatible server other than AWS (MinIO, Ceph, moto) is named by AWS_ENDPOINT_URL,
which pyarrow reads; tuning/cluster.py hands it on to every Ray worker.
"""

import os
import pathlib
import re
from typing import Any

from tuning import checkpoints, run_record
from tuning.errors import ConfigError

ENDPOINT_VARIABLES = ("AWS_ENDPOINT_URL", "AWS_ENDPOINT_URL_S3")
BUCKET_FILESYSTEMS = ("s3", "gcs")  # where a location's first path component is a bucket
LOCAL_SCHEMES = ("file", "local")  # URIs of this machine's filesystem (pyarrow's)
CHECKPOINT_DIR = re.compile(r"checkpoint_\d+")
# What marks an RLlib checkpoint at a URI, before anything is downloaded.
CHECKPOINT_MARKERS = ("rllib_checkpoint.json", "class_and_ctor_args.pkl")


def cache_dir() -> pathlib.Path:
    """drs's directory in the user's cache ($XDG_CACHE_HOME, else ~/.cache)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "drs"


def is_remote(location: str) -> bool:
    """A URI of a filesystem that is not this machine's (file:// is local). By its scheme:
    pyarrow's S3 filesystem asks the server for the bucket's region as it is made."""
    return "://" in location and location.split("://", 1)[0] not in LOCAL_SCHEMES


def check(location: str, argument: str) -> None:
    """One line (ConfigError) for a location Tune could not use: not a URI it knows, an
    object store that does not answer, a bucket that does not exist. Before Ray starts:
    Tune would find out only once the trials run, after retrying for minutes."""
    import pyarrow.fs

    where = f"{argument} {location}" if argument else location
    try:
        filesystem, path = run_record.filesystem(location, argument)
        if filesystem.type_name not in BUCKET_FILESYSTEMS:
            return
        bucket = path.split("/", 1)[0]
        found = filesystem.get_file_info(bucket).type != pyarrow.fs.FileType.NotFound
    except OSError as error:
        raise ConfigError(f"{where}: cannot reach the object store ({_first_line(error)})") from None
    if not found:
        raise ConfigError(f"{where}: no bucket {bucket!r} there (create it first)")


def _first_line(error: Exception) -> str:
    return str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__


def local_path(location: str) -> pathlib.Path:
    """The path on this machine that stands for `location`: a local path (or file:// URI)
    itself, resolved; a remote URI's place in the mirror."""
    filesystem, path = run_record.filesystem(location)
    if not is_remote(location):
        return pathlib.Path(path)
    endpoint = ""
    if filesystem.type_name == "s3":  # AWS_ENDPOINT_URL_S3 first, as the AWS SDK reads them
        endpoint = next((os.environ[v] for v in reversed(ENDPOINT_VARIABLES) if os.environ.get(v)), "")
    host = re.sub(r"[^A-Za-z0-9.-]+", "_", endpoint.split("://")[-1]).strip("_") or "default"
    return cache_dir() / "storage" / filesystem.type_name / host / path


def beside(location: str, name: str) -> str:
    """The location of `name` in the directory that holds `location` (path or URI)."""
    if "://" not in location:
        return str(pathlib.Path(location).resolve().parent / name)
    return f"{location.rstrip('/').rsplit('/', 1)[0]}/{name}"


def _files(filesystem: Any, path: str) -> dict[str, Any]:
    """The files under `path`, by their path relative to it."""
    import pyarrow.fs

    selector = pyarrow.fs.FileSelector(path, recursive=True, allow_not_found=True)
    return {
        info.path[len(path) :].lstrip("/"): info
        for info in filesystem.get_file_info(selector)
        if info.type == pyarrow.fs.FileType.File
    }


def _download(filesystem: Any, info: Any, target: pathlib.Path) -> None:
    """One file into the mirror, unless the copy there has its size and time already."""
    stamp = info.mtime.timestamp() if info.mtime is not None else None
    if target.is_file() and stamp is not None:
        stat = target.stat()
        if stat.st_size == info.size and int(stat.st_mtime) == int(stamp):
            return
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(target.name + ".partial")
    with filesystem.open_input_stream(info.path) as stream:
        partial.write_bytes(stream.read())
    if stamp is not None:
        os.utime(partial, (stamp, stamp))
    partial.replace(target)


def _mirror(location: str, argument: str) -> tuple[Any, str, pathlib.Path, dict[str, Any]]:
    """The filesystem, path, mirror and files of a remote location; mirrored files that
    are no longer there are removed (a run deleted and run again at the same URI)."""
    check(location, argument)
    filesystem, path = run_record.filesystem(location, argument)
    mirror, files = local_path(location), _files(filesystem, path)
    if mirror.is_dir():
        for stale in [p for p in mirror.rglob("*") if p.is_file()]:
            if stale.relative_to(mirror).as_posix() not in files:
                stale.unlink()
    return filesystem, path, mirror, files


def pull_checkpoint(location: str, argument: str = "") -> pathlib.Path:
    """A checkpoint to read on this machine: a local one where it is; one at a URI
    downloaded into the mirror, with the run record of its run. ConfigError for a URI
    that holds no checkpoint, before anything is downloaded (`argument`: where the user
    gave it, e.g. "--restore", in the error)."""
    import pyarrow.fs

    if not is_remote(location):
        return pathlib.Path(run_record.filesystem(location, argument)[1])
    where = f"{argument} {location}" if argument else location
    filesystem, path, mirror, files = _mirror(location, argument)
    if not files:
        raise ConfigError(f"{where}: no such checkpoint")
    if not all(marker in files for marker in CHECKPOINT_MARKERS):
        raise ConfigError(f"{where}: not an RLlib checkpoint (no {' or '.join(CHECKPOINT_MARKERS)})")
    for name, info in files.items():
        _download(filesystem, info, mirror / name)
    parent, parent_mirror = path, mirror
    for _ in range(run_record.RECORD_SEARCH_DEPTH):
        parent, parent_mirror = parent.rsplit("/", 1)[0], parent_mirror.parent
        info = filesystem.get_file_info(f"{parent}/{run_record.RUN_RECORD_FILE}")
        if info.type == pyarrow.fs.FileType.File:
            _download(filesystem, info, parent_mirror / run_record.RUN_RECORD_FILE)
            break
    return mirror


def pull_run(location: str, with_checkpoints: bool = False) -> pathlib.Path:
    """A run directory (or one trial's) to read on this machine: a local one where it is;
    one at a URI mirrored without its checkpoints (its record, results, TensorBoard
    files), or `with_checkpoints` with each trial's newest complete one."""
    if not is_remote(location):
        directory = pathlib.Path(location.removeprefix("file://"))
        if not directory.is_dir():
            raise ConfigError(f"{location}: no such run directory")
        return directory
    filesystem, _, mirror, files = _mirror(location, "")
    if not files:
        raise ConfigError(f"{location}: no such run directory")
    by_checkpoint: dict[pathlib.PurePosixPath, dict[str, Any]] = {}
    for name, info in files.items():
        parts = pathlib.PurePosixPath(name).parts
        inside = [i for i, part in enumerate(parts[:-1]) if CHECKPOINT_DIR.fullmatch(part)]
        if inside:
            checkpoint = pathlib.PurePosixPath(*parts[: inside[0] + 1])
            by_checkpoint.setdefault(checkpoint, {})[name] = info
        else:
            _download(filesystem, info, mirror / name)
    if with_checkpoints:
        for trial in {checkpoint.parent for checkpoint in by_checkpoint}:
            for checkpoint in sorted((c for c in by_checkpoint if c.parent == trial), reverse=True):
                for name, info in by_checkpoint[checkpoint].items():
                    _download(filesystem, info, mirror / name)
                if checkpoints.is_complete(mirror / checkpoint):
                    break
    return mirror


def push(paths: list[pathlib.Path], location: str) -> list[str]:
    """Upload what a command wrote under `local_path(location)` to the remote `location`;
    the locations written (the paths themselves where `location` is local)."""
    if not is_remote(location):
        return [str(path) for path in paths]
    filesystem, path = run_record.filesystem(location)
    mirror, written = local_path(location), []
    for local in paths:
        relative = local.resolve().relative_to(mirror).as_posix()
        for file in sorted(local.rglob("*")) if local.is_dir() else [local]:
            if file.is_file():
                target = f"{path}/{file.resolve().relative_to(mirror).as_posix()}"
                filesystem.create_dir(target.rsplit("/", 1)[0], recursive=True)
                with filesystem.open_output_stream(target) as stream:
                    stream.write(file.read_bytes())
        written.append(f"{location.rstrip('/')}/{relative}")
    return written
