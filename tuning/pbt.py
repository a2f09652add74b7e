"""Population Based Training (section 4.4) from an experiment file's `scheduler` block.

    scheduler:
      type: PopulationBasedTraining
      metric: env_runners/episode_return_mean
      mode: max
      perturbation_interval: 10        # in units of time_attr (training_iteration)
      hyperparam_mutations:
        lr: {loguniform: [1.0e-5, 1.0e-3]}
        num_epochs: {choice: [5, 10, 20]}

Search spaces: {uniform: [low, high]}, {loguniform: [low, high]}, {randint: [low, high]}
(high exclusive), {choice: [values...]}. Every trial starts from values sampled from these
spaces (the mutated keys are taken out of the base config), as in the PBT paper.
"""

from collections.abc import Callable
from typing import Any

from tuning.experiment import ConfigError, _check_keys, _require_type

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
    "hyperparam_mutations",
)
SPACE_KINDS = ("uniform", "loguniform", "randint", "choice")


def validate_scheduler(block: Any, where: str, validate_config: Callable[[dict, str], None]) -> None:
    _require_type(block, dict, where)
    _check_keys(block, SCHEDULER_KEYS, where)
    if block.get("type", "PopulationBasedTraining") != "PopulationBasedTraining":
        raise ConfigError(f"{where}.type: only 'PopulationBasedTraining' is supported, got {block['type']!r}")
    for key in ("metric", "hyperparam_mutations"):
        if key not in block:
            raise ConfigError(f"{where}: {key!r} is required")
    if block.get("mode", "max") not in ("min", "max"):
        raise ConfigError(f"{where}.mode: must be 'min' or 'max', got {block['mode']!r}")
    for key in ("quantile_fraction", "resample_probability"):
        if key in block:
            _require_type(block[key], (int, float), f"{where}.{key}")
            if not 0 <= block[key] <= (0.5 if key == "quantile_fraction" else 1):
                raise ConfigError(f"{where}.{key}: out of range, got {block[key]}")
    if "perturbation_interval" in block:
        _require_type(block["perturbation_interval"], (int, float), f"{where}.perturbation_interval")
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


def search_space(space: dict) -> Any:
    """A Tune search space. A choice is a plain list: PBT then perturbs it to a neighbouring
    value, where a tune.choice would be multiplied by the perturbation factor."""
    from ray import tune

    kind, args = next(iter(space.items()))
    if kind == "choice":
        return list(args)
    return {"uniform": tune.uniform, "loguniform": tune.loguniform, "randint": tune.randint}[kind](*args)


class KeepInsideSpaces:
    """PBT's custom_explore_fn: Tune perturbs a continuous value by a factor (1.2 or 0.8)
    without regard to its space, which takes lambda past 1. Clip back into [low, high]."""

    def __init__(self, mutations: dict[str, dict]) -> None:
        self.bounds = {
            key: (kind, *args)
            for key, space in mutations.items()
            for kind, args in space.items()
            if kind != "choice"
        }

    def __call__(self, config: dict) -> dict:
        for key, (kind, low, high) in self.bounds.items():
            if key in config:
                value = min(max(config[key], low), high)
                config[key] = min(round(value), high - 1) if kind == "randint" else value
        return config


def build_scheduler(block: dict):
    options = {k: v for k, v in block.items() if k not in ("type", "hyperparam_mutations")}
    if "perturbation_factors" in options:
        options["perturbation_factors"] = tuple(options["perturbation_factors"])
    mutations = block["hyperparam_mutations"]
    from tuning.synchronous_pbt import SynchronousPBT

    return SynchronousPBT(
        hyperparam_mutations={k: search_space(v) for k, v in mutations.items()},
        custom_explore_fn=KeepInsideSpaces(mutations),
        **options,
    )
