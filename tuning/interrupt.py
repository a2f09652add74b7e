"""Ctrl-C that loses no iteration.

Tune's own Ctrl-C stops the trials where they are, so `drs resume` continues from the
last periodic checkpoint and redoes up to `checkpoint_frequency - 1` iterations (about
2 minutes at the thesis's budget, more on a slower machine). Under
`checkpoint_on_interrupt()` the first Ctrl-C (or SIGTERM, which drs turns into one) lets
every running trial finish the iteration it is in and checkpoint it, and then stops the
run as Tune's Ctrl-C does; `drs resume` continues from that iteration. A second Ctrl-C
stops at once, as Tune's did, and a third interrupts Tune's final save. A run started
before this callback existed (its pickled callbacks lack it) stops at the first Ctrl-C,
as before; so does a Ctrl-C before Tune's loop has started.

`CheckpointOnInterrupt` is the Tune callback that does the checkpointing and the stop:
after the request it asks Tune for a checkpoint of every result (Tune lets a callback set
`should_checkpoint` on a result) and, once each trial that was running at the request has
one, raises SIGUSR1, the signal Tune's loop always takes as its Ctrl-C.

The training commands' own SIGTERM plumbing is here too: `terminate_as_interrupt` (SIGTERM
as Ctrl-C, and exit status 143 for what it interrupted). The side-by-side supervisor's,
which must not import Ray, is in tuning/side_by_side.py."""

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

from tuning.errors import INTERRUPTED, TERMINATED

TUNE_STOP_SIGNAL = signal.SIGUSR1  # tune.py: _setup_signal_catching registers it always
stop_requested = threading.Event()
callback_active = threading.Event()  # set by CheckpointOnInterrupt.setup: Tune's loop runs
tune_stop_sent = threading.Event()


def _before_tune(signum: int, frame: Any) -> None:
    """SIGUSR1 until Tune's loop takes it over (left alone, SIGUSR1 kills the process)."""
    raise KeyboardInterrupt


def stop_tune_now() -> None:
    """Tune's own Ctrl-C (SIGUSR1) where Tune's loop handles it; before that (Ray still
    starting, or a run on a Ray Client cluster, whose loop runs remotely) Python's
    KeyboardInterrupt."""
    if signal.getsignal(TUNE_STOP_SIGNAL) in (_before_tune, signal.SIG_DFL, None):
        raise KeyboardInterrupt
    tune_stop_sent.set()
    os.kill(os.getpid(), TUNE_STOP_SIGNAL)


@contextlib.contextmanager
def checkpoint_on_interrupt() -> Iterator[None]:
    """Within it (around `tuner.fit()`, in the main thread) Ctrl-C works as the module
    docstring says. Tune installs its own Ctrl-C handler unless told not to; after its
    stop it puts back the handler it found, this one."""

    def handler(signum: int, frame: Any) -> None:
        if tune_stop_sent.is_set():
            raise KeyboardInterrupt  # Tune is saving its state: the user wants out
        if stop_requested.is_set() or not callback_active.is_set():
            print(
                "drs: stopping now; resuming redoes the iterations since the last checkpoint",
                file=sys.stderr,
                flush=True,
            )
            stop_tune_now()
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
    previous_stop = signal.signal(TUNE_STOP_SIGNAL, _before_tune)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.signal(TUNE_STOP_SIGNAL, previous_stop)
        for event in (stop_requested, callback_active, tune_stop_sent):
            event.clear()
        if saved_variable is None:
            os.environ.pop("TUNE_DISABLE_SIGINT_HANDLER", None)
        else:
            os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = saved_variable


class CheckpointOnInterrupt(Callback):
    """After a stop request: a checkpoint of every result, then Tune's stop once each
    trial running at the request has one (trials Tune starts later are not waited for)."""

    def setup(self, **info: Any) -> None:
        """Every start and resume of the run. The state is made here, not in __init__: a
        resumed run unpickles the callback its tuner.pkl holds, perhaps from older code."""
        self._waiting_for: set[str] | None = None
        self._checkpointed: set[str] = set()
        callback_active.set()

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        if stop_requested.is_set() and not trial.is_saving:  # PBT may have asked for a save already
            result[SHOULD_CHECKPOINT] = True

    def on_checkpoint(self, iteration: int, trials: list, trial: Any, checkpoint: Any, **info: Any) -> None:
        if stop_requested.is_set():  # a save in flight at the request is of the newest result too
            self._checkpointed.add(trial.trial_id)

    def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
        if not stop_requested.is_set() or tune_stop_sent.is_set():
            return
        if self._waiting_for is None:
            self._waiting_for = {trial.trial_id for trial in trials if trial.status == Trial.RUNNING}
        still_running = {trial.trial_id for trial in trials if trial.status == Trial.RUNNING}
        if not (self._waiting_for & still_running) - self._checkpointed:
            stop_tune_now()


terminated = threading.Event()  # set by terminate_as_interrupt's SIGTERM handler


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM (a scheduler's or `kill`'s stop) does what Ctrl-C does: the trials
    checkpoint their iteration and stop, Tune saves the experiment state and returns, so
    that `drs resume` continues (side-by-side runs pass it on to each run)."""

    def handler(signum: int, frame: Any) -> None:
        terminated.set()
        signal.raise_signal(signal.SIGINT)  # drs's Ctrl-C handler, or KeyboardInterrupt

    terminated.clear()
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def interrupted_status(status: int = INTERRUPTED) -> int:
    """A training command's exit status: an interruption that SIGTERM caused is the shell's
    status for SIGTERM."""
    return TERMINATED if terminated.is_set() and status == INTERRUPTED else status
