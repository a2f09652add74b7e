"""Shared fixtures: `drs` command-line runs in subprocesses."""

import itertools
import os
import pathlib
import signal
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).parent.parent


class DrsProcess:
    """`python -m analysis.cli ARGS` with its output going to a file: a pipe that nobody reads
    while the run goes on fills up, and Tune's progress printing then blocks the run."""

    def __init__(
        self,
        args: tuple[str, ...],
        log: pathlib.Path,
        env: dict[str, str] | None = None,
        sigint_ignored: bool = False,
        cwd: pathlib.Path = REPO,
    ) -> None:
        # In a session of its own, as a scheduler starts a job: its process group can be
        # signalled (`kill -TERM -PGID`) without signalling pytest.
        self.log = log
        self._output = log.open("w")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "analysis.cli", *args],
            cwd=cwd,
            stdout=self._output,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
            # As a job started with `&` by a script (no job control) inherits it.
            preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None,
            start_new_session=True,
        )

    def running(self) -> bool:
        return self.process.poll() is None

    def send_signal(self, signal_number: int) -> None:
        self.process.send_signal(signal_number)

    def signal_group(self, signal_number: int) -> None:
        """The signal to the whole process group, as systemd, SLURM or `kill -- -PGID` send it."""
        os.killpg(self.process.pid, signal_number)

    def session_processes(self) -> list[int]:
        """The processes still in this run's session (drs and whatever it started)."""
        alive = []
        for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == self.process.pid and fields[0] != "Z":  # session id; not a zombie
                alive.append(int(stat.parent.name))
        return alive

    def session_commands(self) -> list[str]:
        """The command lines (Ray's workers name theirs by the task they run: `ray::PPO.train`)
        of the processes in this run's session."""
        commands = []
        for pid in self.session_processes():
            try:
                commands.append(
                    pathlib.Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
                )
            except OSError:  # gone meanwhile
                continue
        return commands

    def wait(self, timeout: float) -> tuple[int, str]:
        """Exit status and everything the command printed."""
        status = self.process.wait(timeout=timeout)
        self._output.close()
        return status, self.log.read_text()


@pytest.fixture
def drs(tmp_path):
    """Start `drs ARGS...` (with extra environment variables `env`); every process still
    running at the end of the test is killed."""
    started: list[DrsProcess] = []
    numbers = itertools.count()

    def start(
        *args: str, env: dict[str, str] | None = None, sigint_ignored: bool = False, cwd: pathlib.Path = REPO
    ) -> DrsProcess:
        process = DrsProcess(args, tmp_path / f"drs-{next(numbers)}.log", env, sigint_ignored, cwd)
        started.append(process)
        return process

    yield start
    for process in started:
        if process.running():
            process.process.kill()
            process.process.wait()


@pytest.fixture
def committed_checkpoint() -> pathlib.Path:
    """The newest checkpoint committed under results/exp6/ (with its run record beside it)."""
    return max((REPO / "results" / "exp6").glob("checkpoint_*"))
