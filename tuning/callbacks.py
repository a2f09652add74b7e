"""RLlib callbacks: per-episode metrics of the thesis, visible in TensorBoard.

Logged by the env runners as `env_runners/<name>`, averaged over the last
`metrics_num_episodes_for_smoothing` episodes (RLlib's own window for episode_return_mean,
100 by default); by the evaluation env runner as `evaluation/env_runners/<name>`, over one
evaluation, and per terrain as `evaluation/env_runners/<terrain>/<name>`."""

import gc
import io
import json
import math
from typing import Any

from ray.rllib.callbacks.callbacks import RLlibCallback

from tuning.collapse import CriticCollapse, result_explained_variance
from tuning.entropy import EntropyConvergence, result_entropy
from tuning.experiment import RESTORE_KEY
from tuning.pbt_block import EPISODE_METRICS, PER_TERRAIN_METRICS

NOT_EVALUATED = -1  # drs/evaluated_at before the first evaluation during training
# The hyperparameters in every result as drs/hyperparameters/<key> (what PBT mutates among
# them): (result key, AlgorithmConfig attribute).
LOGGED = (
    ("lr", "lr"),
    ("gamma", "gamma"),
    ("lambda", "lambda_"),
    ("clip_param", "clip_param"),
    ("vf_clip_param", "vf_clip_param"),
    ("vf_loss_coeff", "vf_loss_coeff"),
    ("entropy_coeff", "entropy_coeff"),
    ("kl_coeff", "kl_coeff"),
    ("kl_target", "kl_target"),
    ("num_epochs", "num_epochs"),
    ("minibatch_size", "minibatch_size"),
    ("train_batch_size", "train_batch_size"),
)
ENTROPY_CONVERGENCE_KEY = "entropy_convergence"  # algorithm 4's parameters, in learner_config_dict


def _new_convergence(algorithm: Any) -> EntropyConvergence:
    return EntropyConvergence(**algorithm.config.learner_config_dict.get(ENTROPY_CONVERGENCE_KEY, {}))


def _history(algorithm: Any, up_to_iteration: int, read: Any, column: str) -> list[tuple[int, float]]:
    """(iteration, value) up to a restored iteration, `read(result)` of each result (or
    `column` of a learning_curve.csv): from the run this one continues (`drs run
    --restore`: its trial's result.json or the learning_curve.csv beside its checkpoint),
    then from this trial's own result.json, which wins where both have an iteration (a
    resumed trial may have written iterations past its checkpoint before it was
    interrupted: the last line of each iteration counts)."""
    values: dict[int, float] = {}
    origin = algorithm.config.learner_config_dict.get(RESTORE_KEY)
    if origin:
        values.update(_origin_values(origin, read, column))
    storage = getattr(algorithm, "_storage", None)
    if storage is not None:
        try:
            with storage.storage_filesystem.open_input_stream(
                f"{storage.trial_fs_path}/result.json"
            ) as stream:
                values.update(_result_values(stream.read().decode().splitlines(), read))
        except OSError:
            pass
    return sorted((i, v) for i, v in values.items() if i <= up_to_iteration)


def _origin_values(origin: str, read: Any, column: str) -> dict[int, float]:
    """The values beside the checkpoint `origin` (a path or an s3:// URI, read as RLlib
    reads the checkpoint itself): its trial's result.json, else a row's learning_curve.csv."""
    import pyarrow.fs

    filesystem, checkpoint = pyarrow.fs.FileSystem.from_uri(origin)
    directory = checkpoint.rstrip("/").rsplit("/", 1)[0]
    results = _text(filesystem, f"{directory}/result.json")
    if results is not None:
        return _result_values(results.splitlines(), read)
    curve = _text(filesystem, f"{directory}/learning_curve.csv")
    if curve is None:
        return {}
    import pandas as pd

    frame = pd.read_csv(io.StringIO(curve), index_col="training_iteration")
    return {} if column not in frame else frame[column].dropna().to_dict()


def _text(filesystem: Any, path: str) -> str | None:
    """A file's text, None where there is no such file."""
    import pyarrow.fs

    if filesystem.get_file_info(path).type != pyarrow.fs.FileType.File:
        return None
    with filesystem.open_input_stream(path) as stream:
        return stream.read().decode()


