"""A real `drs run` through Ray Tune on a tiny budget, and `drs resume` after a kill."""

import dataclasses
import datetime
import json
import math
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest
import yaml

from tuning import checkpoints
from tuning.run_record import RUN_RECORD_FILE, RunRecord

REPO = pathlib.Path(__file__).parent.parent
TINY_BUDGET = [
    "--set",
    "train_batch_size=200",
    "--set",
    "minibatch_size=100",
    "--set",
    "num_epochs=1",
    "--set",
    "num_envs_per_env_runner=1",
    "--set",
    "rollout_fragment_length=100",  # 2 env runners x 100 steps
    "--set",
    "checkpoint_config.checkpoint_frequency=1",
]
TINY = [*TINY_BUDGET, "--set", "_model_config.fcnet_hiddens=[32, 32]"]
# The learner's torch.compile costs ~20 s per trial; the first test here runs it as a user
# does (the default), the others switch it off.
NO_COMPILE = ["--set", "learner_config_dict.compile_update=false"]


def _trial_dir(run_dir: pathlib.Path) -> pathlib.Path:
    (trial,) = [p for p in run_dir.iterdir() if p.is_dir() and p.name.startswith("PPO_")]
    return trial


def _iterations(trial: pathlib.Path) -> list[int]:
    """The iterations in result.json; after a SIGKILL its last line may be cut short (drs
    resume drops it before Tune appends), and is not counted."""
    if not (trial / "result.json").is_file():  # a kill before the first result
        return []
    lines = (trial / "result.json").read_text().splitlines(keepends=True)
    return [json.loads(line)["training_iteration"] for line in lines if line.endswith("\n")]


def tiny_exp6(drs, storage: pathlib.Path | str, iterations: int, *extra: str, env: dict | None = None):
    """`drs run` of exp6 on a tiny budget (TINY), with extra command-line arguments."""
    return drs(
        "run",
        "experiments/thesis.yaml",
        "--only",
        "exp6",
        "--stop-iters",
        str(iterations),
        "--storage",
        str(storage),
        *TINY,
        *extra,
        env=env,
    )


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[pathlib.Path, str]:
    """One 2-iteration run of exp6 as a user starts it (the compiled update included), for
    the tests that read it: the run directory and what drs printed."""
    from conftest import DrsProcess

    storage = tmp_path_factory.mktemp("tiny_run")
    process = DrsProcess(
        (
            "run",
            "experiments/thesis.yaml",
            "--only",
            "exp6",
            "--stop-iters",
            "2",
            "--storage",
            str(storage),
            *TINY,
        ),
        storage / "drs.log",
    )
    status, output = process.wait(300)
    assert status == 0, output
    return storage / "exp6", output


@pytest.mark.smoke
def test_run_writes_checkpoints_tensorboard_metrics_and_run_info(tiny_run):
    run_dir, output = tiny_run
    trial = _trial_dir(run_dir)
    assert sorted(p.name for p in trial.glob("checkpoint_*")) == ["checkpoint_000000", "checkpoint_000001"]
    assert list(trial.glob("events.out.tfevents.*")), "no TensorBoard event file"
    last = json.loads((trial / "result.json").read_text().splitlines()[-1])
    assert last["training_iteration"] == 2
    runners, learner = last["env_runners"], last["learners"]["default_policy"]
    for key in (
        "episode_return_mean",
        "success_rate",
        "falling_rate",
        "mean_x_velocity",
        "distance",
        "reward/velocity",
        "reward/torque",
        "reward/joint_acceleration",
        "reward/fall",
    ):
        assert key in runners, key
    for key in (
        "entropy",
        "mean_kl_loss",
        "policy_loss",
        "vf_loss",
        "vf_explained_var_batch",
        "vf_clipped_fraction",
        "mean_kl_loss_last_epoch",
    ):
        assert key in learner, key
    assert last["config"]["learner_config_dict"]["vf_clip"] == "ppo2"  # thesis.yaml's default
    assert last["drs"]["learner_compiled"]  # XLA programs, the value half in its own process:
    assert last["drs"]["learner_update"] == "jax+critic-process"
    assert last["drs"]["entropy_converged_at"] == -1  # algorithm 4 evaluated, window (500) not full
    assert last["drs"]["critic_collapsed"] == 0 and last["drs"]["critic_collapsed_at"] == -1  # watched
    assert last["num_env_steps_sampled_lifetime"] >= 400
    assert 0.0 <= runners["falling_rate"] <= 1.0
    assert last["drs"]["torch_threads"] == 1  # pinned
    assert last["drs"]["learner_lr"] == 0.00005 and last["drs"]["learner_clip_param"] == 0.3
    assert last["drs"]["num_nodes"] == 1 and last["drs"]["env_runner_nodes"] == last["drs"]["algorithm_node"]
    info = yaml.safe_load((run_dir / RUN_RECORD_FILE).read_text())
    assert info["seed"] == 0 and info["packages"]["ray"] == "2.61.0"
    assert info["experiment"]["config"]["train_batch_size"] == 200  # the resolved entry
    (outcome,) = info["outcome"]["trials"].values()
    assert outcome["iterations"] == 2 and outcome["entropy_converged_at"] == -1
    assert outcome["learner_update"] == "jax+critic-process"  # the record says which learner trained it
    assert f"drs resume {run_dir}" in output
    # One progress line per iteration; no Tune tables, no warnings from RLlib's imports.
    for iteration in (1, 2):
        line = next(line for line in output.splitlines() if line.startswith(f"drs: exp6 iter {iteration}/2 "))
        for part in ("k steps", "return ", "success ", "falling ", "distance ", "vx ", " s/it"):
            assert part in line, (part, line)
    assert "precision lowered" not in output and "not within the observation space" not in output
    assert "Trial status" not in output and "Tuner.restore" not in output
    assert "Configuration for experiment" not in output and "/tmp/ray" not in output  # Tune's box, its path


