"""`drs publish`: a run laid out under results/<row>/, as a row is committed. The whole
layout (evaluation, figures, video) of a really trained run: test_tune_e2e.py."""

import pathlib
import pickle
import shutil

import pandas as pd
import pytest
from tensorboardX import SummaryWriter

from analysis import cli, publish
from tuning import checkpoints, run_record
from tuning.experiment import RESTORE_KEY
from tuning.run_record import RunRecord

TRIAL = "PPO_QuadrupedWalker-v0_00000"
DAY1, DAY2, DAY3 = "2026-12-01T10:00:00", "2026-12-02T09:00:00", "2026-12-03T09:00:00"  # session starts


def _checkpoint(source: pathlib.Path, target: pathlib.Path, iteration: int) -> pathlib.Path:
    """A copy of a committed checkpoint that says it was saved at `iteration`."""
    shutil.copytree(source, target)
    state_file = target / "algorithm_state.pkl"
    state = pickle.loads(state_file.read_bytes())
    state["training_iteration"] = iteration
    state_file.write_bytes(pickle.dumps(state))
    return target


def _fake_run(
    run_dir: pathlib.Path,
    source: pathlib.Path,
    checkpoint_at: int,
    logged: range,
    sessions: list[dict],
    restored_from: pathlib.Path | None = None,
    experiment: str = "exp6",
    offset: float = 0.0,
) -> pathlib.Path:
    """A run directory as `drs run` leaves it: its record, one trial (params.json, one
    checkpoint at iteration `checkpoint_at`) and TensorBoard scalars for `logged`: the
    return of iteration i is offset + i."""
    trial = run_dir / TRIAL
    trial.mkdir(parents=True)
    (trial / "params.json").write_text("{}")
    _checkpoint(source, trial / f"checkpoint_{checkpoint_at // 10:06d}", checkpoint_at)
    with SummaryWriter(str(trial)) as writer:
        for iteration in logged:
            writer.add_scalar("ray/tune/env_runners/episode_return_mean", offset + iteration, iteration)
    config = {
        "seed": 0,
        **({"learner_config_dict": {RESTORE_KEY: str(restored_from)}} if restored_from else {}),
    }
    record = {
        "name": run_dir.name,
        "experiment_name": experiment,
        "seed": 0,
        "experiment": {"config": config},
        "sessions": sessions,
    }
    RunRecord.from_dict(record).write(str(run_dir))
    return run_dir


def _session(started: str, reached: int | None) -> dict:
    return {"started": started, "ended": None if reached is None else started, "iterations_reached": reached}


def _curve(out: pathlib.Path) -> pd.Series:
    return pd.read_csv(out / "learning_curve.csv", index_col="training_iteration")["episode_return_mean"]


def _publish(run: pathlib.Path, out: pathlib.Path, said: list[str] | None = None) -> list[pathlib.Path]:
    return publish.publish(run, out, checkpoint_only=True, say=(said if said is not None else []).append)


@pytest.fixture
def row(tmp_path) -> pathlib.Path:
    return tmp_path / "results" / "exp6"


def test_checkpoint_only_copies_the_newest_checkpoint_record_and_curve(tmp_path, row, committed_checkpoint):
    run = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, 5, range(1, 8), [_session(DAY1, 7)])
    said = []
    paths = _publish(run, row, said)
    assert sorted(p.name for p in row.iterdir()) == [
        "checkpoint_000000",
        "drs_run.yaml",
        "learning_curve.csv",
        "learning_curve.png",
    ]
    assert row / "checkpoint_000000" in paths
    assert checkpoints.training_iteration(row / "checkpoint_000000") == 5
    # Iterations 6 and 7 are not in the checkpoint: a restore from it trains them again.
    assert _curve(row).index.tolist() == [1, 2, 3, 4, 5]
    assert list(RunRecord.read(str(row)).sessions) == [_session(DAY1, 7)]
    assert said[0].endswith(
        "checkpoint_000000 (iteration 5), record of 1 session, learning curve of 5 iterations"
    )


