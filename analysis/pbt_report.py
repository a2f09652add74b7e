"""Report of a PBT sweep (section 4.4, figure 4.15): every member's score (the sweep's
own `scheduler.metric`, named in words with the reward scale) over time with its exploits
marked in its colour, each mutated hyperparameter's schedule per member, the perturbation
history, and the best member's hyperparameters as a YAML fragment for an experiment
file's `config:`.

    drs pbt-report RUN_DIR [--out DIR]
"""

import json
import pathlib
from dataclasses import dataclass

import pandas as pd
import yaml

from tuning import run_record

DEFAULT_METRIC = "env_runners/episode_return_mean"
# A metric's words on an axis; "{scale}" is the run's reward scale.
METRIC_WORDS = {
    "env_runners/episode_return_mean": "training return (stochastic policy, last 100), reward x {scale}",
    "evaluation/env_runners/episode_return_mean": "evaluation return (deterministic), reward x {scale}",
    "env_runners/success_rate": "training success rate (stochastic policy, last 100)",
    "evaluation/env_runners/success_rate": "evaluation success rate (deterministic, 20 fixed worlds)",
}
LOG_SCALE_KINDS = ("loguniform",)


@dataclass(frozen=True)
class Exploit:
    target: str  # index of the trial that was replaced
    donor: str  # index of the trial it cloned
    target_iteration: int
    donor_iteration: int
    donor_config: dict
    new_config: dict

    @classmethod
    def from_log_line(cls, line: str) -> "Exploit":
        """A line of Tune's pbt_global.txt: [target tag, donor tag, target iteration,
        donor iteration, donor config, new config]; a tag starts with the trial index."""
        target, donor, target_iteration, donor_iteration, donor_config, new_config = json.loads(line)
        return cls(
            target.split("_")[0],
            donor.split("_")[0],
            target_iteration,
            donor_iteration,
            donor_config,
            new_config,
        )


def trial_index(trial_id: str) -> str:
    """Tune's trial ids end in the trial's index: 04cb3_00001 -> "1"."""
    return str(int(trial_id.rsplit("_", 1)[1]))


def _flat(row: dict, key: str):
    value = row
    for part in key.split("/"):
        value = value.get(part) if isinstance(value, dict) else None
    return value


def read_trials(run_dir: pathlib.Path, metric: str = DEFAULT_METRIC) -> pd.DataFrame:
    """One row per reported result of every trial, in the order they were reported."""
    rows = []
    for result_file in sorted(run_dir.glob("*/result.json")):
        for order, line in enumerate(result_file.read_text().splitlines()):
            result = json.loads(line)
            rows.append(
                {
                    "trial": trial_index(result["trial_id"]),
                    "order": order,
                    "training_iteration": result["training_iteration"],
                    "time_total_s": result.get("time_total_s"),
                    "metric": _flat(result, metric),
                    "evaluated": (result.get("drs") or {}).get("evaluated_at")
                    == result["training_iteration"],
                    "config": result.get("config", {}),
                }
            )
    if not rows:
        raise FileNotFoundError(f"{run_dir}: no trial results (*/result.json)")
    return pd.DataFrame(rows)


def read_exploits(run_dir: pathlib.Path) -> list[Exploit]:
    path = run_dir / "pbt_global.txt"
    if not path.exists():
        return []
    return [Exploit.from_log_line(line) for line in path.read_text().splitlines() if line.strip()]


def _scheduler(run_dir: pathlib.Path) -> tuple[dict, dict]:
    """The sweep's scheduler block and its experiment entry, from the run record."""
    record = run_record.RunRecord.read(str(run_dir.resolve()))
    if record is None:
        raise FileNotFoundError(f"{run_dir}: no {run_record.RUN_RECORD_FILE} (not a drs run directory)")
    scheduler = record.entry.get("scheduler")
    if not scheduler:
        raise ValueError(f"{run_dir}: not a PBT run (experiment {record.name!r} has no scheduler)")
    return scheduler, record.entry


