"""A run's results laid out as the repository commits them, one directory per row:

    drs publish RUN_DIR --out results/ROW [--checkpoint-only] [--episodes 100] [--workers N]

    results/<row>/checkpoint_NNNNNN/    the run's newest complete checkpoint (older ones removed)
    results/<row>/drs_run.yaml          the run record: which sessions trained which iterations
    results/<row>/learning_curve.csv    and .png (`drs curve`)
  and, unless --checkpoint-only (a run still training, committed at the end of a session):
    results/<row>/evaluation/           `drs evaluate`: 100 rough + 100 flat episodes
    results/<row>/figures/*.png         `drs plot training`, `test`, `episode` (rough, seed 1000)
    results/<row>/rough_seed1000.mp4    `drs render` of that episode

The evaluation runs on the copied checkpoint, so evaluation.yaml names the committed path.
A run restored from a checkpoint (`drs run --restore results/<row>/checkpoint_*`) logs
only its own iterations and sessions: the row's earlier curve and sessions stay before them.
A newer checkpoint replaces the older one and removes what was made from it. A directory
that already holds another experiment's or seed's results is refused.
"""

import pathlib
import shutil
from collections.abc import Callable

import pandas as pd

from analysis import evaluation, figures
from analysis.learning_curve import export as export_curve
from analysis.video import render
from tuning import checkpoints, run_record
from tuning.experiment import RESTORE_KEY

EPISODE_TERRAIN, EPISODE_SEED = "rough", evaluation.EVALUATION_SEED  # the figures' and video's episode
EVALUATION_DIR, FIGURES_DIR = "evaluation", "figures"
VIDEO = f"{EPISODE_TERRAIN}_seed{EPISODE_SEED}.mp4"


def trial_of(run_dir: pathlib.Path) -> pathlib.Path:
    """The one trial of a single-experiment run (a PBT sweep has several: `drs pbt-report`)."""
    trials = sorted(p for p in run_dir.glob("*") if p.is_dir() and (p / "params.json").is_file())
    if len(trials) != 1:
        found = "no trial" if not trials else f"{len(trials)} trials"
        raise ValueError(f"{run_dir}: {found}; drs publish takes a run of one trial")
    return trials[0]


def _identity(record: dict) -> tuple[str, object]:
    return run_record.experiment_name(record), record.get("seed")


def check_destination(run: dict, out: pathlib.Path) -> None:
    """Refuse to mix two runs' results in one directory."""
    existing = out / run_record.RUN_RECORD_FILE
    if existing.is_file():
        (name, seed), (old_name, old_seed) = _identity(run), _identity(run_record.read(str(out)))
        if (name, seed) != (old_name, old_seed):
            raise ValueError(
                f"{out} holds {old_name} (seed {old_seed}); this run is {name} (seed {seed}): "
                "choose another --out"
            )


def continued_record(record: dict, out: pathlib.Path) -> dict | None:
    """The record in `out` (the same experiment and seed, check_destination) if this run
    continues it: a run restored from a checkpoint (`drs run --restore`, or `drs resume`
    when Tune's state was lost) logs only the iterations and sessions after it."""
    restored = record["experiment"].get("config", {}).get("learner_config_dict", {}).get(RESTORE_KEY)
    return run_record.read(str(out)) if restored else None


def merged_record(record: dict, earlier: dict) -> dict:
    """The run's record with the sessions of the row it continues before its own (by start
    time, each once: publishing the same run again changes nothing)."""
    sessions = {session["started"]: session for session in earlier.get("sessions", [])}
    sessions.update({session["started"]: session for session in record.get("sessions", [])})
    return {**record, "sessions": [sessions[started] for started in sorted(sessions)]}


def copy_checkpoint(checkpoint: pathlib.Path, out: pathlib.Path) -> pathlib.Path:
    """Copy beside, then rename into place. The older checkpoints of `out` are removed, and
    with them the evaluation, figures and video made from them."""
    target = out / checkpoint.name
    partial = out / f".{checkpoint.name}.partial"
    shutil.rmtree(partial, ignore_errors=True)
    shutil.copytree(checkpoint, partial)
    shutil.rmtree(target, ignore_errors=True)
    partial.rename(target)
    older = [path for path in out.glob("checkpoint_*") if path != target]
    if older:
        for path in (*older, out / EVALUATION_DIR, out / FIGURES_DIR):
            shutil.rmtree(path, ignore_errors=True)
        (out / VIDEO).unlink(missing_ok=True)
    return target


def publish(
    run_dir: pathlib.Path,
    out: pathlib.Path,
    checkpoint_only: bool = False,
    episodes: int = 100,
    workers: int = 1,
    say: Callable[[str], None] = print,
) -> list[pathlib.Path]:
    """Lay out `run_dir`'s results in `out` (see the module docstring); the paths written."""
    run_dir, out = run_dir.resolve(), out.resolve()
    record = run_record.read(str(run_dir))
    if record is None:
        raise FileNotFoundError(f"{run_dir}: no {run_record.RUN_RECORD_FILE}; not a drs run directory")
    trial = trial_of(run_dir)
    checkpoint, _ = checkpoints.newest_complete(trial)
    if checkpoint is None:
        raise FileNotFoundError(f"{trial}: no complete checkpoint")
    check_destination(record, out)
    out.mkdir(parents=True, exist_ok=True)
    earlier = continued_record(record, out)
    curve = out / "learning_curve.csv"
    earlier_curve = (
        pd.read_csv(curve, index_col="training_iteration") if earlier and curve.is_file() else None
    )

    copied = copy_checkpoint(checkpoint, out)
    iteration = checkpoints.training_iteration(copied)
    published = merged_record(record, earlier) if earlier else record
    run_record.write(str(out), published)
    paths = [copied, out / run_record.RUN_RECORD_FILE]
    paths += export_curve(run_dir, out, title=out.name, earlier=earlier_curve)
    sessions = len(published.get("sessions", []))
    say(f"drs: {out}: {copied.name} (iteration {iteration}), record of {sessions} sessions, learning curve")
    if checkpoint_only:
        return paths

    say(f"drs: {out}: evaluating {episodes} episodes per terrain")
    results = evaluation.write(copied, out / EVALUATION_DIR, episodes=episodes, workers=workers)
    figure_dir = out / FIGURES_DIR
    curves = pd.read_csv(curve, index_col="training_iteration")
    paths += results
    paths += figures.save(figures.training_figure(curves, out.name), figure_dir, "training", (".png",))
    episode_table = pd.read_csv(out / EVALUATION_DIR / "episodes.csv")
    paths += figures.save(
        figures.evaluation_figure(episode_table, str(out / EVALUATION_DIR)), figure_dir, "test", (".png",)
    )
    video = out / VIDEO
    episode = render(copied, video, EPISODE_TERRAIN, EPISODE_SEED)  # its data draws the figures too
    title = f"{copied.name}, {EPISODE_TERRAIN} seed {EPISODE_SEED} ({episode.steps} steps)"
    paths += [video, *figures.episode_figures(episode, title, figure_dir, (".png",))]
    say(f"drs: {out}: evaluation, figures, {video.name}")
    return paths
