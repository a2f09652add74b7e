"""Experiment files: every entry validates and builds the appendix-A PPO config; bad input
gets one clear line and a non-zero exit; the entropy stopper of algorithm 4."""

import pathlib
import pickle
import re

import numpy as np
import pytest
import yaml

from tuning import cli, experiment
from tuning.entropy import NOT_CONVERGED, EntropyConvergence, entropy_has_converged
from tuning.learner import LeanPPOTorchLearner
from tuning.runner import build_ppo_config, build_stopper

THESIS = pathlib.Path(__file__).parent.parent / "experiments" / "thesis.yaml"

# Table 4.3: LIDAR, target velocity, penalty; the baseline uses eq. 4.1.
TABLE_4_3 = {
    "baseline": {"reward": "baseline", "lidar": "old", "target_velocity": 2.0, "penalty": "static"},
    "exp1": {
        "reward": "velocity",
        "lidar": "old",
        "target_velocity": 2.0,
        "velocity_dims": "xy",
        "penalty": "static",
    },
    "exp2": {
        "reward": "velocity",
        "lidar": "old",
        "target_velocity": 4.0,
        "velocity_dims": "xy",
        "penalty": "static",
    },
    "exp3": {
        "reward": "velocity",
        "lidar": "old",
        "target_velocity": 5.0,
        "velocity_dims": "xy",
        "penalty": "static",
    },
    "exp4": {
        "reward": "velocity",
        "lidar": "new",
        "target_velocity": 4.0,
        "velocity_dims": "xy",
        "penalty": "static",
    },
    "exp5": {
        "reward": "velocity",
        "lidar": "new",
        "target_velocity": 4.0,
        "velocity_dims": "x",
        "penalty": "static",
    },
    "exp6": {
        "reward": "velocity",
        "lidar": "new",
        "target_velocity": 4.0,
        "velocity_dims": "x",
        "penalty": "drs",
    },
}

APPENDIX_A = {
    "lr": 0.00005,
    "lambda_": 0.95,
    "gamma": 0.99,
    "vf_loss_coeff": 0.62,
    "entropy_coeff": 0.00045,
    "clip_param": 0.3,
    "kl_coeff": 1.0,
    "kl_target": 0.01,
    "vf_clip_param": 10.0,
    "minibatch_size": 20,
    "num_epochs": 20,
    "train_batch_size_per_learner": 4000,
    "rollout_fragment_length": 200,
}


def test_the_file_holds_the_baseline_and_experiments_1_to_6():
    assert list(experiment.load_file(THESIS)) == list(TABLE_4_3)


@pytest.mark.parametrize("name", list(TABLE_4_3))
def test_every_experiment_builds_exactly_the_appendix_a_config(name):
    config = build_ppo_config(experiment.Experiment.from_entry(name, experiment.load_file(THESIS)[name]))
    for attribute, value in APPENDIX_A.items():
        assert getattr(config, attribute) == value, attribute
    assert config.model_config["fcnet_hiddens"] == [256, 256]
    assert config.model_config["fcnet_activation"] == "tanh"
    assert config.enable_rl_module_and_learner  # the new API stack
    assert config.learner_class is LeanPPOTorchLearner  # same PPO loss, less overhead
    for key, value in TABLE_4_3[name].items():
        assert config.env_config[key] == value, (name, key)
    assert config.env_config["terrain"] == "rough"  # trained on rough terrain (section 4.3.2)


def test_experiments_differ_from_the_shared_base_only_in_env_config():
    entries = experiment.load_file(THESIS)
    reference = {k: v for k, v in entries["exp6"].items() if k != "config"}
    reference_config = {k: v for k, v in entries["exp6"]["config"].items() if k != "env_config"}
    for entry in entries.values():
        assert {k: v for k, v in entry.items() if k != "config"} == reference
        assert {k: v for k, v in entry["config"].items() if k != "env_config"} == reference_config


def test_stop_block_builds_max_iterations_and_opt_in_entropy_convergence():
    stopper = build_stopper({"training_iteration": 3})
    converged = {"drs": {"entropy_converged_at": 1}}
    assert [stopper("t", {**converged, "training_iteration": i}) for i in (1, 2, 3)] == [False, False, True]
    opted_in = build_stopper({"training_iteration": 3, "entropy_converged": True})
    assert opted_in("t", {**converged, "training_iteration": 1})
    assert not opted_in("t", {"drs": {"entropy_converged_at": NOT_CONVERGED}, "training_iteration": 1})