def test_a_session_still_training_is_published_as_in_progress(tmp_path, row, committed_checkpoint):
    sessions = [_session(DAY1, 10), _session(DAY2, None)]  # the second one is running now
    run = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, 20, range(1, 24), sessions)
    _publish(run, row)
    published = list(RunRecord.read(str(row)).sessions)
    assert published[0] == _session(DAY1, 10)
    assert published[1]["iterations_reached"] == 20 and published[1]["in_progress_when_published"]
    assert (
        list(RunRecord.read(str(run)).sessions)[1]["iterations_reached"] is None
    )  # the run's own is untouched


def test_a_newer_checkpoint_replaces_the_old_and_what_was_made_from_it(tmp_path, row, committed_checkpoint):
    _checkpoint(committed_checkpoint, row / "checkpoint_000001", 10)
    for stale in ("evaluation", "figures", ".checkpoint_000003.partial"):  # the last: an interrupted publish
        (row / stale).mkdir(parents=True)
    (row / publish.VIDEO).write_bytes(b"old")
    run = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, 30, range(1, 31), [_session(DAY1, 30)])
    _publish(run, row)
    assert sorted(p.name for p in row.iterdir()) == [
        "checkpoint_000003",
        "drs_run.yaml",
        "learning_curve.csv",
        "learning_curve.png",
    ]


def test_the_same_checkpoint_again_keeps_its_evaluation_and_another_of_that_name_does_not(
    tmp_path, row, committed_checkpoint
):
    run = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, 30, range(1, 31), [_session(DAY1, 30)])
    _publish(run, row)
    (row / "evaluation").mkdir()
    _publish(run, row)  # e.g. --checkpoint-only after the full publish
    assert (row / "evaluation").is_dir()
    # A run from scratch that reached the same iteration: same name, other weights.
    again = _fake_run(
        tmp_path / "runs" / "exp6_b", committed_checkpoint, 30, range(1, 31), [_session(DAY3, 30)]
    )
    module = again / TRIAL / "checkpoint_000003" / checkpoints.REQUIRED_FILES[-1]
    module.write_bytes(pickle.dumps({"other": "weights"}))
    _publish(again, row)
    assert not (row / "evaluation").exists()
    assert (row / "checkpoint_000003" / checkpoints.REQUIRED_FILES[-1]).read_bytes() == module.read_bytes()


def test_an_earlier_iteration_than_the_rows_is_refused(tmp_path, row, committed_checkpoint, capsys):
    _checkpoint(committed_checkpoint, row / "checkpoint_000099", 1000)
    run = _fake_run(
        tmp_path / "runs" / "exp6", committed_checkpoint, 250, range(1, 251), [_session(DAY1, 250)]
    )
    assert cli.main(["publish", str(run), "--out", str(row), "--checkpoint-only"]) == 2
    assert "holds iteration 1000 (checkpoint_000099); this run's newest checkpoint is iteration 250" in (
        capsys.readouterr().err
    )
    assert [p.name for p in row.iterdir()] == ["checkpoint_000099"]


def test_a_run_restored_from_the_row_keeps_its_earlier_curve_and_sessions_once(
    tmp_path, row, committed_checkpoint
):
    first = _fake_run(
        tmp_path / "runs" / "exp6", committed_checkpoint, 10, range(1, 11), [_session(DAY1, 10)]
    )
    _publish(first, row)
    # Next session, runs/ gone: `drs run --restore results/exp6/checkpoint_000001`.
    restored = _fake_run(
        tmp_path / "runs" / "exp6_2026-12-02_09-00-00",
        committed_checkpoint,
        15,
        range(11, 16),
        [_session(DAY2, 15)],
        restored_from=row / "checkpoint_000001",
    )
    for _ in range(2):  # publishing the same run twice changes nothing
        _publish(restored, row)
        assert _curve(row).to_dict() == {i: float(i) for i in range(1, 16)}
        assert list(RunRecord.read(str(row)).sessions) == [_session(DAY1, 10), _session(DAY2, 15)]