def test_a_run_becomes_a_curve_and_a_committed_row(tiny_run, tmp_path, monkeypatch):
    from analysis import cli

    run_dir, _ = tiny_run
    monkeypatch.chdir(REPO)
    relative = os.path.relpath(run_dir, REPO)  # as a user types it (README): relative to the repository
    assert cli.main(["curve", relative, "--out", str(tmp_path / "curve")]) == 0
    rows = (tmp_path / "curve" / "learning_curve.csv").read_text().splitlines()
    assert rows[0].startswith("training_iteration,") and len(rows) == 3  # header + 2 iterations
    for column in (
        "vf_explained_var_batch",
        "vf_clipped_fraction",
        "entropy",  # what a restore's algorithm-4 window reads (tuning/callbacks.py)
        "entropy_converged_at",
        "reward/velocity",
    ):
        assert column in rows[0].split(","), column
    assert (tmp_path / "curve" / "learning_curve.png").stat().st_size > 10_000

    # The row as it is committed, evaluated on one episode per terrain.
    row = tmp_path / "results" / "exp6"
    assert cli.main(["publish", str(run_dir), "--out", str(row), "--episodes", "1"]) == 0
    assert sorted(p.name for p in row.iterdir()) == [
        "checkpoint_000001",
        "drs_run.yaml",
        "evaluation",
        "figures",
        "learning_curve.csv",
        "learning_curve.png",
        "rough_seed1000.mp4",
    ]
    assert sorted(p.name for p in (row / "figures").iterdir()) == [
        f"{name}.png"
        for name in ("gait", "joints_25hz", "pd_error", "test", "torques_100hz", "training", "velocity")
    ]
    evaluated = yaml.safe_load((row / "evaluation" / "evaluation.yaml").read_text())
    assert evaluated["checkpoint"] == "../checkpoint_000001" and evaluated["experiment"] == "exp6"
    assert len((row / "evaluation" / "episodes.csv").read_text().splitlines()) == 3  # header, rough, flat
    assert (row / "rough_seed1000.mp4").stat().st_size > 1000


def test_evaluation_during_training_runs_the_deterministic_policy_on_fixed_worlds_every_n_iterations(
    tmp_path, drs
):
    from analysis import cli

    short = ["--set", "evaluation_interval=2", "--set", "env_config.max_episode_steps=40"]
    status, output = tiny_exp6(drs, tmp_path, 4, *short, *NO_COMPILE).wait(300)
    assert status == 0, output
    results = [
        json.loads(line) for line in (_trial_dir(tmp_path / "exp6") / "result.json").read_text().splitlines()
    ]
    assert [r["drs"]["evaluated_at"] for r in results] == [-1, 2, 2, 4]  # the latest, carried
    first, second = results[0]["evaluation"]["env_runners"], results[1]["evaluation"]["env_runners"]
    assert math.isnan(first["success_rate"])  # before the first evaluation
    assert second["num_episodes"] == 20 and second["episode_len_mean"] <= 40  # 10 seeds x 2 terrains
    for terrain in ("rough", "flat"):
        assert 0.0 <= second[terrain]["falling_rate"] <= 1.0 and second[terrain]["distance"] > 0
    # At 4 the next evaluation: the same 20 worlds (tests/test_env.py), another policy.
    assert results[3]["evaluation"]["env_runners"]["num_episodes"] == 20
    assert results[1]["drs"]["hyperparameters"]["lr"] == 0.00005  # every result logs them
    assert results[1]["drs"]["hyperparameters"]["num_epochs"] == 1
    line = next(line for line in output.splitlines() if line.startswith("drs: exp6 iter 2/4 "))
    assert "evaluation success " in line and "(rough/flat)" in line
    assert "evaluation" not in next(
        line for line in output.splitlines() if line.startswith("drs: exp6 iter 3/4 ")
    )
    assert cli.main(["curve", str(tmp_path / "exp6"), "--out", str(tmp_path / "curve")]) == 0
    curve = pd.read_csv(tmp_path / "curve" / "learning_curve.csv", index_col="training_iteration")
    assert curve["evaluation_success_rate_rough"].notna().tolist() == [False, True, False, True]


def test_resume_rejects_a_directory_that_is_not_a_run(tmp_path, capsys):
    from analysis import cli

    assert cli.main(["resume", str(tmp_path)]) == 2
    assert "not a Tune run directory" in capsys.readouterr().err


