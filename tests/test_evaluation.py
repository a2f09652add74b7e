"""The evaluation protocol: Wilson intervals, gait labels, and `drs evaluate` on a freshly
built (untrained) policy."""

import pathlib
import shutil
import sys

import numpy as np
import pandas as pd
import pytest
import yaml

from analysis.evaluation import evaluate, summarize, wilson_interval
from analysis.gait import gait_label
from envs import constants as C
from tuning import experiment, experiment_file
from tuning.runner import build_ppo_config, register_env


def test_wilson_interval_known_values():
    assert wilson_interval(0, 100) == pytest.approx((0.0, 0.0370), abs=1e-4)
    assert wilson_interval(50, 100) == pytest.approx((0.4038, 0.5962), abs=1e-4)
    assert wilson_interval(91, 100) == pytest.approx((0.8377, 0.9519), abs=1e-4)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)


def _synthetic(phases: tuple[float, ...], duty: float = 0.6, steps: int = 300, swing: float = 0.4):
    """Commanded joint angles of legs with these hip phases (rad) at 2 Hz, and foot
    contacts: a foot is down for the `duty` share of its cycle, as its hip swings back."""
    t = np.arange(steps) / C.POLICY_HZ
    phase = 2 * np.pi * 2.0 * t[:, None] + np.asarray(phases)
    targets = np.zeros((steps, 8))
    targets[:, 0::2] = 0.5 + swing * np.sin(phase)
    contacts = (np.mod(phase, 2 * np.pi) / (2 * np.pi)) < duty
    return targets, contacts


def test_gait_labels_on_synthetic_patterns_and_the_open_loop_trot():
    from analysis.episode import OPEN_LOOP, load_policy, run_episode
    from analysis.gait import gait_measures

    pi = np.pi
    patterns = {
        "trotting": (0, pi, pi, 0),  # diagonal pairs together
        "pacing": (0, pi, 0, pi),  # lateral pairs together
        "bounding": (0, 0, pi, pi),  # front pair, then rear pair
        "skipping": (0, pi / 2, pi, 3 * pi / 2),  # a walk's sequence: no pair together
    }
    for expected, phases in patterns.items():
        assert gait_label(gait_measures(*_synthetic(phases)), 4.0) == expected, expected
    targets, contacts = _synthetic((0, pi, pi, 0))
    dragged = contacts.copy()
    dragged[:, 3] = True  # the rear-right foot never leaves the ground
    assert gait_label(gait_measures(targets, dragged), 4.0) == "dragging"
    still = targets.copy()
    still[:, 6] = 0.5  # the rear-right hip does not swing
    assert gait_label(gait_measures(still, contacts), 4.0) == "dragging"
    assert gait_label(gait_measures(targets, contacts), 0.3) == "crawling"  # figure 4.5b: below 0.5 m/s
    measures = gait_measures(targets, contacts)
    assert measures["stride_hz"] == pytest.approx(2.0, abs=0.1)
    assert measures["duty/front-left"] == pytest.approx(0.6, abs=0.02)
    # The project's open-loop trot (envs/open_loop.py) is a trot, at 1.3 m/s.
    policy, env_config = load_policy(OPEN_LOOP)
    episode = run_episode(policy, env_config, "flat", 0, max_steps=300)
    measures = gait_measures(episode.stacked("joint_targets"), episode.stacked("foot_contacts"))
    assert measures["sync/diagonal_a"] > 0.99 and measures["sync/front"] < -0.99
    assert gait_label(measures, 1.3) == "trotting"


@pytest.fixture(scope="module")
def untrained_checkpoint(tmp_path_factory):
    """A PPO algorithm built from exp6's entry (small network), saved without training."""
    import ray

    entry = experiment_file.apply_overrides(
        experiment_file.load_file("experiments/thesis.yaml")["exp6"],
        ["num_env_runners=0", "_model_config.fcnet_hiddens=[16, 16]"],
    )
    register_env()
    algorithm = build_ppo_config(experiment.Experiment.from_entry("exp6", entry)).build_algo()
    path = tmp_path_factory.mktemp("untrained") / "checkpoint_000000"
    algorithm.save_to_path(str(path))
    algorithm.stop()
    ray.shutdown()
    return path