def mutated_keys(run_dir: pathlib.Path) -> list[str]:
    return list(_scheduler(run_dir)[0]["hyperparam_mutations"])


def metric_words(metric: str, reward_scale: float) -> str:
    return METRIC_WORDS.get(metric, metric).format(scale=f"{reward_scale:g}")


def first_result_after(trials: pd.DataFrame, exploit: Exploit, keys: list[str]) -> pd.Series | None:
    """The target trial's first result under the exploit's new config. (The iterations in
    Tune's log are the trials' last results when it was written, which under synchronous
    PBT can lag the checkpoint the target restarts from.)"""
    rows = trials[trials["trial"] == exploit.target].sort_values("order")
    for _, row in rows.iterrows():
        if all(row["config"].get(key) == exploit.new_config.get(key) for key in keys):
            return row
    return None


def perturbation_table(trials: pd.DataFrame, exploits: list[Exploit], keys: list[str]) -> pd.DataFrame:
    rows = []
    for e in exploits:
        restart = first_result_after(trials, e, keys)
        # No result under the new config: exploited again (synchronous PBT) before training.
        row = {
            "target": e.target,
            "donor": e.donor,
            "trained": restart is not None,
            "restarted_at_iteration": None if restart is None else restart["training_iteration"],
        }
        for key in keys:
            row[f"{key} (donor)"] = e.donor_config.get(key)
            row[f"{key} (new)"] = e.new_config.get(key)
        rows.append(row)
    return pd.DataFrame(rows)


def best_trial(trials: pd.DataFrame) -> pd.Series:
    """The trial whose last reported metric is highest."""
    last = trials.sort_values("order").groupby("trial").tail(1).dropna(subset=["metric"])
    if last.empty:
        raise ValueError("no trial reported the metric yet")
    return last.loc[last["metric"].idxmax()]


def _stretches(rows: pd.DataFrame) -> list[pd.DataFrame]:
    """A member's results in the order reported, cut where an exploit restarted it at its
    donor's iteration (the iteration does not grow): each stretch is drawn apart."""
    rows = rows.sort_values("order")
    stretch = (rows["training_iteration"].diff().fillna(1) <= 0).cumsum()
    return [segment for _, segment in rows.groupby(stretch)]


def score_axis_floor(scored: pd.DataFrame) -> float | None:
    """Where to cut the score axis so that the second half of the run, where the members
    differ by tens of points, is not flattened by the first iterations' scores (thousands
    below): under the second half's lowest score by a tenth of its range, None where the
    whole run spans less than five times what is left."""
    late = scored.loc[scored["training_iteration"] > scored["training_iteration"].max() / 2, "metric"]
    if late.empty:
        return None
    floor = late.min() - 0.1 * max(late.max() - late.min(), 1.0)
    return floor if scored["metric"].min() < floor - 4 * (late.max() - floor) else None


