"""A run's results laid out as the repository commits them, one directory per row:

    drs publish RUN_DIR --out results/ROW [--checkpoint-only] [--episodes 100] [--workers N]

    results/<row>/checkpoint_NNNNNN/    the run's newest complete checkpoint (the old one removed)
    results/<row>/drs_run.yaml          the run record: which sessions trained which iterations
    results/<row>/learning_curve.csv    and .png (`drs curve`), up to the checkpoint's iteration
  and, unless --checkpoint-only (a run still training, committed at the end of a session):
    results/<row>/evaluation/           `drs evaluate`: 100 rough + 100 flat episodes
    results/<row>/figures/*.png         `drs plot training`, `test`, `episode` and `gait` (rough, seed 1000)
    results/<row>/rough_seed1000.mp4    `drs render` of that episode

The evaluation runs on the copied checkpoint, so evaluation.yaml names the committed path.
A different checkpoint replaces the row's and removes what was made from it; one of an
earlier iteration than the row's is refused, and so is a directory that holds another
experiment's or seed's results. A run restored from a checkpoint (`drs run --restore
results/<row>/checkpoint_*`, or `drs resume` continuing as a new run) logs only its own
iterations and sessions: those of the runs it continues are kept before them.
"""

import pathlib
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import pandas as pd

from analysis import episode_figures, evaluation, figures
from analysis.learning_curve import read_curves, recorded_threshold, write_curve
from analysis.protocol import EPISODES_PER_TERRAIN, EVALUATION_SEED
from analysis.video import render
from tuning import checkpoints, run_record
from tuning.run_record import RunRecord

EPISODE_TERRAIN, EPISODE_SEED = "rough", EVALUATION_SEED  # the figures' and video's episode
EVALUATION_DIR, FIGURES_DIR, CURVE_FILE = "evaluation", "figures", "learning_curve.csv"
VIDEO = f"{EPISODE_TERRAIN}_seed{EPISODE_SEED}.mp4"
PARTIAL = ".partial"  # suffix of what is being copied into place
MAX_LINEAGE = 20  # restores followed back from a run, at most


@dataclass
class History:
    """What the runs a restored run continues trained: their sessions and curve rows."""

    sessions: list[dict] = field(default_factory=list)
    curve: pd.DataFrame | None = None
    missing: str | None = None  # a restore origin that is not on this machine


def trial_of(run_dir: pathlib.Path) -> pathlib.Path:
    """The one trial of a single-experiment run (a PBT sweep has several: `drs pbt-report`)."""
    trials = sorted(p for p in run_dir.glob("*") if p.is_dir() and (p / "params.json").is_file())
    if len(trials) != 1:
        found = "no trial" if not trials else f"{len(trials)} trials"
        raise ValueError(f"{run_dir}: {found}; drs publish takes a run of one trial")
    return trials[0]


def _identity(record: RunRecord) -> tuple[str, object]:
    return record.experiment_name, record.seed


def check_destination(record: RunRecord, run_dir: pathlib.Path, out: pathlib.Path) -> None:
    """Refuse to mix two runs' results in one directory, or to write into the run."""
    if out == run_dir or run_dir in out.parents or out in run_dir.parents:
        raise ValueError(f"--out {out}: inside the run directory or around it; choose results/<row>")
    existing = RunRecord.read(str(out))
    if existing and _identity(existing) != _identity(record):
        (name, seed), (old_name, old_seed) = _identity(record), _identity(existing)
        raise ValueError(
            f"{out} holds {old_name} (seed {old_seed}); this run is {name} (seed {seed}): "
            "choose another --out"
        )


def same_checkpoint(a: pathlib.Path, b: pathlib.Path) -> bool:
    return all((a / name).read_bytes() == (b / name).read_bytes() for name in checkpoints.REQUIRED_FILES)


def history(record: RunRecord, out: pathlib.Path, depth: int = 0) -> History:
    """The sessions and curve of what this run continues, followed back through restores:
    a checkpoint of `out` (its record and curve hold everything before), or of another run
    or results directory (its own record and curve, and what it continued in turn)."""
    restored = record.restored_from
    if restored is None or depth > MAX_LINEAGE:
        return History()
    origin = pathlib.Path(restored)
    if out in origin.parents or (not origin.exists() and origin.parent.name == out.name):
        # The row itself (here, or a clone of it elsewhere: results/<row>/checkpoint_*).
        earlier = RunRecord.read(str(out))
        curve = out / CURVE_FILE
        return History(
            list(earlier.sessions) if earlier else [],
            pd.read_csv(curve, index_col="training_iteration") if curve.is_file() else None,
        )
    record_path = run_record.record_path_of(origin) if origin.is_dir() else None
    if record_path is None:
        return History(missing=restored)
    directory = record_path.parent
    origin_record = RunRecord.read(str(directory))
    own_curve = (
        pd.read_csv(directory / CURVE_FILE, index_col="training_iteration")
        if (directory / CURVE_FILE).is_file()
        else read_curves(directory)
    )
    before = history(origin_record, out, depth + 1)
    return History(
        [*before.sessions, *origin_record.sessions],
        _joined(before.curve, own_curve.loc[: checkpoints.training_iteration(origin)]),
        before.missing,
    )


def _joined(earlier: pd.DataFrame | None, later: pd.DataFrame) -> pd.DataFrame:
    """`later`, preceded by the rows of `earlier` before its first iteration."""
    if earlier is None or later.empty:
        return later if earlier is None else pd.concat([earlier, later])
    return pd.concat([earlier[earlier.index < later.index.min()], later])