def _result_values(lines: list[str], read: Any) -> dict[int, float]:
    values: dict[int, float] = {}
    for line in lines:
        try:
            result = json.loads(line)
        except json.JSONDecodeError:  # a line cut by the interruption
            continue
        iteration, value = result.get("training_iteration"), read(result)
        if iteration is not None and value is not None:
            values[iteration] = value
    return values


def _has_own_checkpoint(algorithm: Any) -> bool:
    """Whether this trial has saved a checkpoint of its own: then it is being resumed or
    retried, Tune restores that checkpoint after setup, and the `--restore` origin is not
    needed. It may be gone by then: `drs publish` of the run replaces the row's checkpoint
    it was restored from."""
    import pyarrow.fs

    storage = getattr(algorithm, "_storage", None)
    if storage is None:
        return False
    selector = pyarrow.fs.FileSelector(storage.trial_fs_path, allow_not_found=True)
    return any(
        info.type == pyarrow.fs.FileType.Directory and info.base_name.startswith("checkpoint_")
        for info in storage.storage_filesystem.get_file_info(selector)
    )


def freeze_long_lived_objects() -> int:
    """Take the objects this process has now (the modules torch, Ray and JAX loaded, the
    env, the networks: 420-510 thousand in a trial's processes) out of the garbage
    collector's full collections, which walk every one of them: 0.22-0.27 s each, every
    two or three iterations in each process, wherever it falls (in the sampling phase, the
    other env runner waits for it). They live as long as the process anyway. Returns how
    many are frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


COMPILED_PROGRAMS = ("jax", "jax+critic-process", "torch-compiled")  # tuning/learner.py's update_program


def _learner_hyperparameters(learner: Any) -> dict[str, float]:
    """The learning rate in the optimizers, the clip_param the loss reads, and what runs
    the update (tuning/learner.py's update_program; "rllib" for RLlib's own learner) and
    whether that is compiled."""
    module_id = next(iter(learner.module.keys()))
    lrs = {
        g["lr"]
        for _, optimizer in learner.get_optimizers_for_module(module_id)
        for g in optimizer.param_groups
    }
    return {
        "lr": float(next(iter(lrs))) if len(lrs) == 1 else float("nan"),
        "clip_param": float(learner.config.get_config_for_module(module_id).clip_param),
        "update": getattr(learner, "update_program", "rllib"),
        "compiled": getattr(learner, "update_program", "rllib") in COMPILED_PROGRAMS,
    }


class TrainingFailure(RuntimeError):
    """A trial that trains on nothing or on non-finite numbers: it fails at the iteration
    where it happens, before that iteration's checkpoint is written."""


def _non_finite_weights(learner: Any) -> int:
    """How many of the learner's module parameters are NaN or infinite."""
    import torch

    return sum(
        int((~torch.isfinite(parameter)).sum())
        for module in learner.module.values()
        for parameter in module.parameters()
    )


def training_failure(result: dict, non_finite_weights: int, expected_env_runners: int) -> str | None:
    """Why this iteration's result is not training (None when it is)."""
    runners = result.get("env_runners", {})
    healthy = result.get("fault_tolerance", {}).get("num_healthy_workers", expected_env_runners)
    if expected_env_runners > 0 and healthy == 0:
        return f"all {expected_env_runners} env runners died (their errors are in the trial's log)"
    if not runners.get("num_env_steps_sampled", 0):
        return "no env steps were sampled"
    losses = {
        name: value
        for module in result.get("learners", {}).values()
        if isinstance(module, dict)
        for name, value in module.items()
        if name in ("total_loss", "policy_loss", "vf_loss")
        and isinstance(value, (int, float))
        and not math.isfinite(value)
    }
    if losses:
        return "non-finite losses " + ", ".join(f"{name}={value}" for name, value in losses.items())
    if non_finite_weights:
        return f"{non_finite_weights} network weights are NaN or infinite"
    return None