def plot(
    trials: pd.DataFrame,
    exploits: list[Exploit],
    keys: list[str],
    path: pathlib.Path,
    label: str,
    log_keys: tuple[str, ...] = (),
) -> None:
    """(a) every member's score, an exploit as a triangle in the replaced member's colour
    at its restart; below, one panel per mutated hyperparameter: each member's value over
    iterations (log axis for log-uniform spaces)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = min(4, max(1, len(keys)))
    rows_of_panels = -(-len(keys) // columns)
    figure = plt.figure(figsize=(14, 4.5 + 2.4 * rows_of_panels))
    grid = figure.add_gridspec(1 + rows_of_panels, columns, height_ratios=[2.2] + [1] * rows_of_panels)
    axis = figure.add_subplot(grid[0, :])
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colour_of = {
        trial: colours[i % len(colours)] for i, trial in enumerate(sorted(trials["trial"].unique(), key=int))
    }
    scored = trials[trials["evaluated"]] if trials["evaluated"].any() else trials
    for trial, rows in scored.groupby("trial", sort=True):
        for number, segment in enumerate(_stretches(rows)):
            axis.plot(
                segment["training_iteration"],
                segment["metric"],
                color=colour_of[trial],
                linewidth=1.2,
                marker="." if len(segment) < 40 else None,
                label=f"member {trial}" if number == 0 else None,
            )
    restarts = [(e, first_result_after(trials, e, keys)) for e in exploits]
    for exploit, restart in restarts:
        if restart is not None:
            axis.scatter(
                restart["training_iteration"],
                restart["metric"],
                marker="v",
                color=colour_of[exploit.target],
                edgecolor="black",
                zorder=3,
                s=40,
            )
    axis.scatter(
        [], [], marker="v", color="white", edgecolor="black", label="exploit (replaced member's colour)"
    )
    axis.set(xlabel="training iteration", ylabel=label.split(", reward")[0])
    cut = score_axis_floor(scored)
    if cut is not None:
        axis.set_ylim(bottom=cut)
    cut_words = f"; axis cut at {cut:.0f} (lowest {scored['metric'].min():.0f})" if cut is not None else ""
    axis.set_title(f"(a) PBT: {label}; triangles: a member restarted from a donor{cut_words}", fontsize=10)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8, ncol=3)
    for index, key in enumerate(keys):
        panel = figure.add_subplot(grid[1 + index // columns, index % columns], sharex=axis)
        for trial, rows in trials.groupby("trial", sort=True):
            for segment in _stretches(rows):
                values = segment["config"].map(lambda config, key=key: config.get(key))
                panel.step(
                    segment["training_iteration"], values, where="post", color=colour_of[trial], linewidth=1
                )
        if key in log_keys:
            panel.set_yscale("log")
        panel.set_title(f"({chr(ord('b') + index)}) {key}", fontsize=9)
        panel.grid(alpha=0.3)
        if index // columns == rows_of_panels - 1:
            panel.set_xlabel("training iteration")
    figure.tight_layout()
    for suffix in (".png", ".pdf"):
        figure.savefig(path.with_suffix(suffix), dpi=110)
    plt.close(figure)


def report(run_dir: pathlib.Path, out_dir: pathlib.Path, metric: str | None = None) -> list[pathlib.Path]:
    """The figure, the perturbation table and the best member's fragment; the score is the
    sweep's own scheduler.metric unless `metric` names another."""
    run_dir = pathlib.Path(run_dir)
    scheduler, entry = _scheduler(run_dir)
    keys = list(scheduler["hyperparam_mutations"])
    metric = metric or scheduler.get("metric", DEFAULT_METRIC)
    trials, exploits = read_trials(run_dir, metric), read_exploits(run_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figure_path = out_dir / "pbt_returns.png"
    scale = float(entry.get("config", {}).get("env_config", {}).get("reward_scale", 1.0))
    log_keys = tuple(
        k for k, space in scheduler["hyperparam_mutations"].items() if next(iter(space)) in LOG_SCALE_KINDS
    )
    plot(trials, exploits, keys, figure_path, metric_words(metric, scale), log_keys)
    table = perturbation_table(trials, exploits, keys)
    table.to_csv(out_dir / "pbt_perturbations.csv", index=False)
    best = best_trial(trials)
    fragment = {key: best["config"][key] for key in keys}
    header = (
        f"# Best PBT trial {best['trial']} of {run_dir.name}: {metric} = {best['metric']:.2f} at iteration "
        f"{best['training_iteration']}.\n# Paste under an experiment's `config:`.\n"
    )
    best_path = out_dir / "pbt_best_config.yaml"
    best_path.write_text(header + yaml.safe_dump(fragment, sort_keys=False))
    return [figure_path, figure_path.with_suffix(".pdf"), out_dir / "pbt_perturbations.csv", best_path]
