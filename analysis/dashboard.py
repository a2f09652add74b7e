"""Committed learning curves as TensorBoard runs:

    drs tensorboard results/ --out runs/tensorboard
    tensorboard --logdir runs/tensorboard

Each learning_curve.csv (results/<row>/, or a directory that holds one) becomes the run
<row> in DIR, with the tags a live training writes (ray/tune/<result key>, from
analysis/learning_curve.py's CURVE_TAGS), the main curves over env steps, and the
dashboard layout of tuning/loggers.py. Rows and seeds overlay as TensorBoard's runs.
"""

import math
import pathlib

import pandas as pd

from analysis.learning_curve import CURVE_TAGS, REWARD_TERM_PREFIX
from tuning.loggers import ENV_STEP_CURVES, LAYOUT, TAG_PREFIX

CURVE_FILE = "learning_curve.csv"


def curve_files(sources: list[pathlib.Path]) -> list[pathlib.Path]:
    """The learning curves in `sources`: a directory's own, else its rows' (one level down)."""
    found = []
    for source in sources:
        own = source / CURVE_FILE
        rows = [own] if own.is_file() else sorted(source.glob(f"*/{CURVE_FILE}"))
        if not rows:
            raise FileNotFoundError(f"{source}: no {CURVE_FILE} in it or in its subdirectories")
        found += rows
    names = [path.parent.name for path in found]
    if len(set(names)) < len(names):
        raise ValueError(f"two learning curves of one name: {sorted(n for n in names if names.count(n) > 1)}")
    return found


def _tag(column: str) -> str | None:
    if column in CURVE_TAGS:
        return TAG_PREFIX + CURVE_TAGS[column]
    if column.startswith("reward/"):
        return TAG_PREFIX + REWARD_TERM_PREFIX + column.removeprefix("reward/")
    return None


def write_run(curve: pathlib.Path, out: pathlib.Path) -> int:
    """One TensorBoard run from a learning curve; returns the number of scalars written.
    Event files already in `out` are replaced (TensorBoard would draw both)."""
    from tensorboardX import SummaryWriter

    frame = pd.read_csv(curve, index_col="training_iteration")
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("events.out.tfevents.*"):
        old.unlink()
    written = 0
    with SummaryWriter(str(out)) as writer:
        writer.add_custom_scalars(LAYOUT)
        for column in frame:
            tag = _tag(column)
            for iteration, value in frame[column].items() if tag else ():
                if math.isfinite(value):
                    writer.add_scalar(tag, value, global_step=int(iteration))
                    written += 1
        if "env_steps" in frame:
            for name in ENV_STEP_CURVES:
                if name in frame:
                    for steps, value in zip(frame["env_steps"], frame[name]):
                        if math.isfinite(value) and math.isfinite(steps):
                            writer.add_scalar(f"env_steps/{name}", value, global_step=int(steps))
                            written += 1
    return written


def write_runs(sources: list[pathlib.Path], out: pathlib.Path) -> list[pathlib.Path]:
    """`drs tensorboard`: every learning curve in `sources` as a run in `out`."""
    curves = curve_files(sources)
    runs = []
    for number, curve in enumerate(curves, 1):
        run = out / curve.parent.name
        scalars = write_run(curve, run)
        print(f"drs: [{number}/{len(curves)}] {run}: {scalars} scalars", flush=True)
        runs.append(run)
    return runs
