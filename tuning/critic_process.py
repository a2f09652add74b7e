"""The value function's half of the learner's update in a second process, at the same time
as the policy's half in the learner's own (tuning/jax_update.py, `HALVES`).

Each half is one single-threaded XLA program of about the same size (appendix A: two
256 x 256 tanh networks, 4000 Adam steps each), so on two cores the update takes about
half its time. Two threads of one process cannot do this: XLA's CPU client then either
runs one program at a time (its thread pools sized to one) or spreads each program's
small operations over both cores, which costs more than it gains (BENCHMARKS.md). While
the learner updates, the env runners wait, so the second core is free; on a cluster
whose learner node reserves one CPU for it, set `learner_config_dict.critic_process:
false`.

The process is `python -m tuning.critic_process FD`: it reads a job (one
half's UpdateJob, plain numpy data), runs it and sends the result back over a socket
pair, until the learner closes its end. It keeps no state between updates: parameters and Adam's
moments travel with each job, so checkpoints, restores and PBT exploits stay in the
learner. If the process cannot start or dies, the half runs in the learner's process,
after the policy's, with one warning: the same numbers, in the old time.
"""

import logging
import os
import pickle
import socket
import subprocess
import sys
import traceback
import weakref
from multiprocessing.connection import Connection
from typing import Any

from tuning import jax_update

logger = logging.getLogger(__name__)
PROJECT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # where `tuning` is


class CriticProcess:
    """A process that runs one update half at a time: `start(job)`, then `finish()`."""

    def __init__(self) -> None:
        self._connection: Connection | None = None
        self._process: subprocess.Popen | None = None
        self._job: jax_update.UpdateJob | None = None
        self._finalizer: weakref.finalize | None = None
        self.failed = False
        self.updates = 0  # halves it ran

    def start(self, job: jax_update.UpdateJob) -> bool:
        """Send `job` to the process (started on first use). False where it cannot run
        there: the caller runs the half itself."""
        if self.failed:
            return False
        try:
            if self._process is None:
                self._launch()
            self._connection.send_bytes(pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL))
        except OSError as error:
            self._give_up(f"could not start it ({error})")
            return False
        self._job = job
        return True

    def finish(self) -> dict[str, Any]:
        """The started job's result (run here instead, if the process died meanwhile)."""
        job, self._job = self._job, None
        try:
            status, payload = pickle.loads(self._connection.recv_bytes())
        except (EOFError, OSError) as error:
            self._give_up(f"it ended ({error!r}, exit code {self._process.poll()})")
            return jax_update.run_half(job)
        if status != "ok":  # the half itself failed: the same error as in this process
            raise RuntimeError(f"the value function's update failed in its process:\n{payload}")
        self.updates += 1
        return payload

    def close(self) -> None:
        """End the process (also done when this object goes, or at exit)."""
        if self._finalizer is not None:
            self._finalizer()

    def _launch(self) -> None:
        mine, theirs = socket.socketpair()
        path = os.pathsep.join(filter(None, [PROJECT, os.environ.get("PYTHONPATH")]))
        with theirs:
            self._process = subprocess.Popen(
                [sys.executable, "-m", __name__, str(theirs.fileno())],
                pass_fds=(theirs.fileno(),),
                env={**os.environ, "PYTHONPATH": path},
            )
        self._connection = Connection(mine.detach())
        self._finalizer = weakref.finalize(self, _close, self._connection, self._process)

    def _give_up(self, why: str) -> None:
        logger.warning(
            "the value function's update runs in the learner's process, after the policy's: "
            "its own process failed: %s",
            why,
        )
        self.failed = True
        _close(self._connection, self._process)


def _close(connection: Connection | None, process: subprocess.Popen | None) -> None:
    """Close the socket (the process sees its end and exits) and reap the process."""
    if connection is not None and not connection.closed:
        connection.close()
    if process is not None:
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def main(fd: int) -> None:
    """Serve jobs on the socket `fd` until the learner closes its end."""
    connection = Connection(fd)
    while True:
        try:
            job = pickle.loads(connection.recv_bytes())
        except EOFError:
            return
        try:
            reply = ("ok", jax_update.run_half(job))
        except Exception:  # sent back, raised in the learner
            reply = ("error", traceback.format_exc())
        connection.send_bytes(pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL))


if __name__ == "__main__":
    main(int(sys.argv[1]))
