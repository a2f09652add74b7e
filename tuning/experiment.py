"""Experiment files (YAML, RLlib/Tune's experiment layout) -> validated PPO runs on Tune.

A file maps experiment names to entries {run, env, stop, config, checkpoint_config, ...};
top-level keys starting with `x-` hold shared, anchored parts and are not experiments. An
entry may start from an entry of another file with `base: FILE:NAME` (FILE relative to
this one): the base is deep-merged under the entry.
Everything a user can get wrong is checked here, before Ray starts, and reported as a
ConfigError naming the key and, for a misspelling, the closest valid name.
"""

import dataclasses
import difflib
import math
import pathlib
import re
from collections.abc import Callable
from typing import Any

import yaml

from envs import ENV_ID, QuadrupedWalker
from envs.config import EnvConfig

LEARNERS = ("lean", "rllib")  # tuning/learner.py: LeanPPOTorchLearner, or RLlib's PPOTorchLearner
# Meaning of vf_clip_param (tuning/learner.py): the thesis's RLlib (ppo2) or Ray 2.x's clamp.
VF_CLIP_MODES = ("ppo2", "ray")
SAMPLERS = ("lean", "rllib")  # tuning/sampler.py: LeanEnvRunner, or RLlib's SingleAgentEnvRunner
MODEL_INITS = ("normc", "torch")  # tuning/model.py: the thesis's RLlib's weights, or torch's
STOP_KEYS = (
    "training_iteration",
    "entropy_converged",
    "critic_collapsed",
    "num_env_steps_sampled_lifetime",
    "time_total_s",
)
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