def test_thesis_runs_end_at_n_train_not_at_algorithm_4():
    entry = experiment.load_file(THESIS)["exp6"]
    assert entry["stop"] == {"training_iteration": 1000}
    assert entry["entropy_convergence"] == {"window": 500, "threshold": 0.025}
    config = build_ppo_config(experiment.Experiment.from_entry("exp6", entry))
    assert config.learner_config_dict["entropy_convergence"] == {"window": 500, "threshold": 0.025}


def test_the_old_stop_entropy_convergence_key_says_where_it_went():
    entry = experiment.load_file(THESIS)["exp6"]
    entry["stop"]["entropy_convergence"] = {"window": 500, "threshold": 0.025}
    with pytest.raises(experiment.ConfigError, match=r"stop.entropy_converged: true"):
        experiment.validate("exp6", entry)


# --- Algorithm 4 -----------------------------------------------------------------------
def test_entropy_convergence_needs_a_full_window():
    assert not entropy_has_converged([2.0] * 499, window=500, threshold=0.025)
    assert entropy_has_converged([2.0] * 500, window=500, threshold=0.025)


def test_entropy_convergence_uses_the_slope_of_the_last_window():
    rng = np.random.default_rng(0)
    falling = 10.0 - 0.05 * np.arange(600)  # slope -0.05 per iteration
    assert not entropy_has_converged(falling, window=500, threshold=0.025)
    plateau = np.concatenate([falling, 2.0 + rng.normal(0, 0.05, 500)])  # flat + noise
    assert entropy_has_converged(plateau, window=500, threshold=0.025)
    slow = 5.0 - 0.02 * np.arange(500)  # |slope| 0.02 < 0.025
    assert entropy_has_converged(slow, window=500, threshold=0.025)


def entropies_falling_then_flat(iterations: int = 30) -> list[float]:
    return [5.0 - 0.1 * i if i < 15 else 3.5 for i in range(iterations)]


def test_entropy_monitor_reports_the_first_iteration_it_fires_and_keeps_it():
    monitor = EntropyConvergence(window=10, threshold=0.025)
    reports = [monitor.update(i + 1, e) for i, e in enumerate(entropies_falling_then_flat())]
    first = reports[-1]["entropy_converged_at"]
    assert 16 <= first <= 25  # not while falling at 0.1 per iteration; once on the plateau
    assert all(r["entropy_converged_at"] == NOT_CONVERGED for r in reports[: first - 1])
    assert all(r["entropy_converged_at"] == first for r in reports[first - 1 :])
    assert np.isnan(reports[0]["entropy_slope"]) and abs(reports[-1]["entropy_slope"]) < 0.025
    assert pickle.loads(pickle.dumps(monitor)).converged_at == first


def test_entropy_monitor_replayed_from_history_continues_as_if_never_interrupted():
    history = list(enumerate(entropies_falling_then_flat(), start=1))
    straight = EntropyConvergence(window=10, threshold=0.025)
    expected = [straight.update(i, e) for i, e in history]
    resumed = EntropyConvergence(window=10, threshold=0.025)
    resumed.replay(history[:12])  # a checkpoint at iteration 12
    assert [resumed.update(i, e) for i, e in history[12:]] == expected[12:]


@pytest.mark.parametrize(
    ("convergence", "message"), [({"window": 1}, "at least 2"), ({"threshold": 0}, "(0, 1)")]
)
def test_bad_entropy_convergence_parameters_are_rejected(convergence, message):
    entry = experiment.load_file(THESIS)["exp6"]
    entry["entropy_convergence"] = convergence
    with pytest.raises(experiment.ConfigError, match=re.escape(message)):
        experiment.validate("exp6", entry)


# --- Overrides -------------------------------------------------------------------------
def test_overrides_default_to_config_and_parse_yaml_values():
    entry = experiment.load_file(THESIS)["exp6"]
    resolved = experiment.apply_overrides(
        entry,
        [
            "lr=1e-4",
            "env_config.penalty=static",
            "stop.training_iteration=7",
            "_model_config.fcnet_hiddens=[64, 64]",
        ],
    )
    assert resolved["config"]["lr"] == 1e-4
    assert resolved["config"]["env_config"]["penalty"] == "static"
    assert resolved["stop"]["training_iteration"] == 7
    assert resolved["config"]["_model_config"]["fcnet_hiddens"] == [64, 64]
    assert entry["config"]["lr"] == 0.00005  # the loaded entry is untouched