@pytest.mark.smoke
def test_evaluation_writes_episodes_and_rates_that_add_up(untrained_checkpoint, tmp_path):
    from analysis.evaluation import write

    episodes_path, summary_path, info_path = write(
        untrained_checkpoint, tmp_path, episodes=2, terrains=("rough", "flat"), seed=7
    )
    episodes = pd.read_csv(episodes_path)
    assert list(episodes["terrain"]) == ["rough", "rough", "flat", "flat"]
    assert list(episodes["seed"]) == [7, 8, 7, 8]
    for column in (
        "return",
        "success",
        "fallen",
        "distance",
        "steps",
        "mean_x_velocity",
        "std_x_velocity",
        "gait",
        "reward/velocity",
        "reward/torque",
        "reward/joint_acceleration",
        "reward/fall",
        "finished",
    ):
        assert column in episodes, column
    terms = episodes[[c for c in episodes if c.startswith("reward/")]].sum(axis=1)
    np.testing.assert_allclose(terms, episodes["return"])  # reward_scale 1: the terms are the return
    info = yaml.safe_load(info_path.read_text())
    assert info["seeds"] == "7..8" and info["env_config"]["penalty"] == "drs"  # recorded, comparable
    summary = pd.read_csv(summary_path)
    assert list(summary["terrain"]) == ["rough", "flat"]
    np.testing.assert_allclose(summary["success_rate"] + summary["failure_rate"], 1.0)
    assert (summary["falling_rate"] <= summary["failure_rate"]).all()
    assert (summary["success_low"] <= summary["success_rate"]).all()
    assert (summary["success_rate"] <= summary["success_high"]).all()
    assert (summary["success_rate"] <= summary["finished_rate"]).all()
    assert list(summary.filter(like="success_at_").columns) == [f"success_at_{t}" for t in (0, 100, 200, 300)]


def test_summary_counts_finished_episodes_and_success_at_each_threshold():
    episodes = pd.DataFrame(
        {
            "terrain": ["rough"] * 5,
            "return": [350.0, 250.0, 150.0, -50.0, 400.0],
            "finished": [True, True, True, True, False],  # the last one fell (high return)
            "success": [True, False, False, False, False],
            "fallen": [False, False, False, False, True],
            "gait": ["trotting"] * 5,
            "distance": [84.0] * 4 + [30.0],
            "mean_x_velocity": [3.0] * 5,
        }
    )
    row = summarize(episodes).iloc[0]
    assert row["finished_rate"] == pytest.approx(0.8)
    assert [row[f"success_at_{t}"] for t in (0, 100, 200, 300)] == pytest.approx([0.6, 0.6, 0.4, 0.2])
    assert row["success_rate"] == pytest.approx(0.2)  # the env's own threshold (300)
    # The same episodes trained with reward_scale 5 (section 4.4): every return five times
    # larger, and the thresholds, of the unscaled return, with them. Before, 250 * 5 beat 300.
    scaled = episodes.assign(**{"return": episodes["return"] * 5})
    row = summarize(scaled, reward_scale=5.0).iloc[0]
    assert [row[f"success_at_{t}"] for t in (0, 100, 200, 300)] == pytest.approx([0.6, 0.6, 0.4, 0.2])


def test_same_seeds_same_results(untrained_checkpoint):
    first = evaluate(untrained_checkpoint, episodes=2, terrains=("rough",), seed=3)
    again = evaluate(untrained_checkpoint, episodes=2, terrains=("rough",), seed=3)
    pd.testing.assert_frame_equal(first, again)  # on Ray workers too: the test below
    other = evaluate(untrained_checkpoint, episodes=2, terrains=("rough",), seed=5)
    assert not np.allclose(first["return"], other["return"])
    assert summarize(first)["episodes"].iloc[0] == 2


def _log_policy_loads() -> None:
    """A Ray worker setup hook: each RLModule.from_checkpoint in the worker appends its pid
    and the directory it read to $DRS_TEST_LOAD_LOG."""
    import os

    from ray.rllib.core.rl_module.rl_module import RLModule

    load = RLModule.from_checkpoint.__func__

    def logged(cls, path, *args, **kwargs):
        with open(os.environ["DRS_TEST_LOAD_LOG"], "a") as log:
            log.write(f"{os.getpid()} {path}\n")
        return load(cls, path, *args, **kwargs)

    RLModule.from_checkpoint = classmethod(logged)


