"""The run record (tuning/run_record.py): RunRecord reads and writes drs_run.yaml whole,
keeps the keys only people read, reads older records with the defaults, and keeps one line
per session."""

from types import SimpleNamespace

import pytest
import yaml

from tuning import experiment, run_record
from tuning.errors import ConfigError
from tuning.run_record import RunRecord


def test_a_record_written_before_the_typed_experiment_reads_with_the_defaults():
    old_entry = {"stop": {"training_iteration": 5}, "config": {"seed": 3, "env_config": {"lidar": "old"}}}
    read = RunRecord.from_dict({"name": "exp2_2026-11-30_10-00-00", "experiment": old_entry}).experiment()
    assert read.name == "exp2" and read.seed == 3 and read.env_config == {"lidar": "old"}
    assert read.learner == experiment.Experiment(name="x").learner and read.scheduler is None


def test_a_record_that_cannot_be_written_leaves_the_old_one_whole(tmp_path):
    RunRecord.from_dict({"name": "exp6", "sessions": [{"iterations": 10}]}).write(str(tmp_path))
    with pytest.raises(yaml.representer.RepresenterError):
        RunRecord.from_dict({"name": "exp6", "sessions": [object()]}).write(str(tmp_path))
    assert RunRecord.read(str(tmp_path)).sessions == ({"iterations": 10},)
    RunRecord.from_dict({"name": "exp6", "sessions": []}).write(str(tmp_path))
    assert RunRecord.read(str(tmp_path)).sessions == ()
    assert [p.name for p in tmp_path.iterdir()] == [run_record.RUN_RECORD_FILE]


def test_a_record_read_and_written_back_is_the_same_file(tmp_path):
    """Every key, also those drs never reads (notes, versions), in its order."""
    written = {"name": "exp6", "started": "s0", "notes": "by hand", "seed": 1, "experiment": {"stop": {}}}
    (tmp_path / run_record.RUN_RECORD_FILE).write_text(yaml.safe_dump(written, sort_keys=False))
    before = (tmp_path / run_record.RUN_RECORD_FILE).read_text()
    RunRecord.read(str(tmp_path)).write(str(tmp_path))
    assert (tmp_path / run_record.RUN_RECORD_FILE).read_text() == before
    assert RunRecord.is_run_dir(tmp_path) and not RunRecord.is_run_dir(tmp_path / "elsewhere")


@pytest.mark.parametrize("content", ["[1, 2]\n", "seed: 3\n"])
def test_a_damaged_record_is_one_line(tmp_path, content):
    (tmp_path / run_record.RUN_RECORD_FILE).write_text(content)
    with pytest.raises(ConfigError, match="damaged"):
        RunRecord.read(str(tmp_path))


def test_a_session_line_is_written_as_it_starts_and_completed_once_at_its_end(tmp_path):
    RunRecord.from_dict({"name": "exp6", "sessions": [{"started": "s0", "ended": "e0"}]}).write(str(tmp_path))
    run_record.start_session(str(tmp_path), "s1", ["drs", "resume", "runs/exp6"])
    opened = RunRecord.read(str(tmp_path)).sessions[-1]
    assert opened == {
        "started": "s1",
        "ended": None,
        "command": ["drs", "resume", "runs/exp6"],
        "iterations_reached": None,
    }
    result = SimpleNamespace(metrics={"training_iteration": 40}, path="/runs/exp6/PPO_1", checkpoint=None)
    run_record.record_outcome(str(tmp_path), [result], "s1", ["drs", "resume", "runs/exp6"])
    sessions = RunRecord.read(str(tmp_path)).sessions
    assert [s["started"] for s in sessions] == ["s0", "s1"]
    assert sessions[1]["ended"] is not None and sessions[1]["iterations_reached"] == 40
    run_record.record_outcome(str(tmp_path), [result], "s2", [])  # no line opened: appended
    assert [s["started"] for s in RunRecord.read(str(tmp_path)).sessions] == ["s0", "s1", "s2"]
