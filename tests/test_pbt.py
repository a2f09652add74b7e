"""The PBT sweep of section 4.4: the experiment file, a real tiny sweep with exploits whose
learner really uses the perturbed lr and clip_param, the report, and resuming a sweep."""

import json
import pathlib
import shutil
import signal
import tarfile
import time
import types

import pandas as pd
import pytest
import yaml

from analysis import cli
from analysis.pbt_report import first_result_after, mutated_keys, read_exploits, read_trials, trial_index
from tuning import experiment, experiment_file
from tuning.pbt import KeepInsideSpaces, build_scheduler
from tuning.runner import build_search
from tuning.synchronous_pbt import SynchronousPBT

REPO = pathlib.Path(__file__).parent.parent
PBT = REPO / "experiments" / "pbt.yaml"
PBT_REFINE = REPO / "experiments" / "pbt_refine.yaml"
REQUIRED_MUTATIONS = {
    "lr",
    "lambda",
    "clip_param",
    "entropy_coeff",
    "vf_loss_coeff",
    "kl_target",
    "num_epochs",
    "minibatch_size",
}
TINY_SWEEP = [
    "--set",
    "num_samples=2",
    "--set",
    "checkpoint_config.checkpoint_frequency=2",
    "--set",
    "scheduler.perturbation_interval=2",
    "--set",
    "scheduler.burn_in_period=0",
    "--set",
    "scheduler.quantile_fraction=0.5",
    "--set",
    "train_batch_size=200",
    "--set",
    "num_envs_per_env_runner=1",
    "--set",
    "_model_config.fcnet_hiddens=[32, 32]",
    "--set",
    "scheduler.hyperparam_mutations.num_epochs={choice: [1, 2]}",
    "--set",
    "scheduler.hyperparam_mutations.minibatch_size={choice: [50, 100]}",
    "--set",
    "learner_config_dict.compile_update=false",  # ~20 s per trial (tests/test_learner.py)
    "--set",  # the file's metric, the evaluation during training, on short episodes
    "evaluation_interval=2",
    "--set",
    "env_config.max_episode_steps=30",
    "--set",  # tiny critics may explain nothing yet: every member may be a donor
    "scheduler.donor_min_explained_variance=-1.0e9",
]


def test_pbt_file_is_the_drs_task_unscaled_and_fits_two_cores():
    entry = experiment_file.load_file(PBT)["pbt"]
    experiment.validate("pbt", entry)
    env_config = entry["config"]["env_config"]
    assert (
        env_config["penalty"] == "drs" and env_config["lidar"] == "new" and env_config["velocity_dims"] == "x"
    )
    assert "reward_scale" not in env_config  # unscaled: docs/fidelity.md, "The PBT sweep runs unscaled"
    assert set(entry["scheduler"]["hyperparam_mutations"]) >= REQUIRED_MUTATIONS
    config = entry["config"]
    cpus_per_trial = config["num_env_runners"] * config["num_cpus_per_env_runner"] + 1
    assert 2 // cpus_per_trial == 2  # two members train at a time on 2 cores
    # The whole population exists at once: Tune's max_concurrent_trials would create only
    # that many members until one finished, and PBT would compare within those alone.
    assert "max_concurrent_trials" not in entry
    scheduler = build_scheduler(entry["scheduler"])
    assert scheduler._perturbation_interval == 20 and scheduler._quantile_fraction == 0.25
    # It selects on the evaluation during training, which runs at every perturbation point.
    assert entry["scheduler"]["metric"] == "evaluation/env_runners/episode_return_mean"
    assert entry["scheduler"]["perturbation_interval"] % config["evaluation_interval"] == 0
    assert entry["stop"]["training_iteration"] == 1000
    assert (
        entry["scheduler"]["perturbation_interval"] % entry["checkpoint_config"]["checkpoint_frequency"] == 0
    )


def _members_start(path: pathlib.Path, name: str) -> tuple[dict, list[int]]:
    """The config every PBT member starts from (before Tune fills in sampled keys), and the seeds."""
    param_space, scheduler, num_samples = build_search(
        experiment.Experiment.from_entry(name, experiment_file.load_file(path)[name])
    )
    assert isinstance(scheduler, SynchronousPBT) and num_samples == 1  # one grid over the seeds
    return param_space, param_space["seed"]["grid_search"]


