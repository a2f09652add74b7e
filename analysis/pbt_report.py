"""Report of a PBT sweep (section 4.4, figure 4.15): every trial's return over time with
the exploits marked, the perturbation history, and the best trial's hyperparameters as a
YAML fragment for an experiment file's `config:`.

    drs pbt-report RUN_DIR [--out DIR]
"""

import json
import pathlib
from dataclasses import dataclass

import pandas as pd
import yaml

from tuning import run_record

DEFAULT_METRIC = "env_runners/episode_return_mean"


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


def mutated_keys(run_dir: pathlib.Path) -> list[str]:
    record = run_record.read(str(run_dir.resolve()))
    if record is None:
        raise FileNotFoundError(f"{run_dir}: no {run_record.RUN_RECORD_FILE} (not a drs run directory)")
    scheduler = record.get("experiment", {}).get("scheduler")
    if not scheduler:
        raise ValueError(f"{run_dir}: not a PBT run (experiment {record.get('name')!r} has no scheduler)")
    return list(scheduler["hyperparam_mutations"])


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


def plot(
    trials: pd.DataFrame, exploits: list[Exploit], keys: list[str], path: pathlib.Path, metric: str
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(9, 5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for index, (trial, rows) in enumerate(trials.groupby("trial", sort=True)):
        rows = rows.sort_values("order")
        colour = colours[index % len(colours)]
        # An exploit restarts a trial at its donor's iteration: draw each stretch apart.
        stretch = (rows["training_iteration"].diff().fillna(1) != 1).cumsum()
        for number, segment in rows.groupby(stretch):
            axis.plot(
                segment["training_iteration"],
                segment["metric"],
                color=colour,
                linewidth=1.2,
                label=f"trial {trial}" if number == 0 else None,
            )
    restarts = [r for r in (first_result_after(trials, e, keys) for e in exploits) if r is not None]
    for number, restart in enumerate(restarts):
        axis.scatter(
            restart["training_iteration"],
            restart["metric"],
            marker="v",
            color="black",
            zorder=3,
            s=28,
            label="exploit" if number == 0 else None,
        )
    axis.set_xlabel("training iteration")
    axis.set_ylabel(metric)
    axis.set_title("PBT: return of every trial; triangles mark exploits (trial restarted from a donor)")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8, ncol=2)
    figure.tight_layout()
    for suffix in (".png", ".pdf"):
        figure.savefig(path.with_suffix(suffix), dpi=110)
    plt.close(figure)


def report(run_dir: pathlib.Path, out_dir: pathlib.Path, metric: str = DEFAULT_METRIC) -> list[pathlib.Path]:
    run_dir = pathlib.Path(run_dir)
    keys = mutated_keys(run_dir)
    trials, exploits = read_trials(run_dir, metric), read_exploits(run_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figure_path = out_dir / "pbt_returns.png"
    plot(trials, exploits, keys, figure_path, metric)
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