def test_each_ray_worker_loads_the_policy_once_from_the_object_store(untrained_checkpoint, tmp_path):
    """4 episodes on 2 and on 3 workers: one load per worker, from the files the driver put in
    the object store (not the checkpoint's path, which a node of a cluster may not see), and
    episodes.csv byte for byte the in-process one."""
    import ray
    from ray import cloudpickle

    from analysis.evaluation import run_evaluation
    from tuning.checkpoints import checkpoint_env_config

    options = {"episodes": 2, "terrains": ("rough", "flat"), "seed": 11}
    env_config = {**checkpoint_env_config(untrained_checkpoint), "max_episode_steps": 25}  # 1 s each
    in_process = run_evaluation(untrained_checkpoint, env_config, **options).to_csv(index=False)
    log = tmp_path / "loads.log"
    ray.shutdown()  # a Ray of an earlier test, without the hook
    # The hook is a test function: shipped by value (tests/ is not importable in a worker).
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        ray.init(
            address="local",  # its own, whatever Ray this machine last recorded as current
            num_cpus=3,
            include_dashboard=False,
            runtime_env={
                "worker_process_setup_hook": _log_policy_loads,
                "env_vars": {"DRS_TEST_LOAD_LOG": str(log)},
            },
        )
        for workers in (2, 3):
            log.unlink(missing_ok=True)
            frame = run_evaluation(untrained_checkpoint, env_config, workers=workers, **options)
            assert frame.to_csv(index=False) == in_process, workers
            loads = [line.split(" ", 1) for line in log.read_text().splitlines()]
            assert len(loads) == len({pid for pid, _ in loads}) == workers
            assert not any(path.startswith(str(untrained_checkpoint)) for _, path in loads)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
        ray.shutdown()


def test_evaluate_rejects_what_is_not_a_checkpoint(tmp_path, capsys, committed_checkpoint):
    from analysis import cli

    assert cli.main(["evaluate", str(tmp_path)]) == 2
    assert "not an RLlib checkpoint" in capsys.readouterr().err
    not_a_directory = tmp_path / "file"
    not_a_directory.write_text("")
    checkpoint = str(committed_checkpoint)
    assert cli.main(["evaluate", checkpoint, "--out", str(not_a_directory / "out")]) == 2
    assert "--out" in capsys.readouterr().err  # before any episode ran
    assert cli.main(["evaluate", checkpoint, "--workers", "10000"]) == 2
    assert "CPU cores" in capsys.readouterr().err
    assert cli.main(["evaluate", str(tmp_path), "--episodes", "0"]) == 2
    assert cli.main(["evaluate", str(tmp_path), "--seed", "-1"]) == 2
    assert "--seed must be non-negative" in capsys.readouterr().err
    from tuning import run_record

    busy = tmp_path / "busy"
    with run_record.exclusive(str(busy)):  # another drs evaluate writing the same --out
        assert cli.main(["evaluate", checkpoint, "--out", str(busy), "--episodes", "1"]) == 2
    assert "being written by another drs process" in capsys.readouterr().err


def test_thesis_table_transcription_is_consistent_across_tables():
    """Tables 4.1 and 4.2 repeat rows of table 4.3; they agree except where the thesis
    itself differs (experiment 3's falling rates: 20 %/18 % in 4.1, 19 %/17 % in 4.3)."""
    import pathlib

    paper = pd.read_csv(pathlib.Path(__file__).parent.parent / "analysis" / "thesis_tables.csv")
    final = paper[paper["table"] == 4.3].set_index("exp")
    assert list(final.index) == ["baseline", "exp1", "exp2", "exp3", "exp4", "exp5", "exp6"]
    columns = [
        "lidar",
        "target_velocity",
        "penalty",
        "gait",
        "rough_success",
        "rough_falling",
        "flat_success",
        "flat_falling",
    ]
    for _, row in paper[paper["table"] != 4.3].iterrows():
        expected = final.loc[row["exp"], columns]
        differing = [c for c in columns if row[c] != expected[c]]
        assert differing == ([] if row["exp"] != "exp3" else ["rough_falling", "flat_falling"]), row["exp"]


