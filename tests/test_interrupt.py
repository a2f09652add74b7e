"""Ctrl-C that loses no iteration (tuning/interrupt.py): the callback's decisions, and the
handler's first and second press. The whole path through `drs run` and `drs resume` is
tests/test_tune_e2e.py::test_ctrl_c_checkpoints_the_iteration_and_resume_continues_from_it."""

import os
import signal
from types import SimpleNamespace

from ray.tune.experiment import Trial
from ray.tune.result import SHOULD_CHECKPOINT

from tuning import interrupt


def _trial(trial_id: str, status: str = Trial.RUNNING) -> SimpleNamespace:
    return SimpleNamespace(trial_id=trial_id, status=status)


def _signals_sent(monkeypatch) -> list:
    sent = []
    monkeypatch.setattr(interrupt.os, "kill", lambda pid, signum: sent.append((pid, signum)))
    return sent


def test_after_a_stop_request_each_running_trial_checkpoints_once_then_tune_stops(monkeypatch):
    sent = _signals_sent(monkeypatch)
    callback = interrupt.CheckpointOnInterrupt()
    first, second, paused = _trial("a"), _trial("b"), _trial("c", Trial.PAUSED)
    trials = [first, second, paused]
    result = {}
    callback.on_trial_result(0, trials, first, result)
    callback.on_step_end(0, trials)
    assert SHOULD_CHECKPOINT not in result and sent == []  # no request: Tune's own schedule
    with interrupt.checkpoint_on_interrupt():
        interrupt.stop_requested.set()
        for trial in (first, second):
            result = {}
            callback.on_trial_result(1, trials, trial, result)
            assert result[SHOULD_CHECKPOINT] is True
        callback.on_checkpoint(1, trials, first, checkpoint=None)
        callback.on_step_end(1, trials)
        assert sent == []  # b has not saved yet; a paused trial is not waited for
        callback.on_checkpoint(1, trials, second, checkpoint=None)
        later = {}
        callback.on_trial_result(2, trials, first, later)
        assert SHOULD_CHECKPOINT not in later  # one checkpoint per trial is enough
        callback.on_step_end(1, trials)
        callback.on_step_end(2, trials)
        assert sent == [(os.getpid(), interrupt.TUNE_STOP_SIGNAL)]  # once
    assert not interrupt.stop_requested.is_set()  # the next run starts afresh


def test_the_first_ctrl_c_asks_for_checkpoints_the_second_stops_at_once(monkeypatch, capsys):
    sent = _signals_sent(monkeypatch)
    outer = signal.getsignal(signal.SIGINT)
    monkeypatch.delenv("TUNE_DISABLE_SIGINT_HANDLER", raising=False)
    with interrupt.checkpoint_on_interrupt():
        assert os.environ["TUNE_DISABLE_SIGINT_HANDLER"] == "1"  # Tune leaves Ctrl-C to drs
        interrupt.CheckpointOnInterrupt().setup()
        handler = signal.getsignal(signal.SIGINT)
        handler(signal.SIGINT, None)
        assert interrupt.stop_requested.is_set() and sent == []
        assert "with a checkpoint (Ctrl-C again: stop now)" in capsys.readouterr().err
        handler(signal.SIGINT, None)
        assert sent == [(os.getpid(), interrupt.TUNE_STOP_SIGNAL)]  # Tune's own stop
        assert signal.getsignal(signal.SIGINT) is outer  # a third press is Python's again
    assert signal.getsignal(signal.SIGINT) is outer
    assert "TUNE_DISABLE_SIGINT_HANDLER" not in os.environ


def test_without_the_callback_the_first_ctrl_c_stops_at_once(monkeypatch, capsys):
    # A run started before tuning/interrupt.py: its pickled callbacks have no
    # CheckpointOnInterrupt, so nothing would checkpoint; Ctrl-C is Tune's stop as before.
    sent = _signals_sent(monkeypatch)
    with interrupt.checkpoint_on_interrupt():
        signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
        assert sent == [(os.getpid(), interrupt.TUNE_STOP_SIGNAL)]
    assert "stopping now" in capsys.readouterr().err