# --- Bad input: one line, exit 2 -------------------------------------------------------
def _drs_error(capsys, *argv: str) -> str:
    status = cli.main(["validate", *argv])
    captured = capsys.readouterr()
    assert status == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("drs: error: "), captured.err
    assert "Traceback" not in captured.err
    return lines[0]


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (["lrr=0.001"], "unknown key 'lrr' (did you mean 'lr'?)"),
        (
            ["sgd_minibatch_size=20"],
            "'sgd_minibatch_size' is an old RLlib name that the new API stack ignores; use 'minibatch_size'",
        ),
        (["num_sgd_iter=20"], "use 'num_epochs'"),
        (["model={}"], "use '_model_config'"),
        (["lr=fast"], "config.lr: expected int or float, got 'fast'"),
        (["num_epochs=2.5"], "config.num_epochs: expected int, got 2.5"),
        (["env_config.penalty=dynamic"], "penalty must be one of ('static', 'drs')"),
        (["env_config.lidr=new"], "unknown key 'lidr' (did you mean 'lidar'?)"),
        (
            ["stop.training_iteraton=3"],
            "unknown key 'training_iteraton' (did you mean 'training_iteration'?)",
        ),
        (["stop.training_iteration=0"], "must be positive"),
        (["checkpoint_config.checkpoint_freq=1"], "did you mean 'checkpoint_frequency'?"),
        (["_model_config.fcnet_hidden=[8]"], "did you mean 'fcnet_hiddens'?"),
        (["run=APPO"], "run must be 'PPO'"),
        (["learner=fast"], "learner must be one of ('lean', 'rllib')"),
        (["vf_clip=huber"], "vf_clip must be one of ('ppo2', 'ray')"),
        (["learner=rllib"], "vf_clip 'ppo2' needs learner 'lean'"),
        (["vf_clip_param=-1"], "config.vf_clip_param must be positive, got -1"),
        (["lr=-1"], "config.lr must be positive, got -1"),
        (["lr=.inf"], "config.lr must be positive, got inf"),
        (["gamma=1.5"], "config.gamma must be in [0, 1], got 1.5"),
        (["lambda=.nan"], "config.lambda must be in [0, 1], got nan"),
        (["num_epochs=0"], "config.num_epochs must be at least 1, got 0"),
        (["entropy_coeff=-1"], "config.entropy_coeff must be non-negative, got -1"),
        (["seed=abc"], "config.seed: expected int, got 'abc'"),
        (["_model_config.fcnet_activation=banana"], "unknown activation 'banana'"),
        (["checkpoint_config.num_to_keep=0"], "checkpoint_config.num_to_keep must be at least 1, got 0"),
        (["minibatch_size=5000"], "`minibatch_size` (5000) must be <= `train_batch_size_per_learner` (4000)"),
        (["rollout_fragment_length=150"], "cannot be achieved with your other settings"),
        (["env_config.target_velocity=.nan"], "target_velocity must be a finite number"),
        (["env_config.target_velocity=nan"], "target_velocity must be a finite number"),
        (["model_init=xavier"], "model_init must be one of ('normc', 'torch')"),
        (["evaluation_interval=-5"], "config.evaluation_interval must be non-negative, got -5"),
        (["rollout_fragment_length=0"], "config.rollout_fragment_length must be at least 1, got 0"),
        (["num_cpus_per_env_runner=-1"], "config.num_cpus_per_env_runner must be non-negative, got -1"),
        (["num_cpus_per_env_runner=.nan"], "config.num_cpus_per_env_runner must be non-negative, got nan"),
        (["max_failures=-1"], "max_failures must be non-negative, got -1"),
        (["grad_clip=-1"], "config.grad_clip must be positive, got -1"),
        (["env_config.reward_scale=0"], "reward_scale must be positive, got 0"),
        (["num_samples=0"], "num_samples must be at least 1, got 0"),
        (["stop.time_total_s=-5"], "stop.time_total_s must be positive, got -5"),
        (["_model_config.fcnet_hiddens=[100000, 100000]"], "20,010,900,000 network parameters (about 480 GB"),
        (["_model_config.fcnet_hiddens=[64, 0]"], "widths must be positive integers, got 0"),
        (["lr=" + "[" * 40 + "]" * 40], "cannot parse the value (nested deeper than 32 levels)"),
        (["evaluation_interval=2.5"], "config.evaluation_interval: expected int, got 2.5"),
        (["env_config.episode_terrains=[icy]"], "episode_terrains must be of ('rough', 'flat')"),
        (["env_config.max_episode_steps=10.5"], "max_episode_steps must be an integer, got 10.5"),
        (["env_config.joint_acceleration_unit=rad/s"], "joint_acceleration_unit must be one of"),
        (["stop.entropy_converged=yes please"], "entropy_converged: expected bool"),
        (["env=QuadrupedWalker-v9"], "unknown env 'QuadrupedWalker-v9' (did you mean 'QuadrupedWalker-v0'?)"),
        (["callbacks=x"], "'callbacks' is set by drs"),
        (["lr"], "--set 'lr': expected KEY=VALUE"),
        (["lr=[1, 2"], "--set 'lr=[1, 2': cannot parse the value"),
        (["=3"], "expected KEY=VALUE"),
    ],
)
def test_bad_overrides_are_rejected_with_a_clear_line(capsys, overrides, expected):
    argv = [str(THESIS), "--only", "exp6"]
    for override in overrides:
        argv += ["--set", override]
    assert expected in _drs_error(capsys, *argv)


