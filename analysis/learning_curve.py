"""Learning curves read from a run's TensorBoard event files: a CSV and a PNG.

drs curve RUN_DIR [--out DIR]
"""

import pathlib

import pandas as pd

from analysis import figures
from envs.config import EnvConfig
from tuning import run_record

TAG_PREFIX = "ray/tune/"
# Column name -> TensorBoard tag (without the ray/tune/ prefix).
CURVE_TAGS = {
    "env_steps": "env_runners/num_env_steps_sampled_lifetime",
    "episode_return_mean": "env_runners/episode_return_mean",
    "episode_return_min": "env_runners/episode_return_min",
    "episode_return_max": "env_runners/episode_return_max",
    "episode_len_mean": "env_runners/episode_len_mean",
    "success_rate": "env_runners/success_rate",
    "falling_rate": "env_runners/falling_rate",
    "mean_x_velocity": "env_runners/mean_x_velocity",
    "distance": "env_runners/distance",
    # Evaluation during training (config.evaluation_interval): the deterministic policy on
    # fixed terrain seeds; only the iterations that evaluated have a value.
    "evaluation_success_rate": "evaluation/env_runners/success_rate",
    "evaluation_success_rate_rough": "evaluation/env_runners/rough/success_rate",
    "evaluation_success_rate_flat": "evaluation/env_runners/flat/success_rate",
    "evaluation_falling_rate": "evaluation/env_runners/falling_rate",
    "evaluation_episode_return_mean": "evaluation/env_runners/episode_return_mean",
    "evaluation_distance": "evaluation/env_runners/distance",
    "evaluated_at": "drs/evaluated_at",
    "entropy": "learners/default_policy/entropy",
    "mean_kl_loss": "learners/default_policy/mean_kl_loss",
    "mean_kl_loss_last_epoch": "learners/default_policy/mean_kl_loss_last_epoch",
    "curr_kl_coeff": "learners/default_policy/curr_kl_coeff",
    "vf_loss_unclipped": "learners/default_policy/vf_loss_unclipped",
    "vf_explained_var": "learners/default_policy/vf_explained_var",  # RLlib's: the last minibatch
    "vf_explained_var_batch": "learners/default_policy/vf_explained_var_batch",  # the whole batch
    "vf_clipped_fraction": "learners/default_policy/vf_clipped_fraction",
    "entropy_slope": "drs/entropy_slope",
    "entropy_converged_at": "drs/entropy_converged_at",
    "time_this_iter_s": "time_this_iter_s",
}
REWARD_TERM_PREFIX = "env_runners/reward/"  # each term's sum per episode, as reward/<term>


def read_curves(run_dir: pathlib.Path) -> pd.DataFrame:
    """One row per training iteration of the run's trial (a directory with several trials
    is refused: their iterations would overwrite each other)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    event_files = sorted(pathlib.Path(run_dir).rglob("events.out.tfevents.*"))
    if not event_files:
        raise FileNotFoundError(f"{run_dir}: no TensorBoard event files")
    trials = sorted({path.parent for path in event_files})
    if len(trials) > 1:  # a PBT sweep, num_samples > 1: one curve per trial, never mixed
        names = ", ".join(trial.name for trial in trials[:3]) + (", ..." if len(trials) > 3 else "")
        raise ValueError(
            f"{run_dir} holds {len(trials)} trials ({names}): give one trial's directory, e.g. {trials[0]}"
        )
    columns: dict[str, dict[int, float]] = {}
    for event_file in event_files:  # a resumed trial writes a second file
        accumulator = EventAccumulator(str(event_file), size_guidance={"scalars": 0})
        accumulator.Reload()
        available = set(accumulator.Tags()["scalars"])
        terms = {
            "reward/" + tag.removeprefix(TAG_PREFIX + REWARD_TERM_PREFIX): tag.removeprefix(TAG_PREFIX)
            for tag in available
            if tag.startswith(TAG_PREFIX + REWARD_TERM_PREFIX)
        }
        for column, tag in {**CURVE_TAGS, **terms}.items():
            if TAG_PREFIX + tag in available:
                for event in accumulator.Scalars(TAG_PREFIX + tag):
                    columns.setdefault(column, {})[event.step] = event.value
    frame = pd.DataFrame(columns).sort_index()
    frame.index.name = "training_iteration"
    if "evaluated_at" in frame:  # every result carries the latest evaluation: keep its own row
        evaluations = [column for column in frame if column.startswith("evaluation_")]
        frame.loc[frame["evaluated_at"] != frame.index, evaluations] = float("nan")
    return frame


def read_training_curves(source: pathlib.Path) -> pd.DataFrame:
    """A run directory (TensorBoard event files) or the CSV `drs curve` wrote; refused
    without a single iteration (ValueError)."""
    frame = pd.read_csv(source, index_col="training_iteration") if source.is_file() else read_curves(source)
    if frame.empty or "episode_return_mean" not in frame or frame["episode_return_mean"].isna().all():
        raise ValueError(f"{source}: no training iteration with a return in it")
    return frame


def recorded_threshold(record: run_record.RunRecord | None) -> float:
    """The success threshold in the units of the returns a run logs (of the scaled reward),
    from the env_config of its run record; the default for a run without one."""
    env_config = record.experiment().env_config if record else {}
    return EnvConfig(**env_config).scaled_success_threshold


def write_curve(
    frame: pd.DataFrame, out_dir: pathlib.Path, title: str, threshold: float
) -> tuple[pathlib.Path, pathlib.Path]:
    """learning_curve.csv and learning_curve.png in `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out_dir / "learning_curve.csv", out_dir / "learning_curve.png"
    frame.to_csv(csv_path)
    figure = figures.curves_figure(frame, title, threshold)
    figures.save(figure, out_dir, "learning_curve", suffixes=(".png",))
    return csv_path, png_path


def export(
    run_dir: pathlib.Path, out_dir: pathlib.Path, title: str | None = None
) -> tuple[pathlib.Path, pathlib.Path]:
    """`drs curve`: the run's learning curve, from its TensorBoard data."""
    threshold = recorded_threshold(run_record.RunRecord.read(str(run_dir)))
    return write_curve(read_curves(run_dir), out_dir, title or pathlib.Path(run_dir).name, threshold)