def test_checkpoints_from_before_the_per_step_default_keep_their_reward():
    from tuning.checkpoints import checkpoint_env_config

    # results/exp6_lean was trained when q-double-dot was in rad/s^2 and its env_config does
    # not name the unit: it is evaluated under the reward it was trained with.
    trained_per_second = checkpoint_env_config(pathlib.Path("results/exp6_lean/checkpoint_000024"))
    assert trained_per_second["joint_acceleration_unit"] == "per_second"
    trained_per_step = checkpoint_env_config(pathlib.Path("results/qddot_per_step/checkpoint_000024"))
    assert trained_per_step["joint_acceleration_unit"] == "per_step"


def test_evaluations_written_before_the_finished_column_still_summarise():
    # results/exp6_lean/evaluation/episodes.csv predates the column; the previous session
    # reported 25 % / 34 % finished (rough / flat) for it.
    episodes = pd.read_csv(pathlib.Path("results/exp6_lean/evaluation/episodes.csv"))
    assert "finished" not in episodes
    summary = summarize(episodes).set_index("terrain")
    assert summary.loc["rough", "finished_rate"] == pytest.approx(0.25)
    assert summary.loc["flat", "finished_rate"] == pytest.approx(0.34)


def test_evaluation_reads_the_run_record_and_writes_what_it_evaluated(tmp_path, committed_checkpoint):
    """The experiment, training seed and env come from the run record beside a committed
    checkpoint; evaluation.yaml's paths are relative, so the results directory can move."""
    from analysis.evaluation import write

    checkpoint = committed_checkpoint
    out = tmp_path / "evaluation"
    *_, info_path = write(checkpoint, out, episodes=1, terrains=("flat",))
    info = yaml.safe_load(info_path.read_text())
    record = yaml.safe_load((checkpoint.parent / "drs_run.yaml").read_text())
    assert info["experiment"] == "exp6" and info["training_seed"] == record["seed"] == 0
    assert (out / info["run_record"]).resolve() == (checkpoint.parent / "drs_run.yaml").resolve()
    assert (out / info["checkpoint"]).resolve() == checkpoint.resolve()
    assert info["env_config"] == record["experiment"]["config"]["env_config"]


def test_a_checkpoint_is_evaluated_with_the_env_its_record_names(untrained_checkpoint, tmp_path):
    from tuning.checkpoints import checkpoint_env_config
    from tuning.run_record import RunRecord

    run_dir = tmp_path / "run"
    shutil.copytree(untrained_checkpoint, run_dir / "trial" / "checkpoint_000000")
    assert RunRecord.of_checkpoint(run_dir / "trial" / "checkpoint_000000") is None
    pickled = checkpoint_env_config(run_dir / "trial" / "checkpoint_000000")
    recorded = {**pickled, "fall_penalty": -123.0}
    record = {"name": "x_2026-01-02_03-04-05", "seed": 4, "experiment": {"config": {"env_config": recorded}}}
    (run_dir / "drs_run.yaml").write_text(yaml.safe_dump(record))
    assert checkpoint_env_config(run_dir / "trial" / "checkpoint_000000")["fall_penalty"] == -123.0
    assert (
        RunRecord.from_dict(record).experiment_name == "x"
    )  # older records: the run name without its timestamp


def test_a_damaged_checkpoint_is_one_line_for_every_command(tmp_path, capsys, committed_checkpoint):
    from analysis import cli

    damaged = tmp_path / committed_checkpoint.name
    shutil.copytree(committed_checkpoint, damaged)
    weights = damaged / "learner_group/learner/rl_module/default_policy/module_state.pkl"
    weights.write_bytes(weights.read_bytes()[:50])  # cut short, as by a kill or a broken copy
    for argv in (
        ["evaluate", str(damaged), "--episodes", "1"],
        ["render", str(damaged), "--out", str(tmp_path / "x.gif")],
        ["critic", str(damaged)],
    ):
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert (
            err.strip().endswith("a damaged checkpoint (files missing or cut short)") and err.count("\n") == 1
        )
