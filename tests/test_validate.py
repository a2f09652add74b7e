"""`drs validate` (tuning/commands.py): every experiment file passes; bad input gets one
clear line and exit status 2, before any Ray process starts."""

import pathlib

import pytest
import yaml

from analysis import cli
from tuning import experiment_file

THESIS = pathlib.Path(__file__).parent.parent / "experiments" / "thesis.yaml"
THESIS_ROWS = 7  # the baseline and experiments 1-6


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
    entries = [name for name in experiment_file.load_file(path) if not name.startswith("x-")]
    assert capsys.readouterr().out.count(": ok") == len(entries) >= (THESIS_ROWS if path == THESIS else 1)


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


@pytest.mark.parametrize("name", ["../escape", "a/b", ".hidden", "two words", ""])
def test_an_experiment_name_stays_inside_storage(tmp_path, capsys, name):
    path = tmp_path / "names.yaml"
    entry = experiment_file.load_file(THESIS)["exp6"]
    path.write_text(yaml.safe_dump({name: entry}))
    assert "a name is a directory of --storage" in _drs_error(capsys, str(path))


def test_a_name_longer_than_a_directory_may_be_is_one_line(tmp_path, capsys):
    path = tmp_path / "long.yaml"
    path.write_text(f"{'x' * 150}:\n  config: {{lr: 0.001}}\n")
    assert cli.main(["validate", str(path)]) == 2
    assert "up to 100 letters" in capsys.readouterr().err


@pytest.mark.parametrize("stop", ["{}", "{entropy_converged: false}"])
def test_a_stop_that_never_ends_the_run_is_refused_by_validate(capsys, stop):
    """Before: `drs validate` passed it, and `drs run` failed after making the run directory."""
    message = _drs_error(capsys, str(THESIS), "--only", "exp6", "--set", f"stop={stop}")
    assert "stop: give at least training_iteration, so that the run ends" in message