def test_side_by_side_runs_train_their_own_entries_at_once_and_sigterm_checkpoints_each(tmp_path, drs):
    # SIGTERM to the drs process alone, as `kill <pid>` sends it, started with SIGINT
    # ignored as `nohup drs run ... &` in a script starts it: drs turns it into a Ctrl-C
    # and passes that on once to each run (a terminal's Ctrl-C reaches them only through it).
    rarely = ["--set", "checkpoint_config.checkpoint_frequency=1000"]
    names = ("exp5", "exp6")
    only = [argument for name in names for argument in ("--only", name)]
    process = drs(
        "run", "experiments/thesis.yaml", *only, "--stop-iters", "300", "--storage", str(tmp_path),
        "--max-concurrent", "2", *TINY, *rarely, *NO_COMPILE, sigint_ignored=True,
    )  # fmt: skip
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and process.running():
        results = [list((tmp_path / name).glob("PPO_*/result.json")) for name in names]
        if all(found and _iterations(found[0].parent) for found in results):
            break
        time.sleep(0.1)
    assert process.running(), "the runs ended before they could be interrupted"
    process.send_signal(signal.SIGTERM)
    status, output = process.wait(180)
    assert status == 143, output
    assert "2 runs, 2 at a time" in output
    spans = {}
    for name, penalty in zip(names, ("static", "drs")):
        trial = _trial_dir(tmp_path / name)
        results = [json.loads(line) for line in (trial / "result.json").read_text().splitlines()]
        assert results[-1]["config"]["env_config"]["penalty"] == penalty  # its own entry
        (checkpoint,) = trial.glob("checkpoint_*")  # the one Ctrl-C made
        assert checkpoints.training_iteration(checkpoint) == _iterations(trial)[-1] < 300
        assert f"drs: {name}: interrupted; continue with: drs resume" in output
        assert (tmp_path / f"{name}.log").is_file()
        info = yaml.safe_load((tmp_path / name / RUN_RECORD_FILE).read_text())  # written before Tune starts
        started = datetime.datetime.fromisoformat(info["started"]).timestamp()
        spans[name] = (started, results[-1]["timestamp"])
    (start_a, end_a), (start_b, end_b) = spans.values()
    assert start_a < end_b and start_b < end_a, spans  # the two runs were going at the same time


def test_side_by_side_runs_start_as_others_end_and_drs_exits_with_the_worst(tmp_path, monkeypatch, capsys):
    from analysis import cli
    from tuning import side_by_side

    real_popen = side_by_side.subprocess.Popen
    started: list[tuple[str, list[str], int]] = []  # name, command, runs going beside it at its start
    children: list[subprocess.Popen] = []
    statuses = {"baseline": 1, "exp5": 2, "exp6": 1}  # the worst is neither the first nor the last
    seconds = {"baseline": 0.5, "exp5": 3, "exp6": 4}  # exp6 takes baseline's place, exp5 ends first

    def a_run_that_ends(command, **kwargs):
        """Each run prints its summary line after its seconds and exits with its status."""
        name = command[command.index("--only") + 1]
        started.append((name, command, sum(child.poll() is None for child in children)))
        script = f"import time; time.sleep({seconds[name]}); print('drs: {name}: 2 iterations')"
        script += f"; exit({statuses[name]})"
        children.append(real_popen([sys.executable, "-c", script], **kwargs))
        return children[-1]

    monkeypatch.setattr(side_by_side.subprocess, "Popen", a_run_that_ends)
    args = cli.build_parser().parse_args(
        ["run", "experiments/thesis.yaml", "--storage", str(tmp_path), "--stop-iters", "2", "--set", "seed=3"]
    )
    jobs = {name: ["--only", name, "--storage", str(tmp_path)] for name in statuses}
    assert side_by_side.run_side_by_side(args, jobs, 2) == 2
    assert [(name, beside) for name, _, beside in started] == [("baseline", 0), ("exp5", 1), ("exp6", 1)]
    output = capsys.readouterr().out
    for name, command, _ in started:
        assert command[-6:] == ["--only", name, "--storage", str(tmp_path), "--max-concurrent", "1"]
        for option in (["--stop-iters", "2"], ["--set", "seed=3"], ["--storage", str(tmp_path)]):
            assert any(command[i : i + 2] == option for i in range(len(command))), (option, command)
        assert f"drs: {name}: started, output in {tmp_path / name}.log" in output
        assert f"drs: {name}: 2 iterations" in output  # its own last line, from its log


def test_seeds_run_each_experiment_once_per_seed_each_in_its_own_storage(tmp_path, monkeypatch, capsys):
    from ray.rllib.algorithms.ppo import PPOConfig  # noqa: F401  (Ray subclasses Popen as it loads)

    from analysis import cli
    from tuning import side_by_side

    real_popen = side_by_side.subprocess.Popen
    commands: list[list[str]] = []

    def a_run(command, **kwargs):
        commands.append(command)
        return real_popen([sys.executable, "-c", "print('drs: done')"], **kwargs)

    monkeypatch.setattr(side_by_side.subprocess, "Popen", a_run)
    argv = ["run", "experiments/thesis.yaml", "--only", "exp2", "--only", "exp4", "--seeds", "1", "2"]
    assert cli.main([*argv, "--storage", str(tmp_path), "--stop-iters", "2"]) == 0
    runs = {
        (command[command.index("--only") + 1], command[command.index("--storage") + 1]): command
        for command in commands
    }
    assert set(runs) == {
        (name, str(tmp_path / f"seed{seed}")) for name in ("exp2", "exp4") for seed in (1, 2)
    }
    for (_, storage), command in runs.items():
        assert ["--set", f"seed={storage[-1]}"] == command[command.index("seed=" + storage[-1]) - 1 :][:2]
    output = capsys.readouterr().out
    assert "drs: 4 runs, 2 at a time" in output
    assert (tmp_path / "exp2_seed1.log").is_file()


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--seeds", "0", "1", "0"], "--seeds names a seed twice"),
        (["--seeds", "-1"], "--seeds must be non-negative"),
        (["--seeds", "1", "--set", "seed=2"], "--seeds and --set seed="),
        (["--seeds", "1", "--restore", "results/exp6/checkpoint_000099"], "--seeds starts new runs"),
    ],
)
def test_bad_seeds_are_one_line_and_exit_2(arguments, message, capsys):
    from analysis import cli

    assert cli.main(["run", "experiments/thesis.yaml", "--only", "exp2", *arguments]) == 2
    error = capsys.readouterr().err
    assert message in error and error.count("\n") == 1