def _apply_config_lr(learner: Any) -> dict[str, float]:
    """Set every optimizer's lr to the config's; return the lr found before and after."""
    found = _learner_hyperparameters(learner)["lr"]
    module_id = next(iter(learner.module.keys()))
    lr = learner.config.get_config_for_module(module_id).lr
    for _, optimizer in learner.get_optimizers_for_module(module_id):
        for group in optimizer.param_groups:
            group["lr"] = lr
    return {"lr_in_checkpoint": found, "lr_applied": _learner_hyperparameters(learner)["lr"]}


def _on_first_learner(algorithm: Any, func: Any) -> Any:
    """func(learner) on the first Learner (the local one on one machine)."""
    return next(iter(algorithm.learner_group.foreach_learner(func))).get()


class ThesisMetrics(RLlibCallback):
    """success_rate, falling_rate, distance, mean_x_velocity and reward/<term> (each reward
    term's sum over the episode, unscaled), logged by the env runners.

    Algorithm 4 after every iteration (tuning/entropy.py): drs/entropy_slope and
    drs/entropy_converged_at, the first iteration at which it fired (-1 until then). After
    a restore its window is rebuilt from the trial's result.json (and from the history of
    the run it continues, see below).

    `drs run --restore CHECKPOINT` (learner_config_dict's restore_from): a new run starts
    from a checkpoint of another run, e.g. one committed under results/ (weights, optimizer
    state, iteration count and env-step counters).

    A trial that sampled nothing, whose env runners all died, or whose losses or weights
    are not finite fails with TrainingFailure at that iteration (training_failure).

    Also, in each training result, under `drs/`: torch_threads (the learner process's torch
    thread count, to show the pinning at work), learner_lr, learner_clip_param,
    learner_update (COMPILED_PROGRAMS, "torch-eager" or "rllib") and learner_compiled (what
    the learner actually uses), after a checkpoint restore the lr found in the restored
    optimizer and the lr applied, and where the trial runs on a cluster: the Ray node ids
    of the algorithm (and its local learner) and of the env runners, and the node count.

    Why the last: restoring a checkpoint (PBT's exploit, `drs resume`) loads the donor's
    optimizer state, param groups included, so the first update after a PBT exploit would
    run with the donor's learning rate, not the perturbed one, until RLlib's lr schedule
    resets it after that update. on_checkpoint_loaded re-applies the config's lr first."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._evaluated, self._evaluated_at = False, NOT_EVALUATED
        self._restored: dict[str, float] | None = None
        self._placement: dict[str, Any] = {}
        self._convergence: EntropyConvergence | None = None
        self._collapse = CriticCollapse()

    def on_algorithm_init(self, *, algorithm: Any, **kwargs: Any) -> None:
        import ray

        self._convergence = _new_convergence(algorithm)
        origin = algorithm.config.learner_config_dict.get(RESTORE_KEY)
        if origin and not _has_own_checkpoint(algorithm):  # weights, optimizer, iteration, counters
            algorithm.restore_from_path(origin)
            self.on_checkpoint_loaded(algorithm=algorithm)  # restore_from_path does not call it

        runners = algorithm.env_runner_group
        remote = runners.num_remote_env_runners() > 0
        freeze_long_lived_objects()
        runners.foreach_env_runner(lambda runner: freeze_long_lived_objects(), local_env_runner=not remote)
        runner_nodes = runners.foreach_env_runner(
            lambda runner: ray.get_runtime_context().get_node_id(), local_env_runner=not remote
        )
        algorithm_node = ray.get_runtime_context().get_node_id()
        self._placement = {
            "algorithm_node": algorithm_node,  # strings: in result.json, not in TensorBoard
            "env_runner_nodes": ",".join(sorted(set(runner_nodes))),
            "num_nodes": len({algorithm_node, *runner_nodes}),
        }

    def on_checkpoint_loaded(self, *, algorithm: Any, **kwargs: Any) -> None:
        self._restored = _on_first_learner(algorithm, _apply_config_lr)
        self._convergence = _new_convergence(algorithm)
        self._convergence.replay(_history(algorithm, algorithm.iteration, result_entropy, "entropy"))
        self._collapse = CriticCollapse()
        self._collapse.replay(
            _history(algorithm, algorithm.iteration, result_explained_variance, "vf_explained_var_batch")
        )

    def on_train_result(self, *, algorithm: Any, result: dict, **kwargs: Any) -> None:
        import torch

        problem = training_failure(
            result, _on_first_learner(algorithm, _non_finite_weights), algorithm.config.num_env_runners
        )
        if problem:
            raise TrainingFailure(f"iteration {result['training_iteration']}: {problem}")
        learner = _on_first_learner(algorithm, _learner_hyperparameters)
        extra = {
            "torch_threads": torch.get_num_threads(),
            "learner_lr": learner["lr"],
            "learner_clip_param": learner["clip_param"],
            "learner_compiled": learner["compiled"],
            "learner_update": learner["update"],  # a string: in result.json, not in TensorBoard
            **self._placement,
        }
        if self._restored is not None:
            extra.update(self._restored)
            self._restored = None
        entropy = result_entropy(result)
        if entropy is not None and self._convergence is not None:
            extra.update(self._convergence.update(result["training_iteration"], entropy))
        explained_variance = result_explained_variance(result)
        if explained_variance is not None:
            extra.update(self._collapse.update(result["training_iteration"], explained_variance))
        if algorithm.config.evaluation_interval:
            extra["evaluated_at"] = self._mark_evaluation(result)
        config = algorithm.config
        extra["hyperparameters"] = {key: float(getattr(config, attribute)) for key, attribute in LOGGED}
        result["drs"] = extra

    def on_evaluate_end(self, **kwargs: Any) -> None:
        self._evaluated = True

    def _mark_evaluation(self, result: dict) -> int:
        """RLlib keeps the latest evaluation in every result (NaN before the first), as PBT's
        metric and Tune's check of it need; the per-episode metrics of this callback are
        not there before the first evaluation and are filled in with NaN. Returns the
        iteration of the latest evaluation (drs/evaluated_at; NOT_EVALUATED before the
        first), by which `drs curve` keeps only the evaluations themselves."""
        if self._evaluated:
            self._evaluated, self._evaluated_at = False, result["training_iteration"]
        runners = result.setdefault("evaluation", {}).setdefault("env_runners", {})
        for name in EPISODE_METRICS:
            runners.setdefault(name, float("nan"))
        for terrain in ("rough", "flat"):
            for name in PER_TERRAIN_METRICS:
                runners.setdefault(terrain, {}).setdefault(name, float("nan"))
        return self._evaluated_at

    def on_episode_step(self, *, episode: Any, **kwargs: Any) -> None:
        info = episode.get_infos(-1)
        data = episode.custom_data
        data["steps"] = data.get("steps", 0) + 1
        data["x_velocity_sum"] = data.get("x_velocity_sum", 0.0) + info["x_velocity"]
        sums = data.setdefault("reward_terms", {})
        for name, value in info["reward_terms"].items():
            sums[name] = sums.get(name, 0.0) + value

    def on_episode_end(
        self, *, episode: Any, env_runner: Any = None, metrics_logger: Any = None, **kwargs: Any
    ) -> None:
        if metrics_logger is None:
            return
        info = episode.get_infos(-1)
        data = episode.custom_data
        steps = max(data.get("steps", 0), 1)
        values = {
            "success_rate": float(info["success"]),
            "falling_rate": float(info["fallen"]),
            "distance": float(info["distance"]),
            "mean_x_velocity": data.get("x_velocity_sum", 0.0) / steps,
        }
        values.update({f"reward/{name}": total for name, total in data.get("reward_terms", {}).items()})
        config = env_runner.config
        window = config.metrics_num_episodes_for_smoothing
        for key, value in values.items():
            metrics_logger.log_value(key, value, reduce="mean", window=window)
        seeds = config.env_config.get("episode_seeds")
        if config.in_evaluation and seeds:  # one evaluation holds each terrain len(seeds) times
            for key in PER_TERRAIN_METRICS:
                name = (info["terrain"], key)  # nested: evaluation/env_runners/<terrain>/<key>
                metrics_logger.log_value(name, values[key], reduce="mean", window=len(seeds))
