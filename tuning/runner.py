"""Run validated experiment entries through Ray Tune with RLlib PPO, and resume them."""

import datetime
import os
import pathlib
import platform
import socket
import subprocess
import sys
import warnings
from importlib import metadata
from typing import Any

import yaml

# One torch/OpenMP thread per process unless the user says otherwise: on 2 cores the
# learner and the env runners oversubscribe the CPU and an iteration grows from 20 s to
# minutes. Set before torch is imported anywhere in this process; Ray's workers inherit
# the variables (and get them through the runtime env on a cluster).
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
for _variable in THREAD_VARIABLES:
    os.environ.setdefault(_variable, "1")

from envs import ENV_ID, QuadrupedWalker  # noqa: E402
from tuning.callbacks import ENTROPY_CONVERGENCE_KEY, ThesisMetrics  # noqa: E402
from tuning.experiment import ConfigError  # noqa: E402
from tuning.stoppers import EntropyConvergedStopper, ResultLimitStopper  # noqa: E402

RUN_INFO_FILE = "drs_run.yaml"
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


def register_env() -> None:
    from ray.tune.registry import register_env as tune_register_env

    tune_register_env(ENV_ID, lambda env_config: QuadrupedWalker(**env_config))


def build_ppo_config(entry: dict[str, Any]):
    """The PPOConfig an entry describes (RLlib config-dict names, new API stack)."""
    from ray.rllib.algorithms.ppo import PPOConfig

    config = dict(entry.get("config", {}))
    env_config = config.pop("env_config", {})
    ppo = (
        PPOConfig()
        .environment(entry.get("env", ENV_ID), env_config=env_config)
        .update_from_dict(config)
        .callbacks(ThesisMetrics)
        .learners(learner_config_dict={ENTROPY_CONVERGENCE_KEY: entry.get("entropy_convergence", {})})
    )
    if entry.get("learner", "lean") == "lean":
        from tuning.learner import VF_CLIP_KEY, LeanPPOTorchLearner

        ppo = ppo.learners(
            learner_class=LeanPPOTorchLearner,
            learner_config_dict={VF_CLIP_KEY: entry.get("vf_clip", "ray")},
        )
    if entry.get("model_init", "torch") == "normc":
        from ray.rllib.core.rl_module.rl_module import RLModuleSpec

        from tuning.model import NormcPPOCatalog

        ppo = ppo.rl_module(rl_module_spec=RLModuleSpec(catalog_class=NormcPPOCatalog))
    return ppo


def build_stopper(stop: dict[str, Any]):
    """Limits on the reported values, not on the number of results a trial has sent (as
    Tune's MaximumIterationStopper counts): a restored or PBT-exploited trial continues at
    its checkpoint's iteration, and Tune rebuilds stoppers from scratch on restore."""
    from ray.tune.stopper import CombinedStopper

    stoppers = []
    for key in ("training_iteration", "num_env_steps_sampled_lifetime", "time_total_s"):
        if key in stop:
            stoppers.append(ResultLimitStopper(key, stop[key]))
    if stop.get("entropy_converged"):
        stoppers.append(EntropyConvergedStopper())
    if not stoppers:
        raise ConfigError("stop: give at least training_iteration, so that the run ends")
    return stoppers[0] if len(stoppers) == 1 else CombinedStopper(*stoppers)


def init_ray(address: str | None = None, num_cpus: int | None = None) -> None:
    """Connect to the Ray cluster at `address` (or $RAY_ADDRESS, which ray.init reads when
    `address` is None), or start a local one with `num_cpus`."""
    import ray

    if ray.is_initialized():
        return
    runtime_env = {"env_vars": {v: os.environ[v] for v in THREAD_VARIABLES}}
    target = address or os.environ.get("RAY_ADDRESS") or None
    connecting = target is not None
    if connecting:
        check_reachable(target)
    try:
        ray.init(
            address=address,
            num_cpus=None if connecting else num_cpus,
            runtime_env=runtime_env,
            include_dashboard=None if connecting else False,
            log_to_driver=False,
        )
    except ConnectionError as error:
        raise ConfigError(f"cannot reach the Ray cluster at {target}: {error}") from None


