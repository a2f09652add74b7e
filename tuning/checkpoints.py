"""Which of a trial's checkpoint directories can be restored: a process killed while
saving leaves a directory with files missing or cut short, and Tune's experiment state,
written every few seconds, may name an older checkpoint than the newest complete one."""

import json
import pathlib
import pickle
from typing import Any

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


def location_of(checkpoint: Any) -> str:
    """Where a Tune Checkpoint is, as the user gives it: a path, or a URI (Tune keeps the
    path on its filesystem without the scheme: bucket/runs/...)."""
    import pyarrow.fs

    if isinstance(checkpoint.filesystem, pyarrow.fs.LocalFileSystem):
        return checkpoint.path
    return f"{checkpoint.filesystem.type_name}://{checkpoint.path}"
