"""`drs publish`: a run laid out under results/<row>/, as a row is committed. The whole
layout (evaluation, figures, video) of a really trained run: test_tune_e2e.py."""

import json
import pathlib
import shutil

import pandas as pd
import pytest
import yaml
from tensorboardX import SummaryWriter

from analysis import publish
from tuning import cli, run_record
from tuning.experiment import RESTORE_KEY

TRIAL = "PPO_QuadrupedWalker-v0_00000"
DAY1, DAY2, DAY3 = "2026-12-01T10:00:00", "2026-12-02T09:00:00", "2026-12-03T09:00:00"  # session starts


def _fake_run(
    run_dir: pathlib.Path,
    checkpoint: pathlib.Path,
    iterations: range,
    sessions: list[str],
    restored_from: str | None = None,
    experiment: str = "exp6",
) -> pathlib.Path:
    """A run directory as `drs run` leaves it: record, one trial with params.json, a
    checkpoint (a committed one, renamed) and TensorBoard scalars for `iterations`."""
    trial = run_dir / TRIAL
    trial.mkdir(parents=True)
    (trial / "params.json").write_text("{}")
    shutil.copytree(checkpoint, trial / f"checkpoint_{len(iterations):06d}")
    with SummaryWriter(str(trial)) as writer:
        for iteration in iterations:
            writer.add_scalar("ray/tune/env_runners/episode_return_mean", float(iteration), iteration)
    config = {"seed": 0, **({"learner_config_dict": {RESTORE_KEY: restored_from}} if restored_from else {})}
    record = {
        "name": experiment,
        "experiment_name": experiment,
        "seed": 0,
        "experiment": {"config": config},
        "sessions": [{"started": started, "iterations_reached": 0} for started in sessions],
    }
    run_record.write(str(run_dir), record)
    return run_dir


def _curve(out: pathlib.Path) -> list[int]:
    return pd.read_csv(out / "learning_curve.csv")["training_iteration"].tolist()


def test_checkpoint_only_copies_the_newest_checkpoint_record_and_curve(tmp_path, committed_checkpoint):
    run = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, range(1, 6), [DAY1])
    out = tmp_path / "results" / "exp6"
    paths = publish.publish(run, out, checkpoint_only=True, say=lambda line: None)
    assert sorted(p.name for p in out.iterdir()) == [
        "checkpoint_000005",
        "drs_run.yaml",
        "learning_curve.csv",
        "learning_curve.png",
    ]
    assert out / "checkpoint_000005" in paths
    assert _curve(out) == [1, 2, 3, 4, 5]
    assert run_record.read(str(out))["sessions"] == run_record.read(str(run))["sessions"]


def test_a_newer_checkpoint_replaces_the_old_and_what_was_made_from_it(tmp_path, committed_checkpoint):
    out = tmp_path / "results" / "exp6"
    for stale in ("checkpoint_000002", "evaluation", "figures"):
        (out / stale).mkdir(parents=True)
    (out / publish.VIDEO).write_bytes(b"old")
    run = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, range(1, 6), [DAY1])
    publish.publish(run, out, checkpoint_only=True, say=lambda line: None)
    assert not {"checkpoint_000002", "evaluation", "figures", publish.VIDEO} & {p.name for p in out.iterdir()}
    assert (out / "checkpoint_000005" / "rllib_checkpoint.json").is_file()
    assert not list(out.glob(".*partial"))


def test_a_restored_run_keeps_the_rows_earlier_curve_and_sessions_once(tmp_path, committed_checkpoint):
    out = tmp_path / "results" / "exp6"
    first = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, range(1, 11), [DAY1])
    publish.publish(first, out, checkpoint_only=True, say=lambda line: None)
    # Next session, the run directory gone: `drs run --restore results/exp6/checkpoint_000010`.
    restored = _fake_run(
        tmp_path / "runs" / "exp6_2026-12-02_09-00-00",
        committed_checkpoint,
        range(11, 16),
        [DAY2],
        restored_from=str(out / "checkpoint_000010"),
    )
    for _ in range(2):  # publishing the same run twice changes nothing
        publish.publish(restored, out, checkpoint_only=True, say=lambda line: None)
        assert _curve(out) == list(range(1, 16))
        started = [session["started"] for session in run_record.read(str(out))["sessions"]]
        assert started == [DAY1, DAY2]
    curve = pd.read_csv(out / "learning_curve.csv", index_col="training_iteration")
    assert curve.loc[12, "episode_return_mean"] == 12.0 and curve.loc[3, "episode_return_mean"] == 3.0


def test_a_new_run_of_the_row_replaces_its_curve_and_sessions(tmp_path, committed_checkpoint):
    out = tmp_path / "results" / "exp6"
    old = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, range(1, 11), [DAY1])
    publish.publish(old, out, checkpoint_only=True, say=lambda line: None)
    new = _fake_run(tmp_path / "runs" / "exp6_again", committed_checkpoint, range(1, 4), [DAY3])
    publish.publish(new, out, checkpoint_only=True, say=lambda line: None)
    assert _curve(out) == [1, 2, 3]
    assert [s["started"] for s in run_record.read(str(out))["sessions"]] == [DAY3]


def test_publish_refuses_what_is_not_one_run_of_this_row(tmp_path, committed_checkpoint, capsys):
    run = _fake_run(tmp_path / "runs" / "exp2", committed_checkpoint, range(1, 3), [DAY1], None, "exp2")
    out = tmp_path / "results" / "exp6"
    out.mkdir(parents=True)
    shutil.copyfile(
        committed_checkpoint.parent / run_record.RUN_RECORD_FILE, out / run_record.RUN_RECORD_FILE
    )
    assert cli.main(["publish", str(run), "--out", str(out), "--checkpoint-only"]) == 2
    assert "holds exp6 (seed 0); this run is exp2 (seed 0)" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [run_record.RUN_RECORD_FILE]  # untouched

    (run / "PPO_second").mkdir()
    (run / "PPO_second" / "params.json").write_text(json.dumps({}))
    assert cli.main(["publish", str(run), "--out", str(tmp_path / "x"), "--checkpoint-only"]) == 2
    assert "2 trials; drs publish takes a run of one trial" in capsys.readouterr().err
    assert cli.main(["publish", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "not a drs run directory" in capsys.readouterr().err
    assert cli.main(["publish", str(tmp_path / "none"), "--out", str(tmp_path / "x")]) == 2
    assert "no such run directory" in capsys.readouterr().err
    assert cli.main(["publish", str(run), "--out", str(tmp_path / "x"), "--episodes", "0"]) == 2


@pytest.mark.parametrize("damaged", ["rllib_checkpoint.json", "algorithm_state.pkl"])
def test_publish_takes_the_newest_complete_checkpoint(tmp_path, committed_checkpoint, damaged):
    run = _fake_run(tmp_path / "runs" / "exp6", committed_checkpoint, range(1, 6), [DAY1])
    newer = run / TRIAL / "checkpoint_000009"
    shutil.copytree(committed_checkpoint, newer)
    (newer / damaged).write_bytes(b"cut sh")  # a kill while saving
    out = tmp_path / "results" / "exp6"
    publish.publish(run, out, checkpoint_only=True, say=lambda line: None)
    assert [p.name for p in out.glob("checkpoint_*")] == ["checkpoint_000005"]
    assert yaml.safe_load((out / run_record.RUN_RECORD_FILE).read_text())["name"] == "exp6"
