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
    Event files already in `out` are replaced (TensorBoard would draw both). One event per
    iteration holds all of its scalars (one per scalar took 8 s for a 1000-iteration row)."""
    from tensorboardX import SummaryWriter
    from tensorboardX.proto.summary_pb2 import Summary

    frame = pd.read_csv(curve, index_col="training_iteration")
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("events.out.tfevents.*"):
        old.unlink()
    tags = {column: _tag(column) for column in frame if _tag(column)}
    written = 0
    with SummaryWriter(str(out)) as writer:
        writer.add_custom_scalars(LAYOUT)
        events = writer._get_file_writer()

        def add(step: int, values: dict[str, float]) -> int:
            finite = [Summary.Value(tag=t, simple_value=v) for t, v in values.items() if math.isfinite(v)]
            if finite:
                events.add_summary(Summary(value=finite), global_step=step)
            return len(finite)

        for iteration, row in frame.iterrows():
            written += add(int(iteration), {tag: float(row[column]) for column, tag in tags.items()})
            steps = row.get("env_steps", float("nan"))
            if math.isfinite(steps):
                curves = {f"env_steps/{name}": float(row[name]) for name in ENV_STEP_CURVES if name in frame}
                written += add(int(steps), curves)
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