def test_the_first_sweep_samples_each_members_start_the_refinement_starts_from_appendix_a():
    mutations = yaml.safe_load(PBT.read_text())["pbt"]["scheduler"]["hyperparam_mutations"]
    sampled, seeds = _members_start(PBT, "pbt")
    assert not set(mutations) & set(sampled) and seeds == [0, 1, 2, 3]
    appendix_a = experiment_file.load_file(REPO / "experiments" / "thesis.yaml")["exp6"]["config"]
    refined, seeds = _members_start(PBT_REFINE, "pbt_refine")
    assert {key: refined[key] for key in mutations} == {key: appendix_a[key] for key in mutations}
    assert seeds == [0, 1, 2, 3]
    scheduler = build_scheduler(experiment_file.load_file(PBT_REFINE)["pbt_refine"]["scheduler"])
    assert scheduler._perturbation_interval == 50 and scheduler._burn_in_period == 100


@pytest.mark.parametrize(
    "override, expected",
    [
        ("lr=2.0e-3", "config.lr = 0.002 lies outside hyperparam_mutations.lr"),
        ("num_epochs=7", "config.num_epochs = 7 lies outside hyperparam_mutations.num_epochs"),
        ("scheduler.start_from_base=1", "scheduler.start_from_base: expected bool, got 1 (int)"),
        # A donor's checkpoint of the sync point, deleted while the member copying it waited
        # for a CPU, failed that member (and the synchronous population waited for it).
        ("checkpoint_config.num_to_keep=6", "checkpoint_config.num_to_keep (6) must be at least"),
    ],
)
def test_a_refinement_whose_start_lies_outside_the_spaces_is_rejected(capsys, override, expected):
    assert cli.main(["validate", str(PBT_REFINE)]) == 0
    assert cli.main(["validate", str(PBT_REFINE), "--set", override]) == 2
    assert expected in capsys.readouterr().err


def test_perturbed_values_are_kept_inside_their_spaces():
    mutations = {
        "lambda": {"uniform": [0.9, 1.0]},
        "lr": {"loguniform": [1e-5, 1e-3]},
        "num_epochs": {"choice": [5, 10]},
        "rollout_fragment_length": {"randint": [10, 20]},
    }
    explore = KeepInsideSpaces(mutations)
    assert explore({"lambda": 1.14, "lr": 5e-6, "num_epochs": 12, "rollout_fragment_length": 24.0}) == {
        "lambda": 1.0,
        "lr": 1e-5,
        "num_epochs": 12,
        "rollout_fragment_length": 19,
    }


@pytest.mark.parametrize(
    "override, expected",
    [
        (
            "scheduler.hyperparam_mutations.lrr={uniform: [0.1, 0.2]}",
            "unknown key 'lrr' (did you mean 'lr'?)",
        ),
        ("scheduler.hyperparam_mutations.lr={normal: [0.1, 0.2]}", "expected one of {uniform"),
        ("scheduler.hyperparam_mutations.lr={loguniform: [0, 0.2]}", "need 0 < low < high"),
        ("scheduler.perturbaton_interval=5", "did you mean 'perturbation_interval'?"),
        ("scheduler.perturbation_interval=15", "must divide scheduler.perturbation_interval (15)"),
        ("scheduler.quantile_fraction=0.9", "quantile_fraction: out of range"),
        ("scheduler.mode=maximum", "mode: must be 'min' or 'max'"),
        ("max_concurrent_trials=2", "max_concurrent_trials (2) below the population (num_samples = 4)"),
        (
            "scheduler.metric=env_runners/episode_reward_mean",
            "no result reports 'env_runners/episode_reward_mean' "
            "(did you mean 'env_runners/episode_return_mean'?)",
        ),
        ("evaluation_interval=0", "reported every config.evaluation_interval iterations (never)"),
        ("evaluation_interval=15", "must be positive and divide scheduler.perturbation_interval (20)"),
        ("evaluation_interval=-1", "config.evaluation_interval must be non-negative, got -1"),
    ],
)
def test_bad_scheduler_blocks_are_rejected(capsys, override, expected):
    assert cli.main(["validate", str(PBT), "--set", override]) == 2
    assert expected in capsys.readouterr().err


