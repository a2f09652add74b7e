"""Side-by-side runs (`drs run` of several experiments or --seeds): each a `drs run` of its
own, in its own process with its own Ray, that this process starts as others end, passes
Ctrl-C and SIGTERM on to, and reports; its output in a log file beside the runs. This
process imports no Ray while it supervises (Ray subclasses subprocess.Popen as it loads)."""

import argparse
import contextlib
import pathlib
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

# The module each run's own `drs run` is started as (the front door).
FRONT_DOOR = "analysis.cli"
LOG_UPLOAD_SECONDS = 30  # how often running side-by-side runs' logs go to a remote --storage


def run_side_by_side(args: argparse.Namespace, jobs: dict[str, list[str]], concurrent: int) -> int:
    """Each job (an experiment, or an experiment with one of --seeds) as its own `drs run`
    (its own Ray, its own trial; `jobs`: label -> its --only, --set seed and --storage),
    at most `concurrent` at a time (on 2 cores one trial of experiments/thesis.yaml's layout
    already keeps both busy, so a second adds little: BENCHMARKS.md, session 26).
    Output per job in a log file in --storage (a remote one's in its local mirror, uploaded
    beside the runs as they go)."""
    from tuning import storage

    logs = storage.local_path(args.storage)
    logs.mkdir(parents=True, exist_ok=True)
    shared = [str(args.file)]
    for override in args.set:
        shared += ["--set", override]
    if args.stop_iters is not None:
        shared += ["--stop-iters", str(args.stop_iters)]
    if args.address:
        shared += ["--address", args.address]
    if args.verbose:
        shared.append("--verbose")
    names = list(jobs)
    waiting, running, status = list(names), {}, 0
    print(f"drs: {len(names)} runs, {concurrent} at a time", flush=True)
    uploaded = time.monotonic()
    # A job started with `&` by a script inherits SIGINT ignored; this process stops its
    # runs on Ctrl-C, `kill -INT` and SIGTERM (raised as SIGINT), so it must hear it.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        while waiting or running:
            while waiting and len(running) < concurrent:
                name = waiting.pop(0)
                log = logs / f"{name}.log"
                command = [
                    sys.executable,
                    "-m",
                    FRONT_DOOR,
                    "run",
                    *shared,
                    *jobs[name],
                    "--max-concurrent",
                    "1",
                ]
                # Its own session, so that a terminal's Ctrl-C reaches it once, through this process.
                # A Ctrl-C while it starts waits until it is registered, so that it is passed on.
                with ctrl_c_deferred(), log.open("w") as output:
                    child = subprocess.Popen(
                        command, stdout=output, stderr=subprocess.STDOUT, start_new_session=True
                    )
                    running[name] = (child, log)
                print(f"drs: {name}: started, output in {_log_location(log, args.storage)}", flush=True)
            time.sleep(1)
            if time.monotonic() - uploaded >= LOG_UPLOAD_SECONDS:
                _upload_logs([log for _, log in running.values()], args.storage)
                uploaded = time.monotonic()
            for name, (process, log) in list(running.items()):
                if process.poll() is None:
                    continue
                del running[name]
                _upload_logs([log], args.storage)
                status = max(status, _exit_status(process.returncode))  # 2 bad input, 130 interrupted
                _print_outcome(name, process, log)
    except KeyboardInterrupt:  # Ctrl-C, `kill -INT` or SIGTERM of this process
        _stop_children([process for process, _ in running.values()])
        _upload_logs([log for _, log in running.values()], args.storage)
        for name, (process, log) in running.items():
            _print_outcome(name, process, log)
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
    return status


def _exit_status(returncode: int) -> int:
    """A child's status as a shell reports it: killed by signal N is 128 + N."""
    return 128 - returncode if returncode < 0 else returncode


def _print_outcome(name: str, process: subprocess.Popen, log: pathlib.Path) -> None:
    """A finished side-by-side run's last line about itself (iterations, or how to resume)."""
    summary = [line for line in log.read_text().splitlines() if line.startswith(f"drs: {name}:")]
    print(summary[-1] if summary else f"drs: {name}: exited {process.returncode}, see {log}", flush=True)


def _stop_children(children: list[subprocess.Popen]) -> None:
    """Passes each Ctrl-C on to the side-by-side runs: the first lets each checkpoint its
    iteration and stop (tuning/interrupt.py), a second stops them at once."""
    try:
        for child in children:
            child.send_signal(signal.SIGINT)
        for child in children:
            child.wait()
    except KeyboardInterrupt:
        for child in children:
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
        for child in children:
            child.wait()


def _log_location(log: pathlib.Path, location: str) -> str:
    """Where a side-by-side run's log can be read: the file, and for a remote --storage
    its copy there."""
    from tuning import storage

    if not storage.is_remote(location):
        return str(log)
    return f"{log} (in {location.rstrip('/')}/{log.name} every {LOG_UPLOAD_SECONDS} s and at its end)"


def _upload_logs(logs: list[pathlib.Path], location: str) -> None:
    """Side-by-side runs' logs into a remote --storage, beside the runs (nothing to do for a
    local one, where they are written); an upload that fails is a warning, the runs go on."""
    from tuning import storage

    try:
        storage.push(logs, location)
    except OSError as error:
        print(f"drs: warning: logs not uploaded to {location} ({error})", file=sys.stderr, flush=True)


@contextlib.contextmanager
def ctrl_c_deferred() -> Iterator[None]:
    """A Ctrl-C inside the block takes effect at its end, as a KeyboardInterrupt."""
    pressed: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda number, frame: pressed.append(number))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if pressed:
        raise KeyboardInterrupt