def test_unknown_experiment_name(capsys):
    message = _drs_error(capsys, str(THESIS), "--only", "exp7")
    assert "no experiment 'exp7' (did you mean 'exp1'?)" in message or "no experiment 'exp7'" in message
    assert "baseline, exp1" in message


def test_missing_file(capsys, tmp_path):
    assert "no such experiment file" in _drs_error(capsys, str(tmp_path / "nope.yaml"))


def test_malformed_yaml_names_the_line(capsys, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("exp:\n  run: PPO\n  config: {lr: 1\n")
    assert "malformed YAML at line" in _drs_error(capsys, str(bad))


def test_entry_that_is_not_a_mapping(capsys, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("exp: 3\n")
    assert "experiment 'exp' must be a mapping" in _drs_error(capsys, str(bad))


def test_negative_stop_iters(capsys):
    assert "--stop-iters must be positive" in _drs_error(capsys, str(THESIS), "--stop-iters", "0")


@pytest.mark.smoke
@pytest.mark.parametrize("path", sorted(THESIS.parent.glob("*.yaml")), ids=lambda path: path.name)
def test_drs_validate_accepts_every_experiment_file(path, capsys):
    assert cli.main(["validate", str(path)]) == 0
    entries = [name for name in experiment.load_file(path) if not name.startswith("x-")]
    assert capsys.readouterr().out.count(": ok") == len(entries) >= (len(TABLE_4_3) if path == THESIS else 1)


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"exp:\n  run: PPO\n  run: PPO\n", "key 'run' given twice (line 3, column 3)"),
        (
            b"a0: &a0 [x, x]\n"
            + b"".join(b"a%d: &a%d [*a%d, *a%d]\n" % (i, i, i - 1, i - 1) for i in range(1, 120)),
            "more than 200 aliases",
        ),
        (  # few aliases, 9^9 values once expanded
            b"a0: &a0 [x, x, x, x, x, x, x, x, x]\n"
            + b"".join(
                b"a%d: &a%d [%s]\n" % (i, i, b", ".join([b"*a%d" % (i - 1)] * 9)) for i in range(1, 9)
            ),
            "values once its aliases are expanded",
        ),
        (b"[1, 2]: x\n", "malformed YAML"),
        ("exp:\n  description: caf\xe9\n".encode("latin-1"), "not a UTF-8 text file"),
        (b"\x00\x01binary", "a binary file, not YAML"),
    ],
)
def test_hostile_or_broken_yaml_is_one_line(tmp_path, capsys, content, expected):
    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    assert expected in _drs_error(capsys, str(path))


def test_anchors_and_merge_keys_are_still_fine():
    entries = experiment.load_file(THESIS)  # x- anchors, <<: merges
    assert entries["exp6"]["config"]["lr"] == 0.00005


@pytest.mark.parametrize("name", ["../escape", "a/b", ".hidden", "two words", ""])
def test_an_experiment_name_stays_inside_storage(tmp_path, capsys, name):
    path = tmp_path / "names.yaml"
    entry = experiment.load_file(THESIS)["exp6"]
    path.write_text(yaml.safe_dump({name: entry}))
    assert "a name is a directory of --storage" in _drs_error(capsys, str(path))