class _Trial:
    def __init__(self, name: str) -> None:
        self.name = name

    def is_finished(self) -> bool:
        return False


def _population(scores_and_fits: dict[str, tuple[float, float]]) -> SynchronousPBT:
    """A scheduler whose members have these (score, explained variance) latest results."""
    scheduler = SynchronousPBT(
        metric="score", mode="max", quantile_fraction=0.25, hyperparam_mutations={"lr": [1]}
    )
    for name, (score, fit) in scores_and_fits.items():
        state = types.SimpleNamespace(
            last_score=score, last_result={"learners/default_policy/vf_explained_var_batch": fit}
        )
        scheduler._trial_state[_Trial(name)] = state
    return scheduler


def test_a_member_whose_critic_collapsed_is_never_a_donor():
    def names(trials: list) -> list[str]:
        return [trial.name for trial in trials]

    scheduler = _population({"a": (1.0, 0.8), "b": (2.0, 0.5), "c": (3.0, 0.7), "d": (4.0, 0.8)})
    lower, upper = scheduler._quantiles()
    assert (names(lower), names(upper)) == (["a"], ["d"])  # PBT's own quantiles
    # The best score with no critic: not a donor; with no other donor, nobody is replaced.
    scheduler = _population({"a": (1.0, 0.8), "b": (2.0, 0.5), "c": (3.0, 0.7), "d": (4.0, 0.0)})
    assert scheduler._quantiles() == ([], [])
    eight = {name: (float(i), 0.0 if name == "h" else 0.6) for i, name in enumerate("abcdefgh")}
    lower, upper = _population(eight)._quantiles()
    assert (names(lower), names(upper)) == (["a", "b"], ["g"])  # h, the best, is not a donor
    eight["a"] = (0.0, 0.0)  # a collapsed member can still be replaced
    assert names(_population(eight)._quantiles()[0]) == ["a", "b"]


class _Member:
    """A trial as synchronous PBT reads it."""

    def __init__(self, name: str, status: str) -> None:
        self.name = self.trial_id = name
        self.status = status

    def is_finished(self) -> bool:
        return self.status in ("ERROR", "TERMINATED")

    def should_recover(self) -> bool:
        return False  # max_failures 0, as drs runs trials


class _Controller:
    """What the scheduler asks of Tune's controller here: Tune counts a failed trial as live."""

    def __init__(self, members: list[_Member]) -> None:
        self.members = members

    def get_live_trials(self) -> list[_Member]:
        return [m for m in self.members if m.status != "TERMINATED"]

    def get_trials(self) -> list[_Member]:
        return self.members


def _synchronous_population(monkeypatch, times: dict[str, int]) -> tuple[SynchronousPBT, list, list]:
    """Members a, b, c, d at these iterations (their scores too), those at 10 PAUSED at the
    sync point, the others RUNNING; the scheduler, the members and the list its perturbation
    steps fill with the donors and the replaced."""
    scheduler = SynchronousPBT(
        metric="score",
        mode="max",
        synch=True,
        time_attr="training_iteration",
        perturbation_interval=10,
        hyperparam_mutations={"lr": [1, 2]},
        donor_min_explained_variance=-1.0,  # no critic in these results: every member may donate
    )
    members = [_Member(name, "PAUSED" if at == 10 else "RUNNING") for name, at in times.items()]
    for member, at in zip(members, times.values()):
        scheduler._trial_state[member] = types.SimpleNamespace(
            last_score=float(at),
            last_train_time=at,
            last_perturbation_time=0,
            last_result={"training_iteration": at, "score": float(at), "drs": {}},
        )
    scheduler._next_perturbation_sync = 10
    perturbed = []

    def perturb(trial, _controller, upper: list, lower: list) -> None:
        if trial in upper or trial in lower:  # a donor or replaced; the others only go on
            perturbed.append(trial.name)

    monkeypatch.setattr(scheduler, "_checkpoint_or_exploit", perturb)
    return scheduler, members, perturbed


