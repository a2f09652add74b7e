"""The experiment's schema: an entry of an experiment file (tuning/experiment_file.py reads
it) -> a validated Experiment, each default filled in once. Everything a user can get wrong
is checked here, before Ray starts, and reported as a ConfigError naming the key and, for
a misspelling, the closest valid name.
"""

import dataclasses
import re
from typing import Any

from envs import ENV_ID, QuadrupedWalker
from envs.config import EnvConfig
from tuning import pbt_block
from tuning.checks import check_keys, check_range, closest, require_type
from tuning.errors import ConfigError

LEARNERS = ("lean", "rllib")  # tuning/learner.py: LeanPPOTorchLearner, or RLlib's PPOTorchLearner
# Meaning of vf_clip_param (tuning/learner.py): the thesis's RLlib (ppo2) or Ray 2.x's clamp.
VF_CLIP_MODES = ("ppo2", "ray")
SAMPLERS = ("lean", "rllib")  # tuning/sampler.py: LeanEnvRunner, or RLlib's SingleAgentEnvRunner
MODEL_INITS = ("normc", "torch")  # tuning/model.py: the thesis's RLlib's weights, or torch's
# Stop keys: limits on a reported value (tuning/runner.py: build_stopper), and opt-in stops
# on a monitor (true: stop when it fires). A run needs at least one of them to end.
COUNT_LIMITS = ("training_iteration", "num_env_steps_sampled_lifetime")
STOP_LIMITS = (*COUNT_LIMITS, "time_total_s")
STOP_FLAGS = ("entropy_converged", "critic_collapsed")
STOP_KEYS = (*STOP_LIMITS, *STOP_FLAGS)
CHECKPOINT_KEYS = (
    "checkpoint_frequency",
    "checkpoint_at_end",
    "num_to_keep",
    "checkpoint_score_attribute",
    "checkpoint_score_order",
)
# Names that RLlib's config dict silently ignores or rejects on the new API stack.
RENAMED_CONFIG_KEYS = {
    "sgd_minibatch_size": "minibatch_size",
    "num_sgd_iter": "num_epochs",
    "num_workers": "num_env_runners",
    "model": "_model_config",
    "model_config": "_model_config",
    "num_envs_per_worker": "num_envs_per_env_runner",
}
# Resource amounts whose RLlib default is a whole number but which Ray lets be fractions.
FRACTIONAL_KEYS = (
    "num_cpus_per_env_runner",
    "num_gpus_per_env_runner",
    "num_cpus_per_learner",
    "num_gpus_per_learner",
    "num_cpus_for_main_process",
)
# Values RLlib accepts out of range (and then fails on 20 s later, or trains on nonsense):
# key -> (lowest, highest, whether the lowest is allowed); None: no bound.
VALUE_RANGES = {
    "lr": (0, None, False),
    "gamma": (0, 1, True),
    "lambda": (0, 1, True),
    "clip_param": (0, None, False),
    "vf_clip_param": (0, None, False),
    "kl_target": (0, None, False),
    "vf_loss_coeff": (0, None, True),
    "entropy_coeff": (0, None, True),
    "kl_coeff": (0, None, True),
    "num_epochs": (1, None, True),
    "minibatch_size": (1, None, True),
    "train_batch_size": (1, None, True),
    "num_env_runners": (0, None, True),
    "num_envs_per_env_runner": (1, None, True),
    "evaluation_interval": (0, None, True),
    # Values RLlib or Tune loop on, divide by or take as "for ever": refused before Ray starts.
    "rollout_fragment_length": (1, None, True),  # 0 or less: RLlib's batch-size check never ends
    "grad_clip": (0, None, False),  # negative: the clip coefficient flips every gradient
    "num_learners": (0, None, True),
    "num_cpus_per_env_runner": (0, None, True),  # negative or NaN: the trial never starts
    "num_gpus_per_env_runner": (0, None, True),
    "num_cpus_per_learner": (0, None, True),
    "num_gpus_per_learner": (0, None, True),
    "num_cpus_for_main_process": (0, None, True),
    "metrics_num_episodes_for_smoothing": (1, None, True),
    "evaluation_duration": (1, None, True),
    "sample_timeout_s": (0, None, False),
    "max_requests_in_flight_per_env_runner": (1, None, True),
}
# The most network parameters (actor and critic together) a trial may ask for: with Adam's
# two moments, the gradients and the env runners' copies, 50 million float32 parameters
# take several GB; a hidden-layer list past that fails after minutes, or swaps for hours.
MAX_NETWORK_PARAMETERS = 50_000_000
# Set by the runner itself; a file must not override them.
RESERVED_CONFIG_KEYS = ("callbacks", "env")


