"""Ctrl-C that loses no iteration.

Tune's own Ctrl-C stops the trials where they are, so `drs resume` continues from the
last periodic checkpoint and redoes up to `checkpoint_frequency - 1` iterations (a few
minutes each at the thesis's budget). Under `checkpoint_on_interrupt()` the first Ctrl-C
(or SIGTERM, which drs turns into one) lets every running trial finish the iteration it
is in and checkpoint it, and then stops the run as Tune's Ctrl-C does; `drs resume`
continues from that iteration. A second Ctrl-C stops at once, as Tune's did; so does the
first in a run started before this callback existed (its pickled callbacks lack it).

`CheckpointOnInterrupt` is the Tune callback that does the checkpointing and the stop:
it asks Tune for a checkpoint of each trial's next result (Tune lets a callback set
`should_checkpoint` on a result) and, once every running trial has one, raises SIGUSR1,
the signal Tune's loop always takes as its Ctrl-C."""

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any

from ray.tune import Callback
from ray.tune.experiment import Trial
from ray.tune.result import SHOULD_CHECKPOINT

TUNE_STOP_SIGNAL = signal.SIGUSR1  # tune.py: _setup_signal_catching registers it always
stop_requested = threading.Event()
callback_active = threading.Event()  # set by CheckpointOnInterrupt.setup: runs started
#                                      before it existed resume without it


@contextlib.contextmanager
def checkpoint_on_interrupt() -> Iterator[None]:
    """Within it (around `tuner.fit()`, in the main thread) Ctrl-C works as the module
    docstring says. Tune installs its own Ctrl-C handler unless told not to."""

    def handler(signum: int, frame: Any) -> None:
        if stop_requested.is_set() or not callback_active.is_set():
            print(
                "drs: stopping now; resuming redoes the iterations since the last checkpoint",
                file=sys.stderr,
                flush=True,
            )
            signal.signal(signal.SIGINT, previous)
            os.kill(os.getpid(), TUNE_STOP_SIGNAL)
            return
        stop_requested.set()
        print(
            "drs: stopping after each running trial's current iteration, with a checkpoint "
            "(Ctrl-C again: stop now)",
            file=sys.stderr,
            flush=True,
        )

    saved_variable = os.environ.get("TUNE_DISABLE_SIGINT_HANDLER")
    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        stop_requested.clear()
        callback_active.clear()
        if saved_variable is None:
            os.environ.pop("TUNE_DISABLE_SIGINT_HANDLER", None)
        else:
            os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = saved_variable


class CheckpointOnInterrupt(Callback):
    """After a stop request: a checkpoint of each trial's next result, then Tune's stop
    once no running trial is without one."""

    def __init__(self) -> None:
        self._checkpointed: set[str] = set()
        self._stopping = False

    def setup(self, **info: Any) -> None:
        callback_active.set()

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        if stop_requested.is_set() and trial.trial_id not in self._checkpointed:
            result[SHOULD_CHECKPOINT] = True

    def on_checkpoint(self, iteration: int, trials: list, trial: Any, checkpoint: Any, **info: Any) -> None:
        if stop_requested.is_set():  # a save in flight at the request is of the newest result too
            self._checkpointed.add(trial.trial_id)

    def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
        if not stop_requested.is_set() or self._stopping:
            return
        running = [trial for trial in trials if trial.status == Trial.RUNNING]
        if all(trial.trial_id in self._checkpointed for trial in running):
            self._stopping = True
            os.kill(os.getpid(), TUNE_STOP_SIGNAL)