def test_a_member_that_fails_leaves_the_synchronous_population_which_goes_on(monkeypatch):
    # d fails at iteration 5 while a, b and c wait for it at the sync point, 10: the
    # perturbation it held back runs at once, over the three, and the next sync is at 20.
    scheduler, members, perturbed = _synchronous_population(monkeypatch, {"a": 10, "b": 10, "c": 10, "d": 5})
    scheduler.on_trial_error(_Controller(members), members[3])
    assert sorted(perturbed) == ["a", "c"] and scheduler._next_perturbation_sync == 20  # not d, the worst
    # d fails while c is still on its way: nothing yet; c's arrival at 10 perturbs the
    # three without waiting for d (which Tune still lists as live, now in ERROR).
    scheduler, members, perturbed = _synchronous_population(monkeypatch, {"a": 10, "b": 10, "c": 8, "d": 5})
    controller = _Controller(members)
    scheduler.on_trial_error(controller, members[3])
    members[3].status = "ERROR"
    assert perturbed == [] and scheduler._next_perturbation_sync == 10
    scheduler._trial_state[members[2]].last_train_time = 10
    scheduler.on_trial_result(controller, members[2], {"training_iteration": 10, "score": 11.0, "drs": {}})
    assert sorted(perturbed) == ["a", "c"] and scheduler._next_perturbation_sync == 20


def _result_rows(run_dir: pathlib.Path) -> dict[str, list[dict]]:
    """Result rows by trial index ("0", "1"), in the order reported."""
    rows: dict[str, list[dict]] = {}
    for row in _result_rows_with_order(run_dir):
        rows.setdefault(row["trial"], []).append(row)
    return rows


def _result_rows_with_order(run_dir: pathlib.Path) -> list[dict]:
    rows = []
    for path in run_dir.glob("*/result.json"):
        for order, line in enumerate(path.read_text().splitlines()):
            rows.append(
                {**json.loads(line), "trial": trial_index(json.loads(line)["trial_id"]), "order": order}
            )
    return rows


def _assert_exploits_use_the_new_hyperparameters(run_dir: pathlib.Path) -> int:
    """After every exploit, the target's first update ran with the new lr and clip_param,
    read from the learner itself. Returns how many exploits restored an optimizer whose lr
    differed from the new one (where RLlib alone would have trained with the wrong lr)."""
    exploits, trials = read_exploits(run_dir), read_trials(run_dir)
    rows = {(row["trial"], row["order"]): row for row in _result_rows_with_order(run_dir)}
    keys = mutated_keys(run_dir)
    checked, corrected = 0, 0
    for number, exploit in enumerate(exploits):
        new_lr, new_clip = exploit.new_config["lr"], exploit.new_config["clip_param"]
        restart = first_result_after(trials, exploit, keys)
        if restart is None:  # synchronous PBT can exploit a paused trial again before it runs
            assert any(later.target == exploit.target for later in exploits[number + 1 :])
            continue
        learner = rows[(restart["trial"], restart["order"])]["drs"]
        assert learner["lr_applied"] == pytest.approx(new_lr)
        assert learner["learner_lr"] == pytest.approx(new_lr)
        assert learner["learner_clip_param"] == pytest.approx(new_clip)
        checked += 1
        corrected += learner["lr_in_checkpoint"] != pytest.approx(new_lr)
    assert checked >= 1
    return corrected


