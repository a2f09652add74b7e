"""tuning/callbacks.py's process-wide settings: every process of a trial takes the objects
it has once built (imported modules, env, networks) out of the garbage collector's full
collections, which would walk them all every few iterations."""

import gc

from tuning import experiment, experiment_file
from tuning.runner import build_ppo_config, register_env


def test_the_algorithm_and_its_env_runners_freeze_their_startup_objects():
    register_env()
    entry = experiment_file.apply_overrides(
        experiment_file.load_file("experiments/thesis.yaml")["exp6"],
        ["num_env_runners=1", "num_envs_per_env_runner=1", "evaluation_interval=0"],
    )
    algorithm = build_ppo_config(experiment.Experiment.from_entry("exp6", entry)).build_algo()
    try:
        frozen = [gc.get_freeze_count(), *algorithm.env_runner_group.foreach_env_runner(
            lambda runner: gc.get_freeze_count(), local_env_runner=False
        )]  # fmt: skip
    finally:
        algorithm.stop()
        gc.unfreeze()  # the rest of the test session collects as usual
    assert len(frozen) == 2 and min(frozen) > 100_000, frozen