def test_max_concurrent_must_be_positive(capsys):
    from analysis import cli

    assert cli.main(["run", "experiments/thesis.yaml", "--max-concurrent", "0"]) == 2
    assert "--max-concurrent must be positive" in capsys.readouterr().err


def test_a_run_continues_from_a_committed_checkpoint_and_resumes_after_publish_replaced_it(
    tmp_path, drs, committed_checkpoint
):
    """The workflow across sessions: `--restore` the committed row, Ctrl-C at the session's
    end, `publish --checkpoint-only` over that row (which removes the checkpoint the run came
    from), then `drs resume` in the next session."""
    from analysis import cli

    committed = tmp_path / "results" / "exp6"  # what a session commits: checkpoint, curve, record
    origin = committed / committed_checkpoint.name
    shutil.copytree(committed_checkpoint, origin)
    for name in ("learning_curve.csv", RUN_RECORD_FILE):
        shutil.copy(committed_checkpoint.parent / name, committed)
    reached = checkpoints.training_iteration(committed_checkpoint)
    stop = reached + 20  # iterations, 0.2-1 s each: still going when the interrupt comes
    process = drs(
        "run", "experiments/thesis.yaml", "--only", "exp6", "--stop-iters", str(stop),
        "--storage", str(tmp_path), "--restore", str(origin), *TINY_BUDGET, *NO_COMPILE,
        "--set", "entropy_convergence.window=3",
    )  # fmt: skip
    run_dir = tmp_path / "exp6"
    _wait_for("PPO_*/checkpoint_000001", run_dir, process)
    process.send_signal(signal.SIGINT)  # the end of the next session
    status, output = process.wait(120)
    assert status == 130, output
    results = [json.loads(line) for line in (_trial_dir(run_dir) / "result.json").read_text().splitlines()]
    iterations = [r["training_iteration"] for r in results]
    assert iterations == list(range(reached + 1, reached + 1 + len(iterations)))  # continues after it
    assert results[0]["num_env_steps_sampled_lifetime"] >= reached * 4000  # counters carried on
    assert math.isfinite(results[0]["drs"]["entropy_slope"])  # window from learning_curve.csv
    info = yaml.safe_load((run_dir / RUN_RECORD_FILE).read_text())
    assert info["experiment"]["config"]["learner_config_dict"]["restore_from"] == str(origin)  # recorded

    assert cli.main(["publish", str(run_dir), "--out", str(committed), "--checkpoint-only"]) == 0
    assert not origin.exists()  # replaced by the run's own newest checkpoint
    status, output = drs("resume", str(run_dir)).wait(300)
    assert status == 0, output  # Tune restores the trial's own checkpoint; the origin is not read
    assert _iterations(_trial_dir(run_dir))[len(iterations) :] == list(range(iterations[-1] + 1, stop + 1))


def test_restore_needs_one_experiment_and_a_checkpoint(tmp_path, capsys):
    from analysis import cli

    assert cli.main(["run", "experiments/thesis.yaml", "--restore", str(tmp_path)]) == 2
    assert "continues one experiment" in capsys.readouterr().err
    assert cli.main(["run", "experiments/thesis.yaml", "--only", "exp6", "--restore", str(tmp_path)]) == 2
    assert "not an RLlib checkpoint" in capsys.readouterr().err
    committed = "results/exp6_lean/checkpoint_000024"  # a [256, 256] tanh policy of QuadrupedWalker-v0
    narrow = ["--set", "_model_config.fcnet_hiddens=[32, 32]"]
    assert (
        cli.main(["run", "experiments/thesis.yaml", "--only", "exp6", "--restore", committed, *narrow]) == 2
    )
    assert "its network has fcnet_hiddens [256, 256], exp6 builds [32, 32]" in capsys.readouterr().err
    other_env = ["--set", "env=CartPole-v1", "--set", "env_config={}"]
    assert (
        cli.main(["run", "experiments/thesis.yaml", "--only", "exp6", "--restore", committed, *other_env])
        == 2
    )
    assert "a checkpoint of 'QuadrupedWalker-v0'" in capsys.readouterr().err


def test_a_trial_the_machine_can_never_host_is_refused_not_left_pending(tmp_path, drs):
    status, output = tiny_exp6(drs, tmp_path, 1, "--set", "num_cpus_per_env_runner=64").wait(120)
    assert status == 2, output
    assert "a trial needs 129 CPU, the Ray cluster has" in output


def test_a_run_that_diverges_fails_once_at_that_iteration_and_keeps_no_nan_checkpoint(tmp_path, drs):
    status, output = tiny_exp6(
        drs, tmp_path, 5, "--set", "lr=1e30", "--set", "max_failures=2", *NO_COMPILE
    ).wait(300)
    assert status == 1, output  # not 0: the run did not train
    failed = [line for line in output.splitlines() if "trial failed:" in line]
    assert len(failed) == 1 and (
        "iteration 1: non-finite losses" in failed[0] or "NaN or infinite" in failed[0]
    )
    assert "fix what the line above names" in output and "drs resume" not in output.split("trial failed")[-1]
    trial = _trial_dir(tmp_path / "exp6")
    # Not retried although max_failures allows 2 retries: the same seed and weights would
    # fail again at the same iteration (tuning/retries.py).
    assert (trial / "error.txt").read_text().count("Failure #") == 1
    assert not list(trial.glob("checkpoint_*"))  # nothing NaN was saved