def test_an_interrupted_sweep_resumes_keeps_exploiting_with_the_perturbed_values_and_is_reported(
    tmp_path, drs
):
    process = drs("run", str(PBT), "--storage", str(tmp_path), "--stop-iters", "10", *TINY_SWEEP)
    run_dir = tmp_path / "pbt"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and process.running():
        printed = process.log.read_text()
        if all(f"drs: pbt[{member}] iter 4/" in printed for member in (0, 1)):  # both past the second sync
            break
        time.sleep(0.2)
    assert process.running(), "the sweep ended before it could be interrupted"
    process.send_signal(signal.SIGINT)
    status, output = process.wait(120)
    assert status == 130, output[-3000:]
    exploits_before = len(read_exploits(run_dir))
    # The next session's machine has only what was committed: the run packed, its directory
    # gone, the archive unpacked elsewhere (every checkpoint path moves with it).
    archive = tmp_path / "committed" / "run.tar.xz"
    status, output = drs("pack", str(run_dir), "--out", str(archive)).wait(120)
    assert status == 0, output
    on_disk = {path.relative_to(tmp_path).as_posix() for path in run_dir.glob("*/checkpoint_*")}
    with tarfile.open(archive) as packed:
        names = packed.getnames()
    packed_checkpoints = {"/".join(name.split("/")[:3]) for name in names if "/checkpoint_" in name}
    assert packed_checkpoints and packed_checkpoints <= on_disk
    assert len(packed_checkpoints) <= 2 and len(packed_checkpoints) < len(on_disk)  # each one's latest
    assert sum(name.endswith("/result.json") for name in names) == 2
    shutil.rmtree(run_dir)
    resumed = drs("resume", str(archive), "--storage", str(tmp_path / "next_machine"))
    run_dir = tmp_path / "next_machine" / "pbt"
    # A hang guard, not a speed check: without SynchronousPBT the restored synchronous sweep
    # left its trials PAUSED, and they never reach the stop (checked below); with it the
    # resume takes about a minute on an idle machine, several beside trainings.
    status, output = resumed.wait(420)
    assert status == 0, output[-3000:]
    rows = _result_rows(run_dir)
    last_iterations = {trial: trial_rows[-1]["training_iteration"] for trial, trial_rows in rows.items()}
    assert set(last_iterations.values()) == {10}, (last_iterations, output[-3000:])
    assert len(read_exploits(run_dir)) > exploits_before  # PBT went on perturbing after the restore
    # The donor's checkpoint carried another lr: without the fix the update would use it.
    assert _assert_exploits_use_the_new_hyperparameters(run_dir) >= 1
    seeds = {trial_rows[0]["config"]["seed"] for trial_rows in rows.values()}
    assert seeds == {0, 1}  # one seed per member of the population

    status, report_output = drs("pbt-report", str(run_dir), "--out", str(tmp_path / "report")).wait(120)
    assert status == 0, report_output
    out = tmp_path / "report"
    assert (out / "pbt_returns.png").stat().st_size > 10_000 and (out / "pbt_returns.pdf").exists()
    table = (out / "pbt_perturbations.csv").read_text().splitlines()
    assert len(table) == 1 + len(read_exploits(run_dir)) and "lr (new)" in table[0]
    fragment = yaml.safe_load((out / "pbt_best_config.yaml").read_text())
    assert set(fragment) == set(yaml.safe_load(PBT.read_text())["pbt"]["scheduler"]["hyperparam_mutations"])
    # The fragment drops into an experiment: exp6 with it validates.
    entry = experiment_file.load_file(REPO / "experiments" / "thesis.yaml")["exp6"]
    entry["config"].update(fragment)
    experiment.validate("exp6", entry)
    assert fragment["lr"] in {row["lr"] for row in read_trials(run_dir)["config"]}


def test_the_whole_population_trains_together_however_few_cpus_hold_it(tmp_path, drs):
    # 3 members, one CPU each, on this machine's CPUs (2 here): the member beyond the CPUs
    # waits its turn at each sync point instead of starting once the first ones finish.
    population = ["--set", "num_samples=3", "--set", "scheduler.quantile_fraction=0.25"]
    process = drs("run", str(PBT), "--storage", str(tmp_path), "--stop-iters", "4", *TINY_SWEEP, *population)
    status, output = process.wait(400)
    assert status == 0, output[-3000:]
    rows = _result_rows(tmp_path / "pbt")
    assert {trial: trial_rows[-1]["training_iteration"] for trial, trial_rows in rows.items()} == {
        str(index): 4 for index in range(3)
    }

    def reported(iteration: int) -> list[int]:
        return [
            row["timestamp"]
            for trial_rows in rows.values()
            for row in trial_rows
            if row["training_iteration"] == iteration
        ]

    assert max(reported(1)) < min(reported(3))  # every member began before any went past the sync at 2


