"""Ctrl-C that loses no iteration (tuning/interrupt.py): the callback's decisions, and the
handler's presses against a stand-in for Tune's stop handler. The whole path through `drs
run` and `drs resume`, with SIGTERM and SIGKILL: tests/test_tune_e2e.py::test_a_run_stopped_
seven_ways_resumes_in_place_each_time_and_has_every_iteration_once."""

import contextlib
import os
import signal
import threading
import time
from types import SimpleNamespace

import pytest
from ray.tune.experiment import Trial
from ray.tune.result import SHOULD_CHECKPOINT

from tuning import interrupt


def _trial(trial_id: str, status: str = Trial.RUNNING) -> SimpleNamespace:
    return SimpleNamespace(trial_id=trial_id, status=status, is_saving=False)


@contextlib.contextmanager
def _tune_loop():
    """What tune.py's _setup_signal_catching does: SIGUSR1 sets the loop's stop event and
    puts back the SIGINT handler it found. Yields that event."""
    stopped = threading.Event()
    found = signal.getsignal(signal.SIGINT)

    def tune_stop(signum, frame):
        stopped.set()
        signal.signal(signal.SIGINT, found)

    signal.signal(signal.SIGUSR1, tune_stop)
    interrupt.CheckpointOnInterrupt().setup()
    yield stopped


def _press() -> None:
    signal.getsignal(signal.SIGINT)(signal.SIGINT, None)


def test_after_a_stop_request_every_result_checkpoints_then_tune_stops():
    # As a resumed run gets it: unpickled from its tuner.pkl (attributes of older code
    # or none), then set up by Tune.
    callback = interrupt.CheckpointOnInterrupt.__new__(interrupt.CheckpointOnInterrupt)
    callback.__dict__.update({"_stopping": False})
    callback.setup()
    first, second, paused = _trial("a"), _trial("b"), _trial("c", Trial.PAUSED)
    trials = [first, second, paused]
    result = {}
    callback.on_trial_result(0, trials, first, result)
    assert SHOULD_CHECKPOINT not in result  # no request: Tune's own schedule
    with interrupt.checkpoint_on_interrupt(), _tune_loop() as stopped:
        callback.on_step_end(0, trials)
        assert not stopped.is_set()
        interrupt.stop_requested.set()
        for trial in (first, second):
            result = {}
            callback.on_trial_result(1, trials, trial, result)
            assert result[SHOULD_CHECKPOINT] is True
        callback.on_checkpoint(1, trials, first, checkpoint=None)
        callback.on_step_end(1, trials)
        assert not stopped.is_set()  # b has not saved yet; a paused trial is not waited for
        later = {}
        callback.on_trial_result(2, trials, first, later)
        assert later[SHOULD_CHECKPOINT] is True  # a trains on while b saves: nothing to redo
        saving = _trial("a")
        saving.is_saving = True
        pbt_asked = {}
        callback.on_trial_result(2, trials, saving, pbt_asked)
        assert SHOULD_CHECKPOINT not in pbt_asked  # a save already scheduled is not doubled
        paused.status = Trial.RUNNING  # started after the request: not waited for
        callback.on_checkpoint(1, trials, second, checkpoint=None)
        callback.on_step_end(1, trials)
        assert stopped.is_set()
    assert not interrupt.stop_requested.is_set()  # the next run starts afresh


def test_the_first_ctrl_c_asks_for_checkpoints_the_second_stops_the_third_interrupts(capsys):
    outer = signal.getsignal(signal.SIGINT)
    with interrupt.checkpoint_on_interrupt(), _tune_loop() as stopped:
        assert os.environ["TUNE_DISABLE_SIGINT_HANDLER"] == "1"  # Tune leaves Ctrl-C to drs
        _press()
        assert interrupt.stop_requested.is_set() and not stopped.is_set()
        assert "with a checkpoint (Ctrl-C again: stop now)" in capsys.readouterr().err
        _press()
        assert stopped.is_set()  # Tune's own stop; its handler put drs's back
        with pytest.raises(KeyboardInterrupt):  # ... and a third press cuts its final save short
            _press()
    assert signal.getsignal(signal.SIGINT) is outer
    assert "TUNE_DISABLE_SIGINT_HANDLER" not in os.environ


def test_without_the_callback_the_first_ctrl_c_is_tunes_stop(capsys):
    # A run started before tuning/interrupt.py: its pickled callbacks have no
    # CheckpointOnInterrupt, so nothing would checkpoint; Ctrl-C is Tune's stop as before.
    with interrupt.checkpoint_on_interrupt(), _tune_loop() as stopped:
        interrupt.callback_active.clear()
        _press()
        assert stopped.is_set()
    assert "stopping now" in capsys.readouterr().err


def test_a_ctrl_c_before_tunes_loop_is_a_keyboard_interrupt():
    # Ray still starting, or a Ray Client run (Tune's loop is remote): SIGUSR1 has no
    # handler of Tune's here, and would kill the process without one.
    with interrupt.checkpoint_on_interrupt():
        with pytest.raises(KeyboardInterrupt):
            _press()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGUSR1)
            time.sleep(5)  # the handler runs at once


def test_a_ctrl_c_while_a_side_by_side_run_starts_is_passed_on_to_it(tmp_path, monkeypatch):
    from analysis import cli
    from tuning import side_by_side

    started = []
    real_popen = side_by_side.subprocess.Popen

    def popen_then_ctrl_c(command, **kwargs):
        child = real_popen(["sleep", "60"], **kwargs)
        started.append(child)
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C before drs has registered the child
        time.sleep(0.1)  # the handler runs here, between Popen and the registration
        return child

    monkeypatch.setattr(side_by_side.subprocess, "Popen", popen_then_ctrl_c)
    args = cli.build_parser().parse_args(
        ["run", "experiments/thesis.yaml", "--only", "exp5", "--only", "exp6", "--storage", str(tmp_path)]
    )
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as `drs run ... &` in a script starts it
    try:
        with pytest.raises(KeyboardInterrupt):
            side_by_side.run_side_by_side(args, {name: ["--only", name] for name in ("exp5", "exp6")}, 2)
        assert len(started) == 1  # the second run was never started
        assert started[0].wait(10) == -signal.SIGINT
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # put back
    finally:
        signal.signal(signal.SIGINT, previous)
        for child in started:
            child.kill()
            child.wait()