def test_an_experiment_has_every_default_once_and_round_trips_through_its_entry():
    entry = experiment.load_file(THESIS)["exp6"]
    for key in ("learner", "vf_clip", "model_init", "run", "env"):
        entry.pop(key, None)
    loaded = experiment.Experiment.from_entry("exp6", entry)
    defaults = experiment.Experiment(name="x")
    assert (loaded.run, loaded.env, loaded.learner, loaded.vf_clip, loaded.model_init) == (
        defaults.run,
        defaults.env,
        defaults.learner,
        defaults.vf_clip,
        defaults.model_init,
    )
    assert experiment.Experiment.from_entry("exp6", loaded.entry()) == loaded
    assert "scheduler" not in loaded.entry()  # unset, so the entry stays valid
    assert set(loaded.entry()) <= set(experiment.ENTRY_KEYS)
    assert loaded.env_config == entry["config"]["env_config"] and loaded.seed == entry["config"]["seed"]


def test_restoring_sets_the_checkpoint_without_touching_the_experiment():
    loaded = experiment.Experiment.from_entry("exp6", experiment.load_file(THESIS)["exp6"])
    restoring = loaded.restoring("/some/checkpoint_000004")
    assert restoring.config["learner_config_dict"][experiment.RESTORE_KEY] == "/some/checkpoint_000004"
    assert experiment.RESTORE_KEY not in loaded.config.get("learner_config_dict", {})
    assert (
        build_ppo_config(restoring).learner_config_dict[experiment.RESTORE_KEY] == "/some/checkpoint_000004"
    )


def test_a_record_written_before_the_typed_experiment_reads_with_the_defaults():
    from tuning import run_record

    old_entry = {"stop": {"training_iteration": 5}, "config": {"seed": 3, "env_config": {"lidar": "old"}}}
    read = run_record.experiment({"name": "exp2_2026-11-30_10-00-00", "experiment": old_entry})
    assert read.name == "exp2" and read.seed == 3 and read.env_config == {"lidar": "old"}
    assert read.learner == experiment.Experiment(name="x").learner and read.scheduler is None


def test_a_record_that_cannot_be_written_leaves_the_old_one_whole(tmp_path):
    from tuning import run_record

    run_record.write(str(tmp_path), {"name": "exp6", "sessions": [{"iterations": 10}]})
    with pytest.raises(yaml.representer.RepresenterError):
        run_record.write(str(tmp_path), {"name": "exp6", "sessions": [object()]})
    assert run_record.read(str(tmp_path)) == {"name": "exp6", "sessions": [{"iterations": 10}]}
    run_record.write(str(tmp_path), {"name": "exp6", "sessions": []})
    assert run_record.read(str(tmp_path))["sessions"] == []
    assert [p.name for p in tmp_path.iterdir()] == [run_record.RUN_RECORD_FILE]


def test_a_session_line_is_written_as_it_starts_and_completed_once_at_its_end(tmp_path):
    from types import SimpleNamespace

    from tuning import run_record

    run_record.write(str(tmp_path), {"name": "exp6", "sessions": [{"started": "s0", "ended": "e0"}]})
    run_record.start_session(str(tmp_path), "s1", ["drs", "resume", "runs/exp6"])
    opened = run_record.read(str(tmp_path))["sessions"][-1]
    assert opened == {
        "started": "s1",
        "ended": None,
        "command": ["drs", "resume", "runs/exp6"],
        "iterations_reached": None,
    }
    result = SimpleNamespace(metrics={"training_iteration": 40}, path="/runs/exp6/PPO_1", checkpoint=None)
    run_record.record_outcome(str(tmp_path), [result], "s1", ["drs", "resume", "runs/exp6"])
    sessions = run_record.read(str(tmp_path))["sessions"]
    assert [s["started"] for s in sessions] == ["s0", "s1"]
    assert sessions[1]["ended"] is not None and sessions[1]["iterations_reached"] == 40
    run_record.record_outcome(str(tmp_path), [result], "s2", [])  # no line opened: appended
    assert [s["started"] for s in run_record.read(str(tmp_path))["sessions"]] == ["s0", "s1", "s2"]


@pytest.mark.parametrize("value", [3, ["a"], None])
def test_a_description_is_text(value):
    entry = {**experiment.load_file(THESIS)["exp6"], "description": value}
    with pytest.raises(experiment.ConfigError, match="description: expected str"):
        experiment.Experiment.from_entry("exp6", entry)


def test_a_name_longer_than_a_directory_may_be_is_one_line(tmp_path, capsys):
    path = tmp_path / "long.yaml"
    path.write_text(f"{'x' * 150}:\n  config: {{lr: 0.001}}\n")
    assert cli.main(["validate", str(path)]) == 2
    assert "up to 100 letters" in capsys.readouterr().err