SAVE_SECONDS = 3.0


def _slow_save_trainable(timeline: pathlib.Path):
    from ray import tune

    class SlowSave(tune.Trainable):
        """Trial 0 steps at once and scores 0, trial 1 takes 0.5 s a step and scores 1, and a
        save takes SAVE_SECONDS: trial 0 is still saving its pause at the sync point when
        trial 1 arrives there and PBT exploits trial 0. Events go to `timeline`."""

        def _log(self, event: str) -> None:
            with timeline.open("a") as log:
                log.write(f"{self.trial_id} {event} {self.iteration} {time.time()}\n")

        def step(self) -> dict:
            time.sleep(0.5 * self.config["index"])
            self._log("result")
            return {"score": float(self.config["index"])}

        def save_checkpoint(self, checkpoint_dir: str) -> None:
            self._log("save-start")
            time.sleep(SAVE_SECONDS)
            pathlib.Path(checkpoint_dir, "state.json").write_text(json.dumps(self.config))
            self._log("save-end")

        def load_checkpoint(self, checkpoint_dir: str) -> None:
            pass

    return SlowSave


def _first_sync_overlaps_a_save(timeline: pathlib.Path) -> bool:
    """Whether one trial reported iteration 2 while the other's first save was running."""
    events = [line.split() for line in timeline.read_text().splitlines()]
    for trial, event, iteration, start in events:
        if event != "save-start" or iteration != "2":
            continue
        end = next(
            float(t) for tr, e, _, t in events if tr == trial and e == "save-end" and float(t) > float(start)
        )
        arrivals = [float(t) for tr, e, it, t in events if tr != trial and e == "result" and it == "1"]
        if any(float(start) < arrival < end for arrival in arrivals):  # iteration was 1 before step 2
            return True
    return False


def test_a_trial_exploited_while_it_saves_still_runs_to_the_stop(tmp_path):
    """Tune terminated such a trial at its next save that was not a pause, silently (ray
    issue #57906): here at iteration 3. The interrupted-sweep test above met it about one
    run in four."""
    import ray
    from ray import tune

    timeline = tmp_path / "timeline.txt"

    ray.init(num_cpus=2, include_dashboard=False)
    try:
        scheduler = SynchronousPBT(
            time_attr="training_iteration",
            metric="score",
            mode="max",
            perturbation_interval=2,
            quantile_fraction=0.5,
            hyperparam_mutations={"lr": [0.1, 0.2]},
            synch=True,
            donor_min_explained_variance=float("-inf"),  # these trainables have no critic
        )
        results = tune.Tuner(
            _slow_save_trainable(timeline),
            param_space={"index": tune.grid_search([0, 1]), "lr": 0.1},
            tune_config=tune.TuneConfig(scheduler=scheduler, reuse_actors=False),
            run_config=tune.RunConfig(
                storage_path=str(tmp_path),
                stop={"training_iteration": 4},
                # The exploited trial restarts at 2; its checkpoint at 3 ended it.
                checkpoint_config=tune.CheckpointConfig(checkpoint_frequency=3),
                verbose=0,
            ),
        ).fit()
    finally:
        ray.shutdown()
    if not _first_sync_overlaps_a_save(timeline):
        pytest.skip("the actors started too far apart: no exploit during a save to test")
    assert scheduler._num_perturbations >= 1
    assert sorted(result.metrics["training_iteration"] for result in results) == [4, 4]


def test_pbt_report_of_a_run_that_is_not_pbt_is_one_line(tmp_path, capsys):
    import yaml

    from analysis import cli

    record = {"name": "exp6", "experiment": {"config": {}, "stop": {"training_iteration": 2}}}
    (tmp_path / "drs_run.yaml").write_text(yaml.safe_dump(record))
    assert cli.main(["pbt-report", str(tmp_path)]) == 2
    assert "not a PBT run (experiment 'exp6' has no scheduler)" in capsys.readouterr().err


def test_the_report_names_its_metric_in_words_with_the_reward_scale():
    from analysis.pbt_report import metric_words

    assert metric_words("evaluation/env_runners/episode_return_mean", 5.0) == (
        "evaluation return (deterministic), reward x 5"
    )
    assert metric_words("env_runners/episode_return_mean", 1.0).startswith("training return (stochastic")
    assert metric_words("learners/default_policy/vf_explained_var_batch", 5.0).startswith("learners/")