def check_resources(name: str, config: Any) -> None:
    """Refuse a trial that asks for more of a resource than the whole Ray cluster (this
    machine, or the cluster at --address) has: Tune would leave it pending forever."""
    import ray
    from ray.rllib.algorithms.ppo import PPO

    available = ray.cluster_resources()
    for resource, amount in PPO.default_resource_request(config).required_resources.items():
        if amount > available.get(resource, 0):
            raise ConfigError(
                f"experiment {name!r}: a trial needs {amount:g} {resource}, the Ray cluster has "
                f"{available.get(resource, 0):g} (num_env_runners x num_cpus_per_env_runner + 1 learner)"
            )


def check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast on a host:port nobody listens on (ray.init retries for minutes)."""
    if address in ("auto", "local") or "://" in address or ":" not in address:
        return
    host, _, port = address.rpartition(":")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except (OSError, ValueError) as error:
        raise ConfigError(f"cannot reach the Ray cluster at {address}: {error}") from None


def storage_location(storage: str | pathlib.Path) -> str:
    """Where Tune writes: a URI Tune accepts (s3://, gs://, file://, ...) as given, or a
    local (possibly shared) directory as an absolute path."""
    storage = str(storage)
    return storage if "://" in storage else str(pathlib.Path(storage).resolve())


def _filesystem(location: str):
    """The pyarrow filesystem and path of a storage location (Tune's own abstraction)."""
    import pyarrow.fs

    try:
        return pyarrow.fs.FileSystem.from_uri(location)
    except (pyarrow.ArrowInvalid, pyarrow.ArrowNotImplementedError) as error:
        raise ConfigError(f"--storage {location}: {error}") from None


def unique_run_name(storage: str, name: str) -> str:
    """`name`, or `name_<timestamp>` if a run of that name is already in storage."""
    import pyarrow.fs

    filesystem, path = _filesystem(storage)
    if filesystem.get_file_info(f"{path}/{name}").type == pyarrow.fs.FileType.NotFound:
        return name
    return f"{name}_{datetime.datetime.now():%Y-%m-%d_%H-%M-%S}"


def write_run_info(run_dir: str, info: dict[str, Any]) -> None:
    filesystem, path = _filesystem(run_dir)
    filesystem.create_dir(path, recursive=True)
    with filesystem.open_output_stream(f"{path}/{RUN_INFO_FILE}") as stream:
        stream.write(yaml.safe_dump(info, sort_keys=False).encode())


def record_outcome(run_dir: str, results: Any) -> None:
    """Add each trial's outcome to the run record: iterations reached, the first iteration
    at which algorithm 4 fired (-1: never), the last checkpoint. Rewritten after a resume."""
    filesystem, path = _filesystem(run_dir)
    with filesystem.open_input_stream(f"{path}/{RUN_INFO_FILE}") as stream:
        info = yaml.safe_load(stream.read().decode())
    trials = {}
    for result in results:
        metrics = result.metrics or {}
        trials[pathlib.PurePosixPath(result.path).name] = {
            "iterations": metrics.get("training_iteration", 0),
            "entropy_converged_at": metrics.get("drs", {}).get("entropy_converged_at"),
            "checkpoint": result.checkpoint.path if result.checkpoint else None,
        }
    info["outcome"] = {"recorded": datetime.datetime.now().isoformat(timespec="seconds"), "trials": trials}
    write_run_info(run_dir, info)


def run_info(entry: dict[str, Any], name: str) -> dict[str, Any]:
    """What a repeat of this run needs: the resolved entry, seed, versions, commit."""
    versions = {}
    for package in RECORDED_PACKAGES:
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=pathlib.Path(__file__).parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {
        "name": name,
        "started": datetime.datetime.now().isoformat(timespec="seconds"),
        "command": sys.argv,
        "seed": entry.get("config", {}).get("seed"),
        "git_commit": commit,
        "python": platform.python_version(),
        "host": platform.node(),
        "packages": versions,
        "threads": {v: os.environ.get(v) for v in THREAD_VARIABLES},
        "experiment": entry,
    }


def run_experiment(
    name: str,
    entry: dict[str, Any],
    storage: str | pathlib.Path,
    address: str | None = None,
    verbose: bool = False,
) -> tuple[Any, str]:
    """Run one validated entry on the local machine or the cluster at `address`; returns
    Tune's ResultGrid and the run directory (a path or URI). Prints one progress line per
    iteration (tuning/progress.py); `verbose` brings back Tune's tables."""
    from ray import tune

    from tuning.progress import ProgressLines

    storage = storage_location(storage)
    run_name = unique_run_name(storage, name)
    param_space, scheduler, num_samples = build_ppo_config(entry), None, entry.get("num_samples", 1)
    if "scheduler" in entry:
        from tuning.pbt import build_scheduler

        scheduler = build_scheduler(entry["scheduler"])
        # PBT samples each trial's start from hyperparam_mutations for keys not in the config.
        param_space = param_space.to_dict()
        for key in entry["scheduler"]["hyperparam_mutations"]:
            param_space.pop(key, None)
        # One trial per seed, seed, seed + 1, ...: a population that samples the same
        # episodes would learn in lockstep. num_samples stays the population size.
        base_seed = param_space.get("seed") or 0
        param_space["seed"] = tune.grid_search([base_seed + i for i in range(num_samples)])
        num_samples = 1
    checkpoints = entry.get("checkpoint_config", {})
    init_ray(address)
    check_resources(name, build_ppo_config(entry))
    import_rllib_algorithms()
    register_env()
    tuner = tune.Tuner(
        entry.get("run", "PPO"),
        param_space=param_space,
        tune_config=tune.TuneConfig(
            num_samples=num_samples,
            scheduler=scheduler,
            max_concurrent_trials=entry.get("max_concurrent_trials"),
            reuse_actors=False,  # RLlib's Algorithm has no reset_config
        ),
        run_config=tune.RunConfig(
            name=run_name,
            storage_path=storage,
            stop=build_stopper(entry.get("stop", {})),
            checkpoint_config=tune.CheckpointConfig(**checkpoints),
            failure_config=tune.FailureConfig(max_failures=entry.get("max_failures", 0)),
            callbacks=[ProgressLines(name, entry.get("stop", {}).get("training_iteration"))],
            verbose=1 if verbose else 0,
        ),
    )
    run_dir = f"{storage.rstrip('/')}/{run_name}"
    write_run_info(run_dir, run_info(entry, run_name))
    print(f"drs: running {name!r} in {run_dir}  (resume with: drs resume {run_dir})", flush=True)
    print(f"drs: follow it with: tensorboard --logdir {run_dir}", flush=True)
    results = tuner.fit()
    record_outcome(run_dir, results)
    return results, run_dir


def resume(run_dir: str | pathlib.Path, address: str | None = None):
    """Continue an interrupted run (a path or URI) from its last checkpoint."""
    from ray import tune

    run_dir = storage_location(run_dir)
    if "://" not in run_dir and not pathlib.Path(run_dir).is_dir():
        raise ConfigError(f"{run_dir}: no such run directory")
    if not tune.Tuner.can_restore(run_dir):
        raise ConfigError(f"{run_dir}: not a Tune run directory (no experiment state to resume)")
    init_ray(address)
    import_rllib_algorithms()
    register_env()
    print(f"drs: resuming {run_dir}", flush=True)
    tuner = tune.Tuner.restore(run_dir, trainable="PPO", resume_unfinished=True, resume_errored=True)
    results = tuner.fit()
    if filesystem_has_run_info(run_dir):
        record_outcome(run_dir, results)
    return results


def filesystem_has_run_info(run_dir: str) -> bool:
    import pyarrow.fs

    filesystem, path = _filesystem(run_dir)
    return filesystem.get_file_info(f"{path}/{RUN_INFO_FILE}").type != pyarrow.fs.FileType.NotFound