MAX_ALIASES = 200  # YAML aliases per document: a few anchors are normal, thousands a bomb


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, reading 1e-4 as a float (YAML 1.1 wants 1.0e-4), refusing a
    key given twice in one mapping (PyYAML keeps the last silently) and documents with
    more than MAX_ALIASES aliases (a few hundred bytes of nested aliases expand to
    gigabytes when the entries are copied)."""

    aliases = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            self.aliases += 1
            if self.aliases > MAX_ALIASES:
                raise yaml.YAMLError(f"more than {MAX_ALIASES} aliases (*name) in one document")
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> dict:
        seen: set = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # <<: *anchor may repeat keys
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:  # an unhashable key: PyYAML's own constructor reports it
                continue
            if duplicate:
                mark = key_node.start_mark
                raise yaml.YAMLError(
                    f"key {key!r} given twice (line {mark.line + 1}, column {mark.column + 1})"
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


MAX_EXPANDED_NODES = 100_000  # values in a document once its aliases are expanded
MAX_DEPTH = 32  # levels of nesting; an experiment file needs five


def parse_yaml(text: str) -> Any:
    """The document, refused when its aliases expand it past MAX_EXPANDED_NODES values
    (nested aliases share objects in memory but grow exponentially when copied) or when it
    nests deeper than MAX_DEPTH (every reader of it recurses)."""
    try:
        document = yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: safe
    except RecursionError:
        raise yaml.YAMLError(f"nested deeper than {MAX_DEPTH} levels") from None
    pending, count = [(document, 0)], 0
    while pending:
        node, depth = pending.pop()
        count += 1
        if count > MAX_EXPANDED_NODES:
            raise yaml.YAMLError(f"more than {MAX_EXPANDED_NODES} values once its aliases are expanded")
        if depth > MAX_DEPTH:
            raise yaml.YAMLError(f"nested deeper than {MAX_DEPTH} levels")
        if isinstance(node, dict):
            pending.extend((child, depth + 1) for child in node.values())
        elif isinstance(node, list):
            pending.extend((child, depth + 1) for child in node)
    return document


class ConfigError(ValueError):
    """A problem with an experiment file or its overrides, as one readable line."""


def _closest(name: str, valid: list[str] | tuple[str, ...]) -> str:
    match = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
    return f" (did you mean {match[0]!r}?)" if match else ""


def _check_keys(given: dict, valid: tuple[str, ...] | list[str], where: str) -> None:
    for key in given:
        if key not in valid:
            raise ConfigError(f"{where}: unknown key {key!r}{_closest(str(key), valid)}")


# --- Loading ---------------------------------------------------------------------------
def load_file(path: str | pathlib.Path) -> dict[str, dict]:
    """The experiments of a YAML file, name -> entry (the `x-` keys removed)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such experiment file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ConfigError(
            f"{path}: not a UTF-8 text file (byte {error.start}): is it the YAML file?"
        ) from None
    if "\x00" in text:
        raise ConfigError(f"{path}: a binary file, not YAML")
    try:
        document = parse_yaml(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise ConfigError(f"{path}: malformed YAML{where}: {problem}") from None
    if not isinstance(document, dict):
        raise ConfigError(f"{path}: expected a mapping of experiment names to entries")
    experiments = {str(name): entry for name, entry in document.items() if not str(name).startswith("x-")}
    if not experiments:
        raise ConfigError(f"{path}: no experiments (top-level keys other than x-...)")
    for name, entry in experiments.items():
        if not isinstance(entry, dict):
            raise ConfigError(f"{path}: experiment {name!r} must be a mapping, got {type(entry).__name__}")
        if "base" in entry:
            experiments[name] = _merge(_load_base(path, name, entry.pop("base")), entry)
    return experiments


def _load_base(path: pathlib.Path, name: str, reference: Any) -> dict:
    file_part, sep, entry_name = str(reference).rpartition(":")
    if not sep or not file_part or not entry_name:
        raise ConfigError(f"{path}: experiment {name!r}: base must be FILE:NAME, got {reference!r}")
    base_path = (path.parent / file_part).resolve()
    if base_path == path.resolve():
        raise ConfigError(f"{path}: experiment {name!r}: base must name another file")
    return _deep_copy(select(load_file(base_path), [entry_name])[entry_name])


def _merge(base: dict, update: dict) -> dict:
    merged = dict(base)
    for key, value in update.items():
        merged[key] = (
            _merge(merged[key], value)
            if isinstance(value, dict) and isinstance(merged.get(key), dict)
            else value
        )
    return merged


def select(experiments: dict[str, dict], only: list[str] | None) -> dict[str, dict]:
    if not only:
        return experiments
    for name in only:
        if name not in experiments:
            raise ConfigError(
                f"no experiment {name!r}{_closest(name, list(experiments))}; "
                f"this file has: {', '.join(experiments)}"
            )
    return {name: experiments[name] for name in only}


# --- Overrides -------------------------------------------------------------------------
def _shown(text: str, limit: int = 80) -> str:
    """`text` for an error line, cut to `limit` characters."""
    return repr(text if len(text) <= limit else text[:limit] + "...")


def parse_override(text: str) -> tuple[list[str], Any]:
    """`--set KEY=VALUE`: KEY is a dotted path; VALUE is parsed as a YAML scalar or list."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip() or any(not part for part in key.strip().split(".")):
        raise ConfigError(f"--set {_shown(text)}: expected KEY=VALUE, e.g. --set lr=0.0001")
    try:
        value = parse_yaml(raw) if raw.strip() else None
    except yaml.YAMLError as error:
        raise ConfigError(
            f"--set {_shown(text)}: cannot parse the value ({str(error).splitlines()[0]})"
        ) from None
    if raw.strip() and value is None and raw.strip() not in ("null", "~"):
        raise ConfigError(f"--set {_shown(text)}: cannot parse the value {_shown(raw)}")
    return key.strip().split("."), value


def apply_overrides(entry: dict, overrides: list[str]) -> dict:
    """A copy of the entry with `--set` overrides applied. A path whose first part is not
    an entry key (run, stop, config, ...) is taken as relative to `config`."""
    entry = _deep_copy(entry)
    for text in overrides:
        path, value = parse_override(text)
        if path[0] not in ENTRY_KEYS:
            path = ["config", *path]
        node = entry
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {text!r}: {part!r} is not a mapping")
            node = child
        node[path[-1]] = value
    return entry


def _deep_copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _deep_copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_deep_copy(v) for v in value]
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
        return cls(name=name, **_deep_copy(entry))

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
        config = _deep_copy(self.config)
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
    _check_keys(entry, ENTRY_KEYS, where)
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
    _require_type(checkpoints, dict, f"{where}: checkpoint_config")
    _check_keys(checkpoints, CHECKPOINT_KEYS, f"{where}: checkpoint_config")
    for key, low in (("checkpoint_frequency", 0), ("num_to_keep", 1)):
        if checkpoints.get(key) is not None:
            _require_type(checkpoints[key], int, f"{where}: checkpoint_config.{key}")
            _check_range(checkpoints[key], low, None, True, f"{where}: checkpoint_config.{key}")
    for key, low in (("num_samples", 1), ("max_failures", 0), ("max_concurrent_trials", 1)):
        if entry.get(key) is not None:  # num_samples 0: no trial; max_failures -1: retried for ever
            _require_type(entry[key], int, f"{where}: {key}")
            _check_range(entry[key], low, None, True, f"{where}: {key}")
    _require_type(entry["description"], str, f"{where}: description")
    if "scheduler" in entry:
        validate_scheduler(entry["scheduler"], f"{where}: scheduler", _validate_config)
        population, at_once = entry.get("num_samples", 1), entry.get("max_concurrent_trials")
        if at_once is not None and at_once < population:
            raise ConfigError(
                f"{where}: max_concurrent_trials ({at_once}) below the population (num_samples = "
                f"{population}): Tune would create only {at_once} members until one finished, and PBT "
                "would exploit within those alone. Leave it out: the population trains together, "
                "as many at a time as the CPUs hold, the others paused at the perturbation point"
            )
        interval = entry["scheduler"].get("perturbation_interval")
        frequency = checkpoints.get("checkpoint_frequency", 0)
        if entry["scheduler"].get("time_attr", "training_iteration") == "training_iteration" and (
            not frequency or not interval or interval % frequency
        ):
            raise ConfigError(
                f"{where}: checkpoint_config.checkpoint_frequency ({frequency}) must divide "
                f"scheduler.perturbation_interval ({interval}): every exploit needs a checkpoint"
            )
        _validate_evaluation_metric(entry, interval, where)
    config = entry.get("config", {})
    _require_type(config, dict, f"{where}: config")
    _validate_config(config, f"{where}: config")
    if entry["env"] == ENV_ID:
        validate_env_config(config.get("env_config", {}), f"{where}: config.env_config")


def _validate_evaluation_metric(entry: dict, interval: Any, where: str) -> None:
    """A PBT metric of the evaluation during training exists only in the iterations that
    evaluate: every perturbation point must be one of them."""
    if not entry["scheduler"]["metric"].startswith(EVALUATION_PREFIX):
        return
    every = entry.get("config", {}).get("evaluation_interval") or 0
    if not every or not interval or interval % every:
        raise ConfigError(
            f"{where}: scheduler.metric {entry['scheduler']['metric']!r} is reported every "
            f"config.evaluation_interval iterations ({every or 'never'}): that must be positive and "
            f"divide scheduler.perturbation_interval ({interval})"
        )


def _validate_vf_clip(entry: dict, where: str) -> None:
    mode = entry["vf_clip"]
    if mode not in VF_CLIP_MODES:
        raise ConfigError(f"{where}: vf_clip must be one of {VF_CLIP_MODES}, got {mode!r}")
    if mode == "ppo2" and entry["learner"] != "lean":
        raise ConfigError(f"{where}: vf_clip 'ppo2' needs learner 'lean' (RLlib's learner only clamps)")


def _require_type(value: Any, expected: type | tuple[type, ...], where: str) -> None:
    if isinstance(value, bool) and expected in (int, float, (int, float)):
        ok = False
    else:
        ok = isinstance(value, expected)
    if not ok:
        names = expected.__name__ if isinstance(expected, type) else " or ".join(t.__name__ for t in expected)
        raise ConfigError(f"{where}: expected {names}, got {value!r} ({type(value).__name__})")


def _validate_env_id(env_id: Any, where: str) -> None:
    import gymnasium

    _require_type(env_id, str, f"{where}: env")
    if env_id not in gymnasium.registry:
        raise ConfigError(f"{where}: unknown env {env_id!r}{_closest(env_id, list(gymnasium.registry))}")


def _validate_stop(stop: Any, where: str) -> None:
    _require_type(stop, dict, where)
    if "entropy_convergence" in stop:
        raise ConfigError(
            f"{where}: entropy_convergence moved out of stop: algorithm 4's parameters are the entry key "
            "entropy_convergence (always evaluated, reported); stop on it with stop.entropy_converged: true"
        )
    _check_keys(stop, STOP_KEYS, where)
    for key in ("training_iteration", "num_env_steps_sampled_lifetime"):
        if key in stop:
            _require_type(stop[key], int, f"{where}.{key}")
            if stop[key] < 1:
                raise ConfigError(f"{where}.{key}: must be positive, got {stop[key]}")
    if "time_total_s" in stop:
        _require_type(stop["time_total_s"], (int, float), f"{where}.time_total_s")
        _check_range(stop["time_total_s"], 0, None, False, f"{where}.time_total_s")  # else stops at once
    for flag in ("entropy_converged", "critic_collapsed"):
        if flag in stop:
            _require_type(stop[flag], bool, f"{where}.{flag}")


def _validate_entropy_convergence(convergence: Any, where: str) -> None:
    """Algorithm 4's parameters (tuning/entropy.py), evaluated every iteration."""
    from tuning.entropy import EntropyConvergence

    _require_type(convergence, dict, where)
    _check_keys(convergence, ("window", "threshold"), where)
    for key, expected in (("window", int), ("threshold", (int, float))):
        if key in convergence:
            _require_type(convergence[key], expected, f"{where}.{key}")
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
            raise ConfigError(f"{where}: unknown key {key!r}{_closest(key, list(defaults))}")
        default = defaults[key]
        if isinstance(default, bool):
            _require_type(value, bool, f"{where}.{key}")
        elif isinstance(default, float) or key in FRACTIONAL_KEYS:
            _require_type(value, (int, float), f"{where}.{key}")
        elif isinstance(default, int) and value is not None:
            _require_type(value, int, f"{where}.{key}")
        elif isinstance(default, (dict, list)) and value is not None:
            _require_type(value, type(default), f"{where}.{key}")
    for key, (low, high, low_allowed) in VALUE_RANGES.items():
        if isinstance(config.get(key), (int, float)):
            _check_range(config[key], low, high, low_allowed, f"{where}.{key}")
    for key in ("seed", "evaluation_interval"):  # RLlib's default is None: no type to go by
        if config.get(key) is not None:
            _require_type(config[key], int, f"{where}.{key}")
    if "_model_config" in config:
        _check_network_size(config["_model_config"], where)
        from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
        from ray.rllib.models.utils import get_activation_fn

        fields = [f.name for f in dataclasses.fields(DefaultModelConfig)]
        _check_keys(config["_model_config"], fields, f"{where}._model_config")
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
            _require_type(layers, list, f"{where}._model_config.{key}")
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


def _check_range(value: float, low: float, high: float | None, low_allowed: bool, where: str) -> None:
    above_low = value >= low if low_allowed else value > low  # False for NaN
    if not above_low or (high is not None and not value <= high) or not math.isfinite(value):
        if high is not None:
            bounds = f"in [{low}, {high}]"
        elif low == 0:
            bounds = "non-negative" if low_allowed else "positive"
        else:
            bounds = f"at least {low}"
        raise ConfigError(f"{where} must be {bounds}, got {value}")


def validate_env_config(env_config: Any, where: str) -> None:
    """Build the environment once: every parameter is checked by the env itself."""
    _require_type(env_config, dict, where)
    _check_keys(env_config, EnvConfig.parameters(), where)
    try:
        QuadrupedWalker(**env_config).close()
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{where}: {error}") from None


# --- The PBT scheduler block (section 4.4; tuning/pbt.py builds the scheduler) --------
SCHEDULER_KEYS = (
    "type",
    "time_attr",
    "metric",
    "mode",
    "perturbation_interval",
    "burn_in_period",
    "quantile_fraction",
    "resample_probability",
    "perturbation_factors",
    "synch",
    "donor_min_explained_variance",
    "hyperparam_mutations",
)
SPACE_KINDS = ("uniform", "loguniform", "randint", "choice")
# What PBT may select on: the per-episode metrics RLlib and tuning/callbacks.py report, of
# the training episodes (env_runners/) or of the evaluation during training (evaluation/
# env_runners/, also per terrain), and the critic's fit.
EPISODE_METRICS = (
    "episode_return_mean",
    "episode_return_min",
    "episode_return_max",
    "episode_len_mean",
    "success_rate",
    "falling_rate",
    "distance",
    "mean_x_velocity",
)
PER_TERRAIN_METRICS = ("success_rate", "falling_rate", "distance")
EVALUATION_PREFIX = "evaluation/env_runners/"
PBT_METRICS = (
    *(f"env_runners/{name}" for name in EPISODE_METRICS),
    *(f"{EVALUATION_PREFIX}{name}" for name in EPISODE_METRICS),
    *(f"{EVALUATION_PREFIX}{kind}/{name}" for kind in ("rough", "flat") for name in PER_TERRAIN_METRICS),
    "learners/default_policy/vf_explained_var_batch",
)


def validate_scheduler(block: Any, where: str, validate_config: Callable[[dict, str], None]) -> None:
    """The `scheduler` block of a PBT experiment (tuning/pbt.py builds it)."""
    _require_type(block, dict, where)
    _check_keys(block, SCHEDULER_KEYS, where)
    if block.get("type", "PopulationBasedTraining") != "PopulationBasedTraining":
        raise ConfigError(f"{where}.type: only 'PopulationBasedTraining' is supported, got {block['type']!r}")
    for key in ("metric", "hyperparam_mutations"):
        if key not in block:
            raise ConfigError(f"{where}: {key!r} is required")
    if block["metric"] not in PBT_METRICS:
        raise ConfigError(
            f"{where}.metric: no result reports {block['metric']!r}{_closest(block['metric'], PBT_METRICS)}; "
            f"one of: {', '.join(PBT_METRICS)}"
        )
    if block.get("mode", "max") not in ("min", "max"):
        raise ConfigError(f"{where}.mode: must be 'min' or 'max', got {block['mode']!r}")
    for key in ("quantile_fraction", "resample_probability"):
        if key in block:
            _require_type(block[key], (int, float), f"{where}.{key}")
            if not 0 <= block[key] <= (0.5 if key == "quantile_fraction" else 1):
                raise ConfigError(f"{where}.{key}: out of range, got {block[key]}")
    if "perturbation_interval" in block:
        _require_type(block["perturbation_interval"], (int, float), f"{where}.perturbation_interval")
    if "donor_min_explained_variance" in block:
        _require_type(
            block["donor_min_explained_variance"], (int, float), f"{where}.donor_min_explained_variance"
        )
    mutations = block["hyperparam_mutations"]
    _require_type(mutations, dict, f"{where}.hyperparam_mutations")
    if not mutations:
        raise ConfigError(f"{where}.hyperparam_mutations: give at least one hyperparameter")
    samples = {}
    for key, space in mutations.items():
        samples[key] = _sample_of(space, f"{where}.hyperparam_mutations.{key}")
    validate_config(samples, f"{where}.hyperparam_mutations")  # names and types of the keys


def _sample_of(space: Any, where: str) -> Any:
    """A representative value of a space spec (validating the spec on the way)."""
    _require_type(space, dict, where)
    if len(space) != 1 or next(iter(space)) not in SPACE_KINDS:
        raise ConfigError(
            f"{where}: expected one of {{{', '.join(k + ': ...' for k in SPACE_KINDS)}}}, got {space!r}"
        )
    kind, args = next(iter(space.items()))
    _require_type(args, list, f"{where}.{kind}")
    if kind == "choice":
        if not args:
            raise ConfigError(f"{where}.choice: give at least one value")
        return args[0]
    if len(args) != 2:
        raise ConfigError(f"{where}.{kind}: expected [low, high], got {args!r}")
    low, high = args
    for bound in args:
        _require_type(bound, int if kind == "randint" else (int, float), f"{where}.{kind}")
    if not low < high or (kind == "loguniform" and low <= 0):
        raise ConfigError(f"{where}.{kind}: need 0 < low < high (loguniform) or low < high, got {args!r}")
    return low
