"""Run validated experiment entries through Ray Tune with RLlib PPO (tuning/resume.py resumes them)."""

import contextlib
import datetime
import logging
import os
import pathlib
import platform
import sys
import warnings
from importlib import metadata
from typing import Any

# First: importing tuning.cluster sets the thread variables, before RLlib loads torch.
from tuning.cluster import THREAD_VARIABLES, check_resources, init_ray

# isort: split
from envs import ENV_ID, QuadrupedWalker
from tuning import run_record
from tuning.callbacks import ENTROPY_CONVERGENCE_KEY, ThesisMetrics
from tuning.errors import ConfigError
from tuning.experiment import STOP_LIMITS, Experiment
from tuning.stoppers import CriticCollapsedStopper, EntropyConvergedStopper, ResultLimitStopper

# Evaluation during training (config.evaluation_interval > 0): the deterministic policy on
# every one of these terrain seeds, rough and flat. Disjoint from the test protocol's seeds
# (1000-1099, analysis/evaluation.py) and from the held-out check's (7300-7399).
TRAINING_EVALUATION_SEEDS = tuple(range(5000, 5010))
TRAINING_EVALUATION_TERRAINS = ("rough", "flat")

RECORDED_PACKAGES = ("ray", "torch", "gymnasium", "pymunk", "numpy", "drs-quadruped")


# What RLlib's DreamerV3 module warns when it is imported: at import it builds a debug
# CartPole (float64 Box bounds, float64 observations) with gym.make, so gymnasium's
# checks warn 4 times. Tune imports every RLlib algorithm when it resolves "PPO", so these
# warnings appeared at the start of every drs run although they are not about this env.
DREAMERV3_IMPORT_WARNINGS = (
    r".*(Box (low|high)'s precision lowered by casting to float32"
    r"|The obs returned by the `reset\(\)` method "
    r"(was expecting numpy array dtype|is not within the observation space)).*"
)


def import_rllib_algorithms() -> None:
    """Import what Tune's "PPO" lookup imports (all of RLlib's algorithms), with exactly the
    DreamerV3 import warnings above silenced."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=DREAMERV3_IMPORT_WARNINGS, category=UserWarning)
        import ray.rllib.algorithms.dreamerv3.utils.debugging  # noqa: F401


# Lines Ray logs that a drs command says its own way, or that are not about the run, by
# logger: Tune's "Resume experiment with: Tuner.restore(path=..., trainable=...)" after an
# interruption (drs prints `drs resume <run dir>`), Tune's "Restoring the run from ..."
# (drs prints "drs: resuming <run dir>"), and RLlib's notice that PPO runs on the new API
# stack (it is the default; `drs run` swallows it in its own validation, `drs resume` has none).
QUIET_LINES = {
    "ray.tune.tune": "Resume experiment with: Tuner.restore",
    "ray.tune.execution.tune_controller": "Restoring the run from the latest experiment state file",
    "ray.rllib.algorithms.algorithm_config": "on the new API stack! This is the new default behavior",
}


class _Without(logging.Filter):
    """Drops the log records whose message contains `text`."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.text = text

    def filter(self, record: logging.LogRecord) -> bool:
        return self.text not in record.getMessage()


def quiet_tune(verbose: bool) -> None:
    """Without --verbose, drs's progress lines only: Tune's output engine prints its
    configuration box and a TensorBoard path into /tmp/ray even at verbosity 0, so the
    older reporter (silent at 0) is used; and QUIET_LINES go."""
    if verbose:
        return
    os.environ["RAY_AIR_NEW_OUTPUT"] = "0"
    for name, text in QUIET_LINES.items():
        logger = logging.getLogger(name)
        if not any(isinstance(f, _Without) and f.text == text for f in logger.filters):
            logger.addFilter(_Without(text))


def register_env() -> None:
    from ray.tune.registry import register_env as tune_register_env

    tune_register_env(ENV_ID, lambda env_config: QuadrupedWalker(**env_config))


