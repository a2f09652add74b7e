"""What a checkpoint directory is: whether it can be restored (a process killed while
saving leaves one with files missing or cut short, and Tune's experiment state, written
every few seconds, may name an older checkpoint than the newest complete one), its
training iteration, where its policy network is, and the config and env it was trained
with (older checkpoints' defaults included)."""

import json
import pathlib
import pickle
from typing import Any

from tuning import run_record

# What every RLlib (new API stack) algorithm checkpoint of this project holds.
REQUIRED_FILES = (
    "rllib_checkpoint.json",
    "algorithm_state.pkl",
    "class_and_ctor_args.pkl",
    "learner_group/learner/state.pkl",
    "learner_group/learner/rl_module/default_policy/module_state.pkl",
)


def is_complete(checkpoint: pathlib.Path) -> bool:
    """Every required file there, and every JSON and pickle file in it readable to the end."""
    if not all((checkpoint / name).is_file() for name in REQUIRED_FILES):
        return False
    try:
        for path in checkpoint.rglob("*"):
            if path.suffix == ".json":
                json.loads(path.read_text())
            elif path.suffix == ".pkl":
                with path.open("rb") as handle:
                    pickle.load(handle)
    except Exception:
        return False
    return True


def training_iteration(checkpoint: pathlib.Path) -> int:
    with (checkpoint / "algorithm_state.pkl").open("rb") as handle:
        return int(pickle.load(handle)["training_iteration"])


def newest_complete(trial_dir: pathlib.Path) -> tuple[pathlib.Path | None, list[pathlib.Path]]:
    """The newest complete checkpoint of a trial and the newer ones that are not."""
    damaged = []
    for checkpoint in sorted(trial_dir.glob("checkpoint_*"), reverse=True):
        if checkpoint.is_dir() and is_complete(checkpoint):
            return checkpoint, damaged
        damaged.append(checkpoint)
    return None, damaged


def module_path(checkpoint: pathlib.Path) -> pathlib.Path:
    """Where a checkpoint holds its policy network."""
    return checkpoint / "learner_group" / "learner" / "rl_module" / "default_policy"


def validate_checkpoint(checkpoint: pathlib.Path) -> None:
    """One line for what is not a checkpoint, or one that a kill or a copy cut short."""
    if not (checkpoint / "class_and_ctor_args.pkl").is_file() or not module_path(checkpoint).is_dir():
        raise FileNotFoundError(
            f"{checkpoint}: not an RLlib checkpoint (no learner_group/.../default_policy)"
        )
    if not is_complete(checkpoint):
        raise FileNotFoundError(f"{checkpoint}: a damaged checkpoint (files missing or cut short)")


def checkpoint_config(checkpoint: pathlib.Path) -> dict[str, Any]:
    """The algorithm config (RLlib's config-dict names) the checkpoint was built with."""
    with open(checkpoint / "class_and_ctor_args.pkl", "rb") as handle:
        args, kwargs = pickle.load(handle)["ctor_args_and_kwargs"]
    config = args[0] if args else kwargs["config"]
    return dict(config) if isinstance(config, dict) else config.to_dict()


# Env parameters whose default changed after checkpoints were committed, with the value
# those checkpoints were trained under: a checkpoint whose env_config does not name the
# parameter is evaluated, rendered and continued as it was trained.
DEFAULTS_OF_OLDER_CHECKPOINTS = {"joint_acceleration_unit": "per_second"}


def checkpoint_env_config(checkpoint: pathlib.Path) -> dict[str, Any]:
    """The env_config the checkpoint was trained with: from its run record, or for a
    checkpoint without one from the algorithm config RLlib pickled into it."""
    record = run_record.RunRecord.of_checkpoint(checkpoint)
    if record is not None:
        trained = record.experiment().env_config
    else:
        trained = checkpoint_config(checkpoint)["env_config"]
    return {**DEFAULTS_OF_OLDER_CHECKPOINTS, **trained}
