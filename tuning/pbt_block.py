"""The `scheduler` block of a PBT experiment (section 4.4; tuning/pbt.py builds the
scheduler from it), checked with the entry around it before Ray starts."""

import pathlib
from collections.abc import Callable
from typing import Any

from tuning.checks import check_keys, closest, require_type
from tuning.errors import ConfigError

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
    "start_from_base",
    "hyperparam_mutations",
)
REPLAY = "PopulationBasedTrainingReplay"  # one member's schedule, tuning/pbt_replay.py
REPLAY_KEYS = ("type", "policy_file")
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


def validate_entry(entry: dict, where: str, validate_config: Callable[[dict, str], None]) -> None:
    """A PBT entry: its scheduler block, and what the block asks of the rest of the entry
    (the whole population at once, a checkpoint at every perturbation, an evaluation at
    every perturbation where it selects on one); `validate_config` checks config keys."""
    if isinstance(entry["scheduler"], dict) and entry["scheduler"].get("type") == REPLAY:
        _validate_replay(entry, f"{where}: scheduler", validate_config)
        return
    checkpoints = entry.get("checkpoint_config", {})
    validate_scheduler(entry["scheduler"], f"{where}: scheduler", validate_config)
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
    _validate_checkpoints_kept(checkpoints.get("num_to_keep"), interval, frequency, where)
    _validate_evaluation_metric(entry, interval, where)
    if entry["scheduler"].get("start_from_base"):
        _validate_start_values(entry["scheduler"]["hyperparam_mutations"], entry.get("config", {}), where)


def _validate_start_values(mutations: dict, config: dict, where: str) -> None:
    """With start_from_base, each member starts from the base config's value of every mutated
    key: it must be there and inside the key's space (PBT perturbs a choice to a neighbour
    in its list, so the start must be in the list)."""
    for key, space in mutations.items():
        kind, args = next(iter(space.items()))
        if key not in config:
            raise ConfigError(
                f"{where}: scheduler.start_from_base: config.{key} is not set, so there is no start "
                "value for it; set it or drop start_from_base"
            )
        value = config[key]
        inside = value in args if kind == "choice" else args[0] <= value <= args[1]
        if not inside:
            raise ConfigError(
                f"{where}: scheduler.start_from_base: config.{key} = {value!r} lies outside "
                f"hyperparam_mutations.{key} {space!r}"
            )


NOT_REPLAYED = ("seed",)  # what differs between members besides the mutated keys


def read_schedule(policy_file: str | pathlib.Path) -> tuple[dict[str, Any], list[tuple[int, dict[str, Any]]]]:
    """The replayed keys' values at the start and at each change (iteration, values), as Tune
    reads the policy file (the member's lineage, its last line its latest exploit);
    ConfigError where the file is missing or not a policy file."""
    path = pathlib.Path(policy_file)
    if not path.is_file():
        raise ConfigError(f"scheduler.policy_file: no such file: {path}")
    from ray.tune.schedulers import PopulationBasedTrainingReplay

    try:
        start, changes = PopulationBasedTrainingReplay._load_policy(None, str(path))
    except (ValueError, TypeError) as error:
        raise ConfigError(f"scheduler.policy_file: {path} is not a Tune PBT policy file ({error})") from None
    if not changes:
        raise ConfigError(f"scheduler.policy_file: {path} records no exploit to replay")
    configs = [start, *(config for _, config in changes)]
    keys = sorted(
        key
        for key in set().union(*configs)
        if key not in NOT_REPLAYED and any(config.get(key) != start.get(key) for config in configs)
    )
    return {key: start[key] for key in keys}, [
        (step, {key: config[key] for key in keys}) for step, config in changes
    ]


def _validate_replay(entry: dict, where: str, validate_config: Callable[[dict, str], None]) -> None:
    """A schedule replay: its policy file readable, its keys config keys, one trial."""
    check_keys(entry["scheduler"], REPLAY_KEYS, where)
    if "policy_file" not in entry["scheduler"]:
        raise ConfigError(f"{where}: 'policy_file' is required (Tune's pbt_policy_<trial>.txt)")
    try:
        start, _ = read_schedule(entry["scheduler"]["policy_file"])
    except ConfigError as error:
        raise ConfigError(f"{where}.{str(error).removeprefix('scheduler.')}") from None
    validate_config(dict(start), f"{where}.policy_file")
    if entry.get("num_samples", 1) != 1:
        raise ConfigError(f"{where}: a schedule replay trains one trial; num_samples must be 1")