def test_a_resume_that_continued_as_a_new_run_keeps_the_old_runs_curve_to_its_checkpoint(
    tmp_path, row, committed_checkpoint
):
    # runs/exp6 trained to 12, checkpointed at 10; `drs resume` found Tune's state naming an
    # older checkpoint and continued as a new run from checkpoint_000001 (iteration 10).
    old = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, 10, range(1, 13), [_session(DAY1, 12)])
    new = _fake_run(
        tmp_path / "runs" / "exp6_2026-12-02_09-00-00",
        committed_checkpoint,
        20,
        range(11, 21),
        [_session(DAY2, 20)],
        restored_from=old / TRIAL / "checkpoint_000001",
        offset=100.0,
    )
    said = []
    _publish(new, row, said)
    curve = _curve(row)
    assert curve.index.tolist() == list(range(1, 21))
    assert curve[10] == 10.0 and curve[12] == 112.0  # the old run's up to its checkpoint, then the new one's
    assert [s["started"] for s in RunRecord.read(str(row)).sessions] == [DAY1, DAY2]
    assert not any("warning" in line for line in said)


def test_a_restore_from_elsewhere_says_what_the_row_is_missing(tmp_path, row, committed_checkpoint):
    run = _fake_run(
        tmp_path / "runs" / "exp6",
        committed_checkpoint,
        20,
        range(11, 21),
        [_session(DAY2, 20)],
        restored_from=pathlib.Path("/nowhere/runs/exp6/PPO_x/checkpoint_000000"),
    )
    said = []
    _publish(run, row, said)
    assert _curve(row).index.tolist() == list(range(11, 21))
    assert "warning: restored from /nowhere/runs/exp6/PPO_x/checkpoint_000000, not here" in said[-1]


def test_a_new_run_of_the_row_replaces_its_curve_and_sessions(tmp_path, row, committed_checkpoint):
    old = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, 10, range(1, 11), [_session(DAY1, 10)])
    _publish(old, row)
    new = _fake_run(
        tmp_path / "runs" / "exp6_again", committed_checkpoint, 30, range(1, 31), [_session(DAY3, 30)]
    )
    _publish(new, row)
    assert _curve(row).index.tolist() == list(range(1, 31))
    assert [s["started"] for s in RunRecord.read(str(row)).sessions] == [DAY3]


def test_publish_refuses_what_is_not_one_run_of_this_row(tmp_path, row, committed_checkpoint, capsys):
    run = _fake_run(tmp_path / "runs" / "exp2", committed_checkpoint, 2, range(1, 3), [], experiment="exp2")
    row.mkdir(parents=True)
    record = run_record.RUN_RECORD_FILE
    shutil.copyfile(committed_checkpoint.parent / record, row / record)
    assert cli.main(["publish", str(run), "--out", str(row), "--checkpoint-only"]) == 2
    assert "holds exp6 (seed 0); this run is exp2 (seed 0)" in capsys.readouterr().err
    assert [p.name for p in row.iterdir()] == [record]  # untouched
    assert cli.main(["publish", str(run), "--out", str(run / "results"), "--checkpoint-only"]) == 2
    assert "inside the run directory" in capsys.readouterr().err

    (run / "PPO_second").mkdir()
    (run / "PPO_second" / "params.json").write_text("{}")
    assert cli.main(["publish", str(run), "--out", str(tmp_path / "x"), "--checkpoint-only"]) == 2
    assert "2 trials; drs publish takes a run of one trial" in capsys.readouterr().err
    assert cli.main(["publish", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "not a drs run directory" in capsys.readouterr().err
    assert cli.main(["publish", str(tmp_path / "none"), "--out", str(tmp_path / "x")]) == 2
    assert "no such run directory" in capsys.readouterr().err
    assert cli.main(["publish", str(run), "--out", str(tmp_path / "x"), "--episodes", "0"]) == 2
    assert "--episodes and --workers must be positive" in capsys.readouterr().err


@pytest.mark.parametrize("damaged", ["rllib_checkpoint.json", "algorithm_state.pkl"])
def test_publish_takes_the_newest_complete_checkpoint(tmp_path, row, committed_checkpoint, damaged):
    run = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, 50, range(1, 61), [_session(DAY1, 60)])
    newer = _checkpoint(committed_checkpoint, run / TRIAL / "checkpoint_000006", 60)
    (newer / damaged).write_bytes(b"cut sh")  # a kill while saving
    _publish(run, row)
    assert [p.name for p in row.glob("checkpoint_*")] == ["checkpoint_000005"]
    assert _curve(row).index.max() == 50