def published_record(record: RunRecord, earlier: list[dict], iteration: int) -> RunRecord:
    """The run's record with the sessions it continues before its own (by start time, each
    once, so that publishing again changes nothing). A session still open (the run is
    training) is marked as reaching the published checkpoint's iteration so far."""
    by_start = {session.get("started", ""): dict(session) for session in [*earlier, *record.sessions]}
    sessions = [by_start[started] for started in sorted(by_start)]
    if sessions and sessions[-1].get("ended") is None:
        sessions[-1]["iterations_reached"] = iteration
        sessions[-1]["in_progress_when_published"] = True
    return replace(record, sessions=tuple(sessions))


def put_checkpoint(checkpoint: pathlib.Path, out: pathlib.Path) -> tuple[pathlib.Path, list[pathlib.Path]]:
    """Copy beside, then rename into place; returns it and what is to go once the record
    and curve match it (the row's other checkpoints)."""
    target, partial = out / checkpoint.name, out / f".{checkpoint.name}{PARTIAL}"
    shutil.rmtree(partial, ignore_errors=True)
    shutil.copytree(checkpoint, partial)
    replaced = out / f".{checkpoint.name}.replaced"
    if target.exists():
        shutil.rmtree(replaced, ignore_errors=True)
        target.rename(replaced)
    partial.rename(target)
    return target, [path for path in out.glob("checkpoint_*") if path != target] + [replaced]


def publish(
    run_dir: pathlib.Path,
    out: pathlib.Path,
    checkpoint_only: bool = False,
    episodes: int = EPISODES_PER_TERRAIN,
    workers: int = 1,
    say: Callable[[str], None] = print,
) -> list[pathlib.Path]:
    """Lay out `run_dir`'s results in `out` (see the module docstring); the paths written."""
    run_dir, out = run_dir.resolve(), out.resolve()
    record = RunRecord.read(str(run_dir))
    if record is None:
        raise FileNotFoundError(f"{run_dir}: no {run_record.RUN_RECORD_FILE}; not a drs run directory")
    trial = trial_of(run_dir)
    checkpoint, _ = checkpoints.newest_complete(trial)
    if checkpoint is None:
        raise FileNotFoundError(f"{trial}: no complete checkpoint")
    check_destination(record, run_dir, out)
    iteration = checkpoints.training_iteration(checkpoint)
    previous, _ = checkpoints.newest_complete(out)
    if previous is not None and checkpoints.training_iteration(previous) > iteration:
        raise ValueError(
            f"{out} holds iteration {checkpoints.training_iteration(previous)} ({previous.name}); this "
            f"run's newest checkpoint is iteration {iteration}: remove {previous} first to go back"
        )
    changed = (
        previous is None or previous.name != checkpoint.name or not same_checkpoint(previous, checkpoint)
    )
    earlier = history(record, out)
    curve = _joined(earlier.curve, read_curves(run_dir)).loc[:iteration]

    out.mkdir(parents=True, exist_ok=True)
    for leftover in out.glob(".checkpoint_*"):  # of a publish that was interrupted
        shutil.rmtree(leftover)
    copied, superseded = put_checkpoint(checkpoint, out)
    published = published_record(record, earlier.sessions, iteration)
    published.write(str(out))
    threshold = recorded_threshold(record)
    paths = [copied, out / run_record.RUN_RECORD_FILE, *write_curve(curve, out, out.name, threshold)]
    if changed:  # what the old checkpoint made goes with it
        superseded += [out / EVALUATION_DIR, out / FIGURES_DIR, out / VIDEO]
    for path in superseded:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
    sessions = len(published.sessions)
    say(
        f"drs: {out}: {copied.name} (iteration {iteration}), record of {sessions} "
        f"session{'s' if sessions != 1 else ''}, learning curve of {len(curve)} iterations"
    )
    if earlier.missing:
        say(f"drs: warning: restored from {earlier.missing}, not here: the record and curve start after it")
    elif len(curve) and len(curve) != curve.index.max() - curve.index.min() + 1:
        say(
            f"drs: warning: the learning curve has {len(curve)} of iterations {curve.index.min()}-{iteration}"
        )
    if checkpoint_only:
        return paths

    say(f"drs: {out}: evaluating {episodes} episodes per terrain")
    paths += evaluation.write(copied, out / EVALUATION_DIR, episodes=episodes, workers=workers)
    figure_dir = out / FIGURES_DIR
    training = figures.training_figure(curve, out.name, threshold)
    paths += figures.save(training, figure_dir, "training", (".png",))
    episode_table = pd.read_csv(out / EVALUATION_DIR / "episodes.csv")
    evaluated = evaluation.EvaluationRecord.read(
        out / EVALUATION_DIR
    ).threshold  # as `drs plot test` reads it
    test_figure = figures.evaluation_figure(
        episode_table, evaluation.evaluation_title(out / EVALUATION_DIR), evaluated
    )
    paths += figures.save(test_figure, figure_dir, "test", (".png",))
    episode = render(copied, out / VIDEO, EPISODE_TERRAIN, EPISODE_SEED)  # its data draws the figures too
    title = f"{copied.name}, {EPISODE_TERRAIN} seed {EPISODE_SEED} ({episode.steps} steps)"
    paths += [out / VIDEO, *episode_figures.episode_figures(episode, title, figure_dir, (".png",))]
    paths += figures.save(episode_figures.gait_figure(episode, title), figure_dir, "gait", (".png",))
    say(f"drs: {out}: evaluation, figures, {VIDEO}")
    return paths