def test_a_training_failure_ends_the_trial_where_a_lost_process_is_retried():
    from types import SimpleNamespace

    from ray.exceptions import RayActorError, RayTaskError
    from ray.tune.execution.tune_controller import TuneController
    from ray.tune.experiment import Trial

    from tuning.callbacks import TrainingFailure
    from tuning.retries import dont_retry_training_failures

    dont_retry_training_failures()
    dont_retry_training_failures()  # once is enough: not wrapped twice

    def handled(error: Exception) -> list[str]:
        """What Tune's failure handling does with a trial allowed 2 retries."""
        trial = Trial("PPO", stub=True, max_failures=2)
        # Tune's count of the failure, without the error file (which needs a Ray session).
        trial.handle_error = lambda error: setattr(trial.run_metadata, "num_failures", trial.num_failures + 1)
        trial.set_status(Trial.RUNNING)
        done: list[str] = []
        controller = SimpleNamespace(
            _iteration=0,
            _trials=[trial],
            _callbacks=SimpleNamespace(on_trial_recover=lambda **_: None, on_trial_error=lambda **_: None),
            _try_recover=lambda trial, exc: done.append("retried"),
            _schedule_trial_stop=lambda trial, exception: done.append("ended"),
            _scheduler_alg=SimpleNamespace(on_trial_error=lambda *_: None),
            _search_alg=SimpleNamespace(on_trial_complete=lambda *_, **__: None),
        )
        TuneController._process_trial_failure(controller, trial, error)
        assert trial.max_failures == 2  # as its experiment state keeps it
        return done

    assert handled(RayTaskError("train", "", TrainingFailure("iteration 3: non-finite losses"))) == ["ended"]
    assert handled(RayActorError()) == ["retried"]  # its process or node was lost
    assert handled(RayTaskError("train", "", ConnectionError("storage"))) == ["retried"]


def test_what_is_not_training_is_named():
    from tuning.callbacks import training_failure

    healthy = {
        "env_runners": {"num_env_steps_sampled": 4000},
        "fault_tolerance": {"num_healthy_workers": 2},
        "learners": {"default_policy": {"total_loss": 1.5, "vf_loss": 2.0, "policy_loss": -0.1}},
    }
    assert training_failure(healthy, 0, 2) is None
    dead = {**healthy, "fault_tolerance": {"num_healthy_workers": 0}}
    assert "all 2 env runners died" in training_failure(dead, 0, 2)
    assert "no env steps" in training_failure({**healthy, "env_runners": {"num_env_steps_sampled": 0}}, 0, 2)
    nan_loss = {**healthy, "learners": {"default_policy": {"total_loss": float("nan"), "vf_loss": 1.0}}}
    assert "total_loss=nan" in training_failure(nan_loss, 0, 2)
    assert "7 network weights" in training_failure(healthy, 7, 2)


def test_a_run_directory_has_one_writer(tmp_path):
    from tuning import run_record

    second = run_record.exclusive(str(tmp_path / "run"))
    with run_record.exclusive(str(tmp_path / "run")), pytest.raises(run_record.RunInUse, match="another drs"):
        second.__enter__()
    with run_record.exclusive(str(tmp_path / "run")):  # free again once the holder is done
        pass


def test_two_runs_of_one_name_started_together_get_a_directory_each(tmp_path):
    import contextlib

    from tuning.runner import claim_run_name

    with contextlib.ExitStack() as first, contextlib.ExitStack() as second:
        names = {claim_run_name(str(tmp_path), "exp6", first), claim_run_name(str(tmp_path), "exp6", second)}
    assert len(names) == 2 and "exp6" in names


# Room for seven stops: a session resumed for the last one (Ctrl-C after a checkpoint) must not
# reach the stop before the test, polling on a loaded machine, sends it (with 12 it once did).
STOPPED_RUN_ITERATIONS = 16
EVERY_OTHER_ITERATION = ["--set", "checkpoint_config.checkpoint_frequency=2"]
SHUTDOWN_SECONDS = 30  # Ray's processes after a drs that stopped (ray.shutdown)
RAY_EXIT_SECONDS = 120  # ... and after a killed one: its raylet's agents see it within about a minute
# How the run below is stopped, in this order, each time in the session the stop before
# left to `drs resume`: a signal to drs alone or to its whole process group, at a point of
# that session. SIGKILL of drs is the OOM killer's or `kill -9 PID`; SIGTERM or SIGKILL of
# the group is how systemd, SLURM and `kill -- -PGID` stop a job; SIGINT is Ctrl-C.
STOPS = (
    (signal.SIGKILL, "drs", "first iteration"),
    (signal.SIGKILL, "group", "first iteration"),
    (signal.SIGTERM, "group", "first iteration"),
    (signal.SIGKILL, "drs", "between checkpoints"),
    (signal.SIGKILL, "group", "after a checkpoint"),
    (signal.SIGTERM, "group", "after a checkpoint"),
    (signal.SIGINT, "drs", "after a checkpoint"),
)