def _validate_checkpoints_kept(kept: int | None, interval: Any, frequency: int, where: str) -> None:
    """An exploit restores the donor's checkpoint of the sync point when the member that
    copies it next runs. With fewer CPUs than members that can be a whole perturbation
    interval later, in which the donor writes interval / frequency more checkpoints, and
    one at each pause: Tune's num_to_keep must not delete it by then (it did, with 5 kept
    at an interval of 50: the member failed and the synchronous population waited for it)."""
    needed = int(interval // frequency) + 2 if interval and frequency else 0
    if kept is not None and kept < needed:
        raise ConfigError(
            f"{where}: checkpoint_config.num_to_keep ({kept}) must be at least scheduler."
            f"perturbation_interval / checkpoint_frequency + 2 ({needed}): a donor's checkpoint "
            "must outlive the interval in which the member that copies it may not run yet"
        )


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


def validate_scheduler(block: Any, where: str, validate_config: Callable[[dict, str], None]) -> None:
    """The `scheduler` block of a PBT experiment (tuning/pbt.py builds it)."""
    require_type(block, dict, where)
    check_keys(block, SCHEDULER_KEYS, where)
    if block.get("type", "PopulationBasedTraining") != "PopulationBasedTraining":
        raise ConfigError(
            f"{where}.type: 'PopulationBasedTraining' or {REPLAY!r} (with policy_file), got {block['type']!r}"
        )
    for key in ("metric", "hyperparam_mutations"):
        if key not in block:
            raise ConfigError(f"{where}: {key!r} is required")
    if block["metric"] not in PBT_METRICS:
        raise ConfigError(
            f"{where}.metric: no result reports {block['metric']!r}{closest(block['metric'], PBT_METRICS)}; "
            f"one of: {', '.join(PBT_METRICS)}"
        )
    if block.get("mode", "max") not in ("min", "max"):
        raise ConfigError(f"{where}.mode: must be 'min' or 'max', got {block['mode']!r}")
    for key in ("quantile_fraction", "resample_probability"):
        if key in block:
            require_type(block[key], (int, float), f"{where}.{key}")
            if not 0 <= block[key] <= (0.5 if key == "quantile_fraction" else 1):
                raise ConfigError(f"{where}.{key}: out of range, got {block[key]}")
    if "perturbation_interval" in block:
        require_type(block["perturbation_interval"], (int, float), f"{where}.perturbation_interval")
    if "start_from_base" in block:
        require_type(block["start_from_base"], bool, f"{where}.start_from_base")
    if "donor_min_explained_variance" in block:
        require_type(
            block["donor_min_explained_variance"], (int, float), f"{where}.donor_min_explained_variance"
        )
    mutations = block["hyperparam_mutations"]
    require_type(mutations, dict, f"{where}.hyperparam_mutations")
    if not mutations:
        raise ConfigError(f"{where}.hyperparam_mutations: give at least one hyperparameter")
    samples = {}
    for key, space in mutations.items():
        samples[key] = _sample_of(space, f"{where}.hyperparam_mutations.{key}")
    validate_config(samples, f"{where}.hyperparam_mutations")  # names and types of the keys


def _sample_of(space: Any, where: str) -> Any:
    """A representative value of a space spec (validating the spec on the way)."""
    require_type(space, dict, where)
    if len(space) != 1 or next(iter(space)) not in SPACE_KINDS:
        raise ConfigError(
            f"{where}: expected one of {{{', '.join(k + ': ...' for k in SPACE_KINDS)}}}, got {space!r}"
        )
    kind, args = next(iter(space.items()))
    require_type(args, list, f"{where}.{kind}")
    if kind == "choice":
        if not args:
            raise ConfigError(f"{where}.choice: give at least one value")
        return args[0]
    if len(args) != 2:
        raise ConfigError(f"{where}.{kind}: expected [low, high], got {args!r}")
    low, high = args
    for bound in args:
        require_type(bound, int if kind == "randint" else (int, float), f"{where}.{kind}")
    if not low < high or (kind == "loguniform" and low <= 0):
        raise ConfigError(f"{where}.{kind}: need 0 < low < high (loguniform) or low < high, got {args!r}")
    return low