def build_ppo_config(experiment: Experiment):
    """The PPOConfig an experiment describes (RLlib config-dict names, new API stack)."""
    from ray.rllib.algorithms.ppo import PPOConfig

    config = {key: value for key, value in experiment.config.items() if key != "env_config"}
    ppo = (
        PPOConfig()
        .environment(experiment.env, env_config=experiment.env_config)
        .update_from_dict(config)
        .callbacks(ThesisMetrics)
        .learners(learner_config_dict={ENTROPY_CONVERGENCE_KEY: experiment.entropy_convergence})
    )
    if experiment.learner == "lean":
        from tuning.learner import VF_CLIP_KEY, LeanPPOTorchLearner

        ppo = ppo.learners(
            learner_class=LeanPPOTorchLearner,
            learner_config_dict={VF_CLIP_KEY: experiment.vf_clip},
        )
    if experiment.sampler == "lean":
        from tuning.sampler import LeanEnvRunner

        ppo = ppo.env_runners(env_runner_cls=LeanEnvRunner)
    if experiment.config.get("evaluation_interval"):
        ppo = _evaluation_during_training(ppo, experiment)
    if experiment.model_init == "normc":
        from ray.rllib.core.rl_module.rl_module import RLModuleSpec

        from tuning.model import NormcPPOCatalog

        ppo = ppo.rl_module(rl_module_spec=RLModuleSpec(catalog_class=NormcPPOCatalog))
    return ppo


def _evaluation_during_training(ppo: Any, experiment: Experiment) -> Any:
    """Every evaluation_interval iterations, one deterministic episode per terrain seed and
    terrain (the env's episode schedule) on a local evaluation env runner, one env: the
    same 20 worlds each time. Logged as evaluation/env_runners/..., with success_rate,
    falling_rate and distance also per terrain (evaluation/env_runners/rough/...)."""
    episodes = len(TRAINING_EVALUATION_SEEDS) * len(TRAINING_EVALUATION_TERRAINS)
    schedule = {
        "episode_seeds": TRAINING_EVALUATION_SEEDS,
        "episode_terrains": TRAINING_EVALUATION_TERRAINS,
    }
    return ppo.evaluation(
        evaluation_duration=episodes,
        evaluation_duration_unit="episodes",
        evaluation_num_env_runners=0,
        evaluation_config={
            "explore": False,
            "num_envs_per_env_runner": 1,
            "metrics_num_episodes_for_smoothing": episodes,
            "env_config": {**experiment.env_config, **schedule},
        },
    )


def build_stopper(stop: dict[str, Any]):
    """Limits on the reported values, not on the number of results a trial has sent (as
    Tune's MaximumIterationStopper counts): a restored or PBT-exploited trial continues at
    its checkpoint's iteration, and Tune rebuilds stoppers from scratch on restore."""
    from ray.tune.stopper import CombinedStopper

    stoppers = []
    for key in STOP_LIMITS:
        if key in stop:
            stoppers.append(ResultLimitStopper(key, stop[key]))
    if stop.get("entropy_converged"):
        stoppers.append(EntropyConvergedStopper())
    if stop.get("critic_collapsed"):
        stoppers.append(CriticCollapsedStopper())
    return stoppers[0] if len(stoppers) == 1 else CombinedStopper(*stoppers)


def storage_location(storage: str | pathlib.Path) -> str:
    """Where Tune writes: a URI Tune accepts (s3://, gs://, file://, ...) as given, or a
    local (possibly shared) directory as an absolute path."""
    storage = str(storage)
    return storage if "://" in storage else str(pathlib.Path(storage).resolve())


def unique_run_name(storage: str, name: str) -> str:
    """`name`, or `name_<timestamp>` if a run of that name is already in storage."""
    import pyarrow.fs

    filesystem, path = run_record.filesystem(storage, "--storage")
    if filesystem.get_file_info(f"{path}/{name}").type == pyarrow.fs.FileType.NotFound:
        return name
    return f"{name}_{datetime.datetime.now():%Y-%m-%d_%H-%M-%S}"


def claim_run_name(storage: str, name: str, held: contextlib.ExitStack) -> str:
    """A run directory that this process alone writes until `held` closes: `name`, or
    `name_<timestamp>` when that is taken (also by a second drs run started at the same
    moment, which loses the race for the lock)."""
    for attempt in range(3):
        run_name = unique_run_name(storage, name)
        if attempt == 2:
            run_name += f"_{os.getpid()}"
        try:
            held.enter_context(run_record.exclusive(f"{storage.rstrip('/')}/{run_name}"))
            return run_name
        except run_record.RunInUse:
            continue
    raise ConfigError(f"no free run directory for {name!r} in {storage}")