def _newest_complete_iteration(run_dir: pathlib.Path) -> int:
    """The iteration a resume of a one-trial run continues after: its newest complete
    checkpoint's, 0 if none (or no trial directory yet)."""
    newest = [checkpoints.newest_complete(trial)[0] for trial in run_dir.glob("PPO_*")]
    return max((checkpoints.training_iteration(path) for path in newest if path), default=0)


def _checkpoint_names(run_dir: pathlib.Path, complete: bool = False) -> set[str]:
    """The checkpoints of a one-trial run (only the complete ones: `complete`)."""
    found = run_dir.glob("PPO_*/checkpoint_[0-9]*")
    return {path.name for path in found if not complete or checkpoints.is_complete(path)}


def _reported(run_dir: pathlib.Path) -> list[int]:
    """The iterations in a one-trial run's result.json (none before its trial directory)."""
    return [iteration for trial in run_dir.glob("PPO_*") for iteration in _iterations(trial)]


def _wait_until(condition, process, timeout: float = 240) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.running() and not condition():
        time.sleep(0.05)
    assert process.running(), "the run ended before it could be stopped"


def _wait_for(path_glob: str, directory: pathlib.Path, process, timeout: float = 240) -> None:
    _wait_until(lambda: bool(list(directory.glob(path_glob))), process, timeout)


def _wait_for_point(point: str, run_dir: pathlib.Path, process) -> None:
    """Until the session is at `point`: its trial's first iteration running (Ray names the
    trial's process by its task), just after its first checkpoint (Tune's state may not name
    it yet), or between two (an odd iteration reported after a checkpoint of this session:
    the next iteration, running, is lost and redone)."""
    if point == "first iteration":
        _wait_until(lambda: any(c.startswith("ray::PPO.train") for c in process.session_commands()), process)
        return
    saved = _checkpoint_names(run_dir)

    def new_checkpoint() -> bool:
        return bool(_checkpoint_names(run_dir, complete=True) - saved)

    if point == "after a checkpoint":
        _wait_until(new_checkpoint, process)
    else:
        _wait_until(lambda: new_checkpoint() and _reported(run_dir)[-1] % 2, process)


def _wait_until_gone(stopped: list, timeout: float) -> None:
    """Until no process is left in the sessions of the stopped drs processes."""
    deadline = time.monotonic() + timeout
    while any(process.session_processes() for process in stopped) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not [p.session_processes() for p in stopped if p.session_processes()], "Ray outlived drs"