def copy_entry(value: Any) -> Any:
    """A copy of plain YAML data in which no two places share an object (an anchor and its
    aliases become independent copies, so that an override changes one place)."""
    if isinstance(value, dict):
        return {k: copy_entry(v) for k, v in value.items()}
    if isinstance(value, list):
        return [copy_entry(v) for v in value]
    return value


# --- The typed experiment ---------------------------------------------------------------
# The learner_config_dict key that names the checkpoint a new run continues (drs run
# --restore); tuning/callbacks.py restores it.
RESTORE_KEY = "restore_from"


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One experiment of a file, validated, with each default filled in here, once.

    run: "PPO"; env: a Gymnasium id; learner: "lean" (tuning/learner.py) or "rllib";
    sampler: "lean" (tuning/sampler.py) or "rllib" (the default, for the runs recorded
    before the lean sampler existed); vf_clip: what vf_clip_param means, "ppo2" (the
    thesis's RLlib) or "ray" (Ray 2.x's clamp); model_init: "normc" (the thesis's RLlib's
    weights) or "torch"; config: RLlib's PPO config-dict names, env_config among them;
    stop, checkpoint_config, entropy_convergence (algorithm 4's window and threshold),
    num_samples, max_failures, max_concurrent_trials and scheduler (a PBT block,
    tuning/pbt.py) as Tune has them."""

    name: str
    run: str = "PPO"
    env: str = ENV_ID
    learner: str = "lean"
    sampler: str = "rllib"
    vf_clip: str = "ray"
    model_init: str = "torch"
    config: dict = dataclasses.field(default_factory=dict)
    stop: dict = dataclasses.field(default_factory=dict)
    checkpoint_config: dict = dataclasses.field(default_factory=dict)
    entropy_convergence: dict = dataclasses.field(default_factory=dict)
    num_samples: int = 1
    max_failures: int = 0
    max_concurrent_trials: int | None = None
    scheduler: dict | None = None
    description: str = ""

    @classmethod
    def from_entry(cls, name: str, entry: dict) -> "Experiment":
        """The experiment an entry of a file (overrides applied) describes; ConfigError
        for anything Tune or RLlib would fail on or silently read otherwise."""
        validate(name, entry)
        return cls(name=name, **copy_entry(entry))

    def entry(self) -> dict:
        """The resolved entry, as a file would give it: every key but unset ones."""
        entry = dataclasses.asdict(self)
        del entry["name"]
        return {key: value for key, value in entry.items() if value is not None}

    @property
    def env_config(self) -> dict:
        return self.config.get("env_config", {})

    @property
    def seed(self) -> int | None:
        return self.config.get("seed")

    def restoring(self, checkpoint: str) -> "Experiment":
        """This experiment, set to start from `checkpoint` (a warm start: weights,
        optimizer state and iteration count; tuning/callbacks.py)."""
        config = copy_entry(self.config)
        config.setdefault("learner_config_dict", {})[RESTORE_KEY] = str(checkpoint)
        return dataclasses.replace(self, config=config)


ENTRY_KEYS = tuple(field.name for field in dataclasses.fields(Experiment) if field.name != "name")


# --- Validation ------------------------------------------------------------------------
# A run directory's name under --storage: one path component, never "..".
EXPERIMENT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")  # Tune adds its own ~80 characters


def validate(name: str, entry: dict) -> None:
    """Raise ConfigError for anything that would make Tune or RLlib fail or silently run
    something else than the file says."""
    where = f"experiment {name!r}"
    if not EXPERIMENT_NAME.fullmatch(name):
        raise ConfigError(
            f"{where}: a name is a directory of --storage: up to 100 letters, digits, '_', '-' and '.', "
            "starting with a letter or digit"
        )
    check_keys(entry, ENTRY_KEYS, where)
    entry = {**Experiment(name=name).entry(), **entry}
    if entry["run"] != "PPO":
        raise ConfigError(f"{where}: run must be 'PPO', got {entry['run']!r}")
    if entry["learner"] not in LEARNERS:
        raise ConfigError(f"{where}: learner must be one of {LEARNERS}, got {entry['learner']!r}")
    if entry["sampler"] not in SAMPLERS:
        raise ConfigError(f"{where}: sampler must be one of {SAMPLERS}, got {entry['sampler']!r}")
    _validate_vf_clip(entry, where)
    if entry["model_init"] not in MODEL_INITS:
        raise ConfigError(f"{where}: model_init must be one of {MODEL_INITS}, got {entry['model_init']!r}")
    _validate_env_id(entry["env"], where)
    _validate_stop(entry.get("stop", {}), f"{where}: stop")
    _validate_entropy_convergence(entry.get("entropy_convergence", {}), f"{where}: entropy_convergence")
    checkpoints = entry.get("checkpoint_config", {})
    require_type(checkpoints, dict, f"{where}: checkpoint_config")
    check_keys(checkpoints, CHECKPOINT_KEYS, f"{where}: checkpoint_config")
    for key, low in (("checkpoint_frequency", 0), ("num_to_keep", 1)):
        if checkpoints.get(key) is not None:
            require_type(checkpoints[key], int, f"{where}: checkpoint_config.{key}")
            check_range(checkpoints[key], low, None, True, f"{where}: checkpoint_config.{key}")
    for key, low in (("num_samples", 1), ("max_failures", 0), ("max_concurrent_trials", 1)):
        if entry.get(key) is not None:  # num_samples 0: no trial; max_failures -1: retried for ever
            require_type(entry[key], int, f"{where}: {key}")
            check_range(entry[key], low, None, True, f"{where}: {key}")
    require_type(entry["description"], str, f"{where}: description")
    if "scheduler" in entry:
        pbt_block.validate_entry(entry, where, _validate_config)
    config = entry.get("config", {})
    require_type(config, dict, f"{where}: config")
    _validate_config(config, f"{where}: config")
    if entry["env"] == ENV_ID:
        validate_env_config(config.get("env_config", {}), f"{where}: config.env_config")


def _validate_vf_clip(entry: dict, where: str) -> None:
    mode = entry["vf_clip"]
    if mode not in VF_CLIP_MODES:
        raise ConfigError(f"{where}: vf_clip must be one of {VF_CLIP_MODES}, got {mode!r}")
    if mode == "ppo2" and entry["learner"] != "lean":
        raise ConfigError(f"{where}: vf_clip 'ppo2' needs learner 'lean' (RLlib's learner only clamps)")


def _validate_env_id(env_id: Any, where: str) -> None:
    import gymnasium

    require_type(env_id, str, f"{where}: env")
    if env_id not in gymnasium.registry:
        raise ConfigError(f"{where}: unknown env {env_id!r}{closest(env_id, list(gymnasium.registry))}")


def _validate_stop(stop: Any, where: str) -> None:
    require_type(stop, dict, where)
    if "entropy_convergence" in stop:
        raise ConfigError(
            f"{where}: entropy_convergence moved out of stop: algorithm 4's parameters are the entry key "
            "entropy_convergence (always evaluated, reported); stop on it with stop.entropy_converged: true"
        )
    check_keys(stop, STOP_KEYS, where)
    for key in COUNT_LIMITS:
        if key in stop:
            require_type(stop[key], int, f"{where}.{key}")
            if stop[key] < 1:
                raise ConfigError(f"{where}.{key}: must be positive, got {stop[key]}")
    if "time_total_s" in stop:
        require_type(stop["time_total_s"], (int, float), f"{where}.time_total_s")
        check_range(stop["time_total_s"], 0, None, False, f"{where}.time_total_s")  # else stops at once
    for flag in STOP_FLAGS:
        if flag in stop:
            require_type(stop[flag], bool, f"{where}.{flag}")
    if not any(key in stop for key in STOP_LIMITS) and not any(stop.get(flag) for flag in STOP_FLAGS):
        raise ConfigError(f"{where}: give at least training_iteration, so that the run ends")


def _validate_entropy_convergence(convergence: Any, where: str) -> None:
    """Algorithm 4's parameters (tuning/entropy.py), evaluated every iteration."""
    from tuning.entropy import EntropyConvergence

    require_type(convergence, dict, where)
    check_keys(convergence, ("window", "threshold"), where)
    for key, expected in (("window", int), ("threshold", (int, float))):
        if key in convergence:
            require_type(convergence[key], expected, f"{where}.{key}")
    try:
        EntropyConvergence(**convergence)
    except ValueError as error:
        raise ConfigError(f"{where}: {error}") from None


def _ppo_defaults() -> dict[str, Any]:
    from ray.rllib.algorithms.ppo import PPOConfig

    return PPOConfig().to_dict()


def _validate_config(config: dict, where: str) -> None:
    defaults = _ppo_defaults()
    for key, value in config.items():
        if key in RENAMED_CONFIG_KEYS:
            raise ConfigError(
                f"{where}: {key!r} is an old RLlib name that the new API stack ignores; "
                f"use {RENAMED_CONFIG_KEYS[key]!r}"
            )
        if key in RESERVED_CONFIG_KEYS:
            raise ConfigError(f"{where}: {key!r} is set by drs, not by the experiment file")
        if key not in defaults:
            raise ConfigError(f"{where}: unknown key {key!r}{closest(key, list(defaults))}")
        default = defaults[key]
        if isinstance(default, bool):
            require_type(value, bool, f"{where}.{key}")
        elif isinstance(default, float) or key in FRACTIONAL_KEYS:
            require_type(value, (int, float), f"{where}.{key}")
        elif isinstance(default, int) and value is not None:
            require_type(value, int, f"{where}.{key}")
        elif isinstance(default, (dict, list)) and value is not None:
            require_type(value, type(default), f"{where}.{key}")
    for key, (low, high, low_allowed) in VALUE_RANGES.items():
        if isinstance(config.get(key), (int, float)):
            check_range(config[key], low, high, low_allowed, f"{where}.{key}")
    for key in ("seed", "evaluation_interval"):  # RLlib's default is None: no type to go by
        if config.get(key) is not None:
            require_type(config[key], int, f"{where}.{key}")
    if "_model_config" in config:
        _check_network_size(config["_model_config"], where)
        from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
        from ray.rllib.models.utils import get_activation_fn

        fields = [f.name for f in dataclasses.fields(DefaultModelConfig)]
        check_keys(config["_model_config"], fields, f"{where}._model_config")
        for key in ("fcnet_activation", "head_fcnet_activation"):
            if key in config["_model_config"]:
                try:
                    get_activation_fn(config["_model_config"][key], framework="torch")
                except ValueError:
                    name = config["_model_config"][key]
                    raise ConfigError(f"{where}._model_config.{key}: unknown activation {name!r}") from None


def _check_network_size(model: Any, where: str) -> None:
    """Refuse a hidden-layer list whose actor and critic need more than MAX_NETWORK_PARAMETERS
    (an estimate for the env's 44 inputs and 8 actions)."""
    from envs.quadruped_walker import OBS_SIZE

    if not isinstance(model, dict):
        return
    for key in ("fcnet_hiddens", "head_fcnet_hiddens"):
        layers = model.get(key)
        if layers is not None:
            require_type(layers, list, f"{where}._model_config.{key}")
            for width in layers:
                if isinstance(width, bool) or not isinstance(width, int) or width < 1:
                    raise ConfigError(
                        f"{where}._model_config.{key}: widths must be positive integers, got {width!r}"
                    )
    hidden = [*model.get("fcnet_hiddens", [256, 256]), *model.get("head_fcnet_hiddens", [])]
    actions = 8
    per_network = sum(a * b + b for a, b in zip([OBS_SIZE, *hidden], hidden))
    parameters = 2 * per_network + (hidden[-1] if hidden else OBS_SIZE) * (2 * actions + 1)
    if parameters > MAX_NETWORK_PARAMETERS:
        gigabytes = parameters * 4 * 6 / 1e9  # weights, gradients, Adam's moments, copies
        raise ConfigError(
            f"{where}._model_config: {parameters:,} network parameters (about {gigabytes:.0f} GB with "
            f"Adam and the env runners' copies); at most {MAX_NETWORK_PARAMETERS:,}"
        )


def validate_env_config(env_config: Any, where: str) -> None:
    """Build the environment once: every parameter is checked by the env itself."""
    require_type(env_config, dict, where)
    check_keys(env_config, EnvConfig.parameters(), where)
    try:
        QuadrupedWalker(**env_config).close()
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{where}: {error}") from None