def test_the_score_axis_is_cut_where_the_first_iterations_would_flatten_the_second_half():
    from analysis.pbt_report import score_axis_floor

    def scores(values: list[float]) -> pd.DataFrame:
        return pd.DataFrame({"training_iteration": range(1, len(values) + 1), "metric": values})

    # The refinement sweep's shape: -9000 early, 250-330 in the second half.
    floor = score_axis_floor(scores([-9000.0, -3000.0, 100.0, 200.0, 250.0, 300.0, 330.0, 280.0]))
    assert floor == pytest.approx(250.0 - 8.0)
    assert score_axis_floor(scores([-100.0, 0.0, 100.0, 200.0, 250.0, 300.0])) is None  # it all fits


REPLAY_TINY = [  # the tiny sweep's settings that are not the scheduler's
    *("--set", "train_batch_size=200", "--set", "num_envs_per_env_runner=1"),
    *(
        "--set",
        "_model_config.fcnet_hiddens=[32, 32]",
        "--set",
        "num_epochs=1",
        "--set",
        "minibatch_size=100",
    ),
    *("--set", "learner_config_dict.compile_update=false", "--set", "num_env_runners=0"),
]


def test_a_schedule_replay_changes_only_the_moved_keys_at_the_recorded_iterations(tmp_path, drs, capsys):
    # A member's lineage as Tune writes it (target, donor, donor's and target's iteration,
    # configs before and after; the last line its latest exploit): lr and minibatch_size
    # change at iterations 2 and 3; the recorded seed (5) is the member's, not the run's.
    lineage = [
        [
            "b",
            "c",
            2,
            2,
            {"lr": 1e-4, "minibatch_size": 100, "seed": 5},
            {"lr": 2e-4, "minibatch_size": 100, "seed": 5},
        ],
        [
            "a",
            "b",
            3,
            3,
            {"lr": 2e-4, "minibatch_size": 100, "seed": 5},
            {"lr": 3e-4, "minibatch_size": 50, "seed": 6},
        ],
    ]
    policy = tmp_path / "member.txt"
    policy.write_text("".join(json.dumps(line) + "\n" for line in lineage))
    replay = ["--set", f"scheduler.policy_file={policy}", "--set", "seed=7", "--stop-iters", "4"]
    # A checkpoint every iteration: Tune's replay left a STOP that ended the run at the
    # first checkpoint after a change (the first pbt_refine_replay run, at 110).
    replay += ["--set", "checkpoint_config.checkpoint_frequency=1"]
    run = ["run", "experiments/thesis.yaml", "--only", "pbt_refine_replay", "--storage", str(tmp_path)]
    status, output = drs(*run, *REPLAY_TINY, *replay).wait(400)
    assert status == 0, output[-3000:]
    rows = [json.loads(line) for line in next(tmp_path.glob("pbt_refine_replay/PPO_*/result.json")).open()]
    schedule = {row["training_iteration"]: row["drs"]["hyperparameters"] for row in rows}
    assert sorted(schedule) == [1, 2, 3, 4]  # to the stop
    assert [schedule[i]["lr"] for i in (1, 2, 3, 4)] == [1e-4, 1e-4, 2e-4, 3e-4]
    assert [schedule[i]["minibatch_size"] for i in (1, 2, 3, 4)] == [100, 100, 100, 50]
    assert [row["drs"]["learner_lr"] for row in rows][-1] == pytest.approx(3e-4)  # the learner's own
    assert {row["config"]["seed"] for row in rows} == {7}
    assert cli.main(["validate", "experiments/thesis.yaml", "--only", "pbt_refine_replay"]) == 0
    policy.write_text("not a policy file\n")
    only = ["validate", "experiments/thesis.yaml", "--only", "pbt_refine_replay"]
    assert cli.main([*only, "--set", f"scheduler.policy_file={policy}"]) == 2
    assert "is not a Tune PBT policy file" in capsys.readouterr().err