def test_a_run_stopped_seven_ways_resumes_in_place_each_time_and_has_every_iteration_once(
    tmp_path, drs, capsys, monkeypatch
):
    """Each of STOPS, then `drs resume`: it continues in the run's own directory from the
    newest complete checkpoint (after SIGTERM or Ctrl-C: of the iteration it came in), and
    the last resume runs to the stop; nothing reported before that checkpoint is lost, and
    `drs curve` has every iteration once."""
    from ray import tune  # noqa: F401 - imported before the run starts: the refusal below costs only the lock

    from analysis import cli
    from tuning import resume

    stop, run_dir = STOPPED_RUN_ITERATIONS, tmp_path / "exp6"
    # Algorithm 4 over 3 iterations: its slope is defined from the 3rd iteration on, also
    # right after a resume, because the window is rebuilt from the trial's history.
    window = ["--set", "entropy_convergence.window=3"]
    process = tiny_exp6(drs, tmp_path, stop, *NO_COMPILE, *EVERY_OTHER_ITERATION, *window)
    stopped, ends, starts = [], [0], [1]  # result.json's length at each stop; each session's first iteration
    cut, damaged, every_damaged = False, [], []  # a half line the stop left; the checkpoint it damaged
    before_resume: set[str] = set()  # the checkpoints there were when the session started
    for signal_number, target, point in STOPS:
        case = f"{signal.Signals(signal_number).name} of {target}, {point}"
        _wait_for_point(point, run_dir, process)
        session_checkpoints = _checkpoint_names(run_dir)
        if signal_number == signal.SIGINT:  # one writer per run directory, refused at once
            monkeypatch.setattr(
                resume, "init_ray", lambda *_: pytest.fail("drs resume started Ray before the lock")
            )
            assert cli.main(["resume", str(run_dir)]) == 2
            assert "is being written by another drs process (pid" in capsys.readouterr().err
            assert process.running()
        if target == "group":
            process.signal_group(signal_number)
        else:
            process.send_signal(signal_number)
        status, printed = process.wait(120)
        stopped.append(process)
        if len(stopped) > 1:  # what the resume said before this stop
            assert "new API stack" not in printed and "Restoring the run" not in printed, case  # drs says it
            assert ("dropped a line cut short" in printed) == cut, case
            assert all(f"{path}: incomplete or damaged" in printed for path in damaged), case
            made = sorted(_checkpoint_names(run_dir) - before_resume)
            assert not (made and before_resume) or made[0] > max(before_resume), case  # past every old one
        reached = _reported(run_dir)
        if signal_number == signal.SIGKILL:
            if point == "first iteration":
                assert _checkpoint_names(run_dir) == session_checkpoints, f"{case}: stopped too late"
            # Written through: result.json has every iteration the session printed (but
            # perhaps the last, if the kill fell between the progress line and the copy).
            reported = sum(line.startswith("drs: exp6 iter ") for line in printed.splitlines())
            assert len(reached) - ends[-1] >= reported - 1, (case, reached, reported)
        else:
            # Not 0: `drs run ... && drs evaluate ...` must not go on; not Ray's abort (134),
            # not 1 after a dead GCS: Ray's processes have a group of their own.
            assert status == (143 if signal_number == signal.SIGTERM else 130), (case, printed)
            assert "stopping after each running trial's current iteration, with a checkpoint" in printed, case
            assert f"continue with: drs resume {run_dir}" in printed and "Tuner.restore" not in printed, case
            assert "Failed to connect to GCS" not in printed, case
            # The iteration it came in was checkpointed: nothing to redo (at 1, an odd
            # iteration, the checkpoint is the stop's own, not a periodic one).
            assert _newest_complete_iteration(run_dir) == reached[-1], (case, reached)
            assert point != "first iteration" or reached[-1] == 1, (case, reached)
            _wait_until_gone([process], SHUTDOWN_SECONDS)  # ray.shutdown's
        ends.append(len(reached))
        damaged = []
        if signal_number == signal.SIGKILL and point == "after a checkpoint":
            # The newest checkpoint damaged, as a kill during its write leaves it.
            newest, _ = checkpoints.newest_complete(_trial_dir(run_dir))
            state = newest / "learner_group" / "learner" / "state.pkl"
            state.write_bytes(state.read_bytes()[:100])
            damaged = [newest]
            every_damaged.append(newest)
        starts.append(_newest_complete_iteration(run_dir) + 1)
        written = b"".join(path.read_bytes() for path in run_dir.glob("PPO_*/result.json"))
        cut = bool(written) and not written.endswith(b"\n")
        before_resume = _checkpoint_names(run_dir)
        process = drs("resume", str(run_dir))
    status, output = process.wait(300)
    assert status == 0, output  # a killed process's lock died with it
    assert ("dropped a line cut short" in output) == cut
    assert "continuing from it in a new run" not in output  # in place: Tune continues the trial

    # In place, each session from the newest complete checkpoint on: nothing lost.
    assert not [path for path in tmp_path.iterdir() if path.name.startswith("exp6_")]
    left_as_they_were = [path.is_dir() and not checkpoints.is_complete(path) for path in every_damaged]
    assert left_as_they_were and all(left_as_they_were)
    trial = _trial_dir(run_dir)
    iterations = _iterations(trial)
    ends.append(len(iterations))
    for first, begin, end in zip(starts, ends, ends[1:]):
        assert iterations[begin:end] == list(range(first, first + end - begin)), (starts, ends, iterations)
    assert iterations[-1] == stop
    results = [json.loads(line) for line in (trial / "result.json").read_text().splitlines()]
    for first, begin, end in zip(starts, ends, ends[1:]):
        if first >= 3 and end > begin:  # a session that reported
            assert math.isfinite(results[begin]["drs"]["entropy_slope"]), (first, begin)
    assert cli.main(["curve", str(run_dir), "--out", str(tmp_path / "curve")]) == 0
    curve = pd.read_csv(tmp_path / "curve" / "learning_curve.csv")
    assert curve["training_iteration"].tolist() == list(range(1, stop + 1))  # each iteration once
    # progress.csv under one header, though a restored session's first result has more
    # columns (the lr its restore applied): each row's values are result.json's.
    progress = pd.read_csv(trial / "progress.csv")
    assert progress["training_iteration"].tolist() == iterations
    for column, key in (
        ("num_env_steps_sampled_lifetime", None),
        ("env_runners/episode_return_mean", "env_runners"),
    ):
        expected = [r[column] if key is None else r[key][column.split("/")[1]] for r in results]
        assert progress[column].tolist() == pytest.approx(expected, nan_ok=True)
    assert progress["drs/lr_applied"].notna().sum() == sum(first > 1 for first in starts)
    # Which session trained what: a session that stopped, not killed, says how far it got.
    sessions = yaml.safe_load((run_dir / RUN_RECORD_FILE).read_text())["sessions"]
    assert len(sessions) == len(STOPS) + 1 and sessions[-1]["iterations_reached"] == stop
    for session, (signal_number, _, _), end in zip(sessions, STOPS, ends[1:]):
        if signal_number != signal.SIGKILL:
            assert session["iterations_reached"] == iterations[end - 1], (session, iterations)
    assert sessions[-1]["command"][-2:] == ["resume", str(run_dir)]
    # After a SIGKILL Ray's processes go too, of drs alone as of the group: the GCS and
    # raylet at once (fate sharing), their agents when they see it (checked last: the
    # resumes ran meanwhile).
    _wait_until_gone(stopped, RAY_EXIT_SECONDS)


def _tune_state(run_dir: pathlib.Path, known: int | None) -> pathlib.Path:
    """Tune's experiment state for one trial, PPO_trial, whose newest checkpoint it knows
    is checkpoint_00000<known> (None: no checkpoint yet); written as Tune writes it."""
    from ray.train import Checkpoint, CheckpointConfig
    from ray.train._internal.session import _TrainingResult
    from ray.train._internal.storage import StorageContext
    from ray.tune import PlacementGroupFactory
    from ray.tune.experiment import Trial

    storage = StorageContext(str(run_dir.parent), run_dir.name, trial_dir_name="PPO_trial")
    trial = Trial(
        "PPO",
        stub=True,
        storage=storage,
        checkpoint_config=CheckpointConfig(num_to_keep=5),
        placement_group_factory=PlacementGroupFactory([{"CPU": 1}]),
    )
    trial.create_placement_group_factory()
    trial.stub = False  # as Tune's own trials are
    if known is not None:
        checkpoint = Checkpoint(f"{storage.trial_fs_path}/checkpoint_00000{known}")
        trial.run_metadata.checkpoint_manager.register_checkpoint(_TrainingResult(checkpoint, {}))
        trial.storage.current_checkpoint_index = known
    path = run_dir / "experiment_state-2026-12-18_10-00-00.json"
    path.write_text(
        json.dumps({"trial_data": [list(trial.get_json_state())], "runner_data": {}, "stats": {}})
    )
    return path


