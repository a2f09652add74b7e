"""The experiment schema (tuning/experiment.py): every entry of experiments/thesis.yaml
validates and builds the appendix-A PPO config; what a bad entry gets."""

import pathlib
import re

import pytest
import yaml

from tuning import experiment, experiment_file
from tuning.entropy import NOT_CONVERGED
from tuning.learner import LeanPPOTorchLearner
from tuning.runner import build_ppo_config, build_stopper

ROOT = pathlib.Path(__file__).parent.parent
THESIS = ROOT / "experiments" / "thesis.yaml"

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


# Rows beyond the thesis's tables: exp6 with hyperparameters the PBT sweep found (issue 30).
BEYOND_THE_THESIS = ["pbt_best", "pbt_refine_best", "pbt_refine_replay"]


def test_the_file_holds_the_baseline_experiments_1_to_6_and_then_the_pbt_row():
    assert list(experiment_file.load_file(THESIS)) == list(TABLE_4_3) + BEYOND_THE_THESIS


@pytest.mark.parametrize("name", list(TABLE_4_3))
def test_every_experiment_builds_exactly_the_appendix_a_config(name):
    config = build_ppo_config(experiment.Experiment.from_entry(name, experiment_file.load_file(THESIS)[name]))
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
    entries = experiment_file.load_file(THESIS)
    reference = {k: v for k, v in entries["exp6"].items() if k != "config"}
    reference_config = {k: v for k, v in entries["exp6"]["config"].items() if k != "env_config"}
    for name in TABLE_4_3:
        entry = entries[name]
        assert {k: v for k, v in entry.items() if k != "config"} == reference
        assert {k: v for k, v in entry["config"].items() if k != "env_config"} == reference_config


@pytest.mark.parametrize("row, sweep", [("pbt_best", "pbt"), ("pbt_refine_best", "pbt_refine")])
def test_a_pbt_row_is_exp6_with_exactly_its_sweeps_best_config(row, sweep):
    entries = experiment_file.load_file(THESIS)
    exp6, entry = entries["exp6"], entries[row]
    best = yaml.safe_load((ROOT / "results" / sweep / "pbt_best_config.yaml").read_text())
    outside_config = {k: v for k, v in exp6.items() if k != "config"}
    assert {k: v for k, v in entry.items() if k != "config"} == outside_config
    assert entry["config"] == {**exp6["config"], **best}
    sweep_entry = experiment_file.load_file(ROOT / "experiments" / f"{sweep}.yaml")[sweep]
    assert set(best) == set(sweep_entry["scheduler"]["hyperparam_mutations"])  # what the sweep moved


def test_the_replay_row_is_exp6_with_the_refinement_members_schedule_from_appendix_a():
    from tuning.pbt_block import read_schedule

    entries = experiment_file.load_file(THESIS)
    exp6, replay = entries["exp6"], entries["pbt_refine_replay"]
    assert replay["config"] == exp6["config"]
    assert {k: v for k, v in replay.items() if k not in ("config", "scheduler")} == {
        k: v for k, v in exp6.items() if k != "config"
    }
    start, changes = read_schedule(ROOT / replay["scheduler"]["policy_file"])
    assert start == {key: exp6["config"][key] for key in start}  # the member started from appendix A
    final = yaml.safe_load((ROOT / "results" / "pbt_refine" / "pbt_best_config.yaml").read_text())
    assert changes[-1][1] == final  # and ended with the values pbt_refine_best trains with


def test_stop_block_builds_max_iterations_and_opt_in_entropy_convergence():
    stopper = build_stopper({"training_iteration": 3})
    converged = {"drs": {"entropy_converged_at": 1}}
    assert [stopper("t", {**converged, "training_iteration": i}) for i in (1, 2, 3)] == [False, False, True]
    opted_in = build_stopper({"training_iteration": 3, "entropy_converged": True})
    assert opted_in("t", {**converged, "training_iteration": 1})
    assert not opted_in("t", {"drs": {"entropy_converged_at": NOT_CONVERGED}, "training_iteration": 1})


def test_thesis_runs_end_at_n_train_not_at_algorithm_4():
    entry = experiment_file.load_file(THESIS)["exp6"]
    assert entry["stop"] == {"training_iteration": 1000}
    assert entry["entropy_convergence"] == {"window": 500, "threshold": 0.025}
    config = build_ppo_config(experiment.Experiment.from_entry("exp6", entry))
    assert config.learner_config_dict["entropy_convergence"] == {"window": 500, "threshold": 0.025}


def test_the_old_stop_entropy_convergence_key_says_where_it_went():
    entry = experiment_file.load_file(THESIS)["exp6"]
    entry["stop"]["entropy_convergence"] = {"window": 500, "threshold": 0.025}
    with pytest.raises(experiment.ConfigError, match=r"stop.entropy_converged: true"):
        experiment.validate("exp6", entry)


@pytest.mark.parametrize(
    ("convergence", "message"), [({"window": 1}, "at least 2"), ({"threshold": 0}, "(0, 1)")]
)
def test_bad_entropy_convergence_parameters_are_rejected(convergence, message):
    entry = experiment_file.load_file(THESIS)["exp6"]
    entry["entropy_convergence"] = convergence
    with pytest.raises(experiment.ConfigError, match=re.escape(message)):
        experiment.validate("exp6", entry)


def test_an_experiment_has_every_default_once_and_round_trips_through_its_entry():
    entry = experiment_file.load_file(THESIS)["exp6"]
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
    loaded = experiment.Experiment.from_entry("exp6", experiment_file.load_file(THESIS)["exp6"])
    restoring = loaded.restoring("/some/checkpoint_000004")
    assert restoring.config["learner_config_dict"][experiment.RESTORE_KEY] == "/some/checkpoint_000004"
    assert experiment.RESTORE_KEY not in loaded.config.get("learner_config_dict", {})
    assert (
        build_ppo_config(restoring).learner_config_dict[experiment.RESTORE_KEY] == "/some/checkpoint_000004"
    )


@pytest.mark.parametrize("value", [3, ["a"], None])
def test_a_description_is_text(value):
    entry = {**experiment_file.load_file(THESIS)["exp6"], "description": value}
    with pytest.raises(experiment.ConfigError, match="description: expected str"):
        experiment.Experiment.from_entry("exp6", entry)


@pytest.mark.parametrize("stop", [{}, {"entropy_converged": False}, {"critic_collapsed": False}])
def test_an_entry_without_a_stop_that_ends_the_run_is_refused(stop):
    entry = {**experiment_file.load_file(THESIS)["exp6"], "stop": stop}
    with pytest.raises(experiment.ConfigError, match="stop: give at least training_iteration"):
        experiment.validate("exp6", entry)