def run_info(experiment: Experiment, run_name: str) -> dict[str, Any]:
    """What a repeat of this run needs: the experiment's name and resolved entry, seed,
    versions, commit; `run_name` is its directory's name (the name, made unique)."""
    versions = {}
    for package in RECORDED_PACKAGES:
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    commit = run_record.git_commit()
    return {
        "name": run_name,
        "experiment_name": experiment.name,
        "started": datetime.datetime.now().isoformat(timespec="seconds"),
        "command": sys.argv,
        "seed": experiment.seed,
        "git_commit": commit,
        "python": platform.python_version(),
        "host": platform.node(),
        "packages": versions,
        "threads": {v: os.environ.get(v) for v in THREAD_VARIABLES},
        "experiment": experiment.entry(),
    }


def build_search(experiment: Experiment) -> tuple[Any, Any, int]:
    """What Tune is given: the param space, the scheduler (None but for PBT) and num_samples.
    A PBT population is one grid over seeds seed, seed + 1, ...: a population that samples
    the same episodes would learn in lockstep; num_samples stays its size."""
    param_space = build_ppo_config(experiment)
    if experiment.scheduler is None:
        return param_space, None, experiment.num_samples
    from tuning.pbt_block import REPLAY

    if experiment.scheduler.get("type") == REPLAY:
        from tuning.pbt_replay import ScheduleReplay

        return param_space, ScheduleReplay(experiment.scheduler["policy_file"]), 1
    from ray import tune

    from tuning.pbt import build_scheduler

    # PBT samples each member's start from hyperparam_mutations for keys not in the
    # config; start_from_base keeps the base's values as every member's start.
    param_space = param_space.to_dict()
    if not experiment.scheduler.get("start_from_base"):
        for key in experiment.scheduler["hyperparam_mutations"]:
            param_space.pop(key, None)
    base_seed = param_space.get("seed") or 0
    param_space["seed"] = tune.grid_search([base_seed + i for i in range(experiment.num_samples)])
    return param_space, build_scheduler(experiment.scheduler), 1


def run_experiment(
    experiment: Experiment,
    storage: str | pathlib.Path,
    address: str | None = None,
    verbose: bool = False,
) -> tuple[Any, str]:
    """Run one experiment on the local machine or the cluster at `address`; returns
    Tune's ResultGrid and the run directory (a path or URI). Prints one progress line per
    iteration (tuning/progress.py); `verbose` brings back Tune's tables."""
    from ray import tune

    from tuning.interrupt import CheckpointOnInterrupt, checkpoint_on_interrupt
    from tuning.loggers import result_loggers
    from tuning.progress import ProgressLines
    from tuning.retries import dont_retry_training_failures

    storage = storage_location(storage)
    with contextlib.ExitStack() as held:
        run_name = claim_run_name(storage, experiment.name, held)
        run_dir = f"{storage.rstrip('/')}/{run_name}"
        param_space, scheduler, num_samples = build_search(experiment)
        init_ray(address)
        check_resources(experiment.name, build_ppo_config(experiment))
        import_rllib_algorithms()
        register_env()
        tuner = tune.Tuner(
            experiment.run,
            param_space=param_space,
            tune_config=tune.TuneConfig(
                num_samples=num_samples,
                scheduler=scheduler,
                max_concurrent_trials=experiment.max_concurrent_trials,
                reuse_actors=False,  # RLlib's Algorithm has no reset_config
            ),
            run_config=tune.RunConfig(
                name=run_name,
                storage_path=storage,
                stop=build_stopper(experiment.stop),
                checkpoint_config=tune.CheckpointConfig(**experiment.checkpoint_config),
                failure_config=tune.FailureConfig(max_failures=experiment.max_failures),
                callbacks=[
                    ProgressLines(experiment.name, experiment.stop.get("training_iteration")),
                    *result_loggers(),
                    CheckpointOnInterrupt(),
                ],
                verbose=1 if verbose else 0,
            ),
        )
        quiet_tune(verbose)
        dont_retry_training_failures()
        info = run_info(experiment, run_name)
        run_record.RunRecord.from_dict(info).write(run_dir)
        run_record.start_session(run_dir, info["started"], info["command"])
        resume_hint = f"(resume with: drs resume {run_dir})"
        print(f"drs: running {experiment.name!r} in {run_dir}  {resume_hint}", flush=True)
        print(f"drs: follow it with: tensorboard --logdir {run_dir}", flush=True)
        with checkpoint_on_interrupt():
            results = tuner.fit()
        run_record.record_outcome(run_dir, results, info["started"], info["command"])
        return results, run_dir