def _what_tune_resumes_from(state: pathlib.Path) -> tuple[str | None, int, int]:
    """The checkpoint a trial restored from `state` starts from, the index its next
    checkpoint gets, and how many checkpoints it keeps track of."""
    from ray.tune.experiment import Trial

    ((trial_json, metadata_json),) = json.loads(state.read_text())["trial_data"]
    trial = Trial.from_json_state(trial_json, stub=True)
    trial.restore_run_metadata(metadata_json)
    assert not json.loads(trial_json)["stub"]
    checkpoint = trial.checkpoint.path.rsplit("/", 1)[-1] if trial.checkpoint else None
    kept = len(trial.run_metadata.checkpoint_manager.best_checkpoint_results)
    return checkpoint, trial.storage.current_checkpoint_index + 1, kept


def test_resume_sets_tunes_state_to_the_newest_complete_checkpoint(tmp_path, capsys, committed_checkpoint):
    from tuning.resume import _state_at_newest_checkpoints

    run_dir = tmp_path / "exp6"
    trial = run_dir / "PPO_trial"
    for index in (3, 4, 5):
        shutil.copytree(committed_checkpoint, trial / f"checkpoint_00000{index}")
    iteration = checkpoints.training_iteration(trial / "checkpoint_000005")
    (trial / "result.json").write_text(json.dumps({"training_iteration": iteration, "marker": 1}) + "\n")
    record = RunRecord.from_dict({"name": "exp6", "experiment": {"config": {}}})

    state = _tune_state(run_dir, 5)
    unchanged = state.read_text()
    _state_at_newest_checkpoints(run_dir, record)
    assert state.read_text() == unchanged  # up to date: Tune's own resume
    state = _tune_state(run_dir, 3)  # its state lagged behind the kill
    _state_at_newest_checkpoints(run_dir, record)
    assert _what_tune_resumes_from(state) == ("checkpoint_000005", 6, 3)
    assert "names checkpoint_000003, the newest complete one is checkpoint_000005" in capsys.readouterr().out
    state = _tune_state(run_dir, None)  # killed before it recorded its first checkpoint
    _state_at_newest_checkpoints(run_dir, record)
    assert _what_tune_resumes_from(state) == ("checkpoint_000005", 6, 3)
    (trial / "checkpoint_000005" / "algorithm_state.pkl").write_bytes(b"\x80\x04cut")  # the kill cut it
    state = _tune_state(run_dir, 5)
    _state_at_newest_checkpoints(run_dir, record)
    assert _what_tune_resumes_from(state) == ("checkpoint_000004", 6, 2)  # not into the damaged one
    assert "checkpoint_000005: incomplete or damaged" in capsys.readouterr().out
    population = dataclasses.replace(record, entry={"config": {}, "scheduler": {"type": "pbt"}})
    state = _tune_state(run_dir, 3)
    unchanged = state.read_text()
    _state_at_newest_checkpoints(run_dir, population)  # PBT moves checkpoints between trials
    assert state.read_text() == unchanged


def test_a_run_an_older_resume_continued_as_a_new_run_is_followed_there(tmp_path, capsys):
    from tuning.resume import _continuation

    original, fork, other = (str(tmp_path / name) for name in ("exp6", "exp6_2026-12-17_10-00-00", "exp6_b"))
    RunRecord.from_dict({"name": "exp6", "experiment": {"config": {}}}).write(original)
    restore = {"learner_config_dict": {"restore_from": f"{original}/PPO_trial/checkpoint_000004"}}
    # `drs run --restore` of the original's checkpoint: a run of its own, not a continuation.
    RunRecord.from_dict(
        {"name": "exp6_b", "command": ["drs", "run", "x.yaml"], "experiment": {"config": restore}}
    ).write(other)
    assert _continuation(original) == original
    # What `drs resume` did before it continued in place: a new run from the newest checkpoint.
    RunRecord.from_dict(
        {
            "name": "exp6_2026-12-17_10-00-00",
            "command": ["drs", "resume", original],
            "experiment": {"config": restore},
        }
    ).write(fork)
    assert _continuation(original) == fork
    assert RunRecord.read(original).continued_in == fork  # recorded in the original
    assert f"{original} was continued in {fork} by an earlier drs resume" in capsys.readouterr().out
    shutil.rmtree(other)
    assert _continuation(original) == fork  # from the record
    assert _continuation(fork) == fork


def test_resume_drops_a_result_line_a_kill_cut_short(tmp_path, capsys):
    from tuning.resume import _drop_cut_lines

    trial = tmp_path / "PPO_trial"
    trial.mkdir()
    (trial / "result.json").write_text('{"training_iteration": 1}\n{"training_iteration": 2}\n{"train')
    (trial / "progress.csv").write_text("a,b\n1,2\n")
    _drop_cut_lines(tmp_path)
    assert (trial / "result.json").read_text() == '{"training_iteration": 1}\n{"training_iteration": 2}\n'
    assert (trial / "progress.csv").read_text() == "a,b\n1,2\n"  # whole: untouched
    assert "result.json: dropped a line cut short" in capsys.readouterr().out
