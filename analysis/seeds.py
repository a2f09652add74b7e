"""One experiment trained with several seeds: each seed's rates and, over the seeds, the
mean and the interquartile mean (IQM) of each rate with a 95 % bootstrap interval.

    drs seeds RESULTS... [--format markdown|csv] [--resamples 10000]

Each RESULTS is a `drs evaluate` directory; its experiment and training seed are the ones
its evaluation.yaml (from the run record) names. The interval resamples the seeds with
replacement (a percentile bootstrap, as rliable does over runs; Agarwal et al., "Deep RL
at the edge of the statistical precipice", 2021): it shows how much the result depends on
the seed, not the evaluation's own sampling error, which each seed's Wilson interval in
`drs table` shows. The IQM is the mean of the middle half of the seeds (scipy's
trim_mean with 25 % cut from each end); with fewer than 4 seeds nothing is cut and it
equals the mean.
"""

import pathlib
from collections.abc import Callable

import numpy as np
import pandas as pd

from analysis import tables
from envs.terrain import TERRAIN_KINDS

RATES = tables.RATE_COLUMNS
EPISODE_COLUMNS = tuple(f"{terrain}_episodes" for terrain in TERRAIN_KINDS)  # what a rate is out of
BOOTSTRAP_SEED = 0  # the resampling is itself seeded: the same intervals every time


def training_seed(measured: tables.Measured) -> int:
    """The seed the evaluated checkpoint was trained with, as its evaluation recorded it."""
    if measured.record.training_seed is None:
        raise ValueError(f"{measured.source}: names no training seed (its checkpoint had no run record)")
    return int(measured.record.training_seed)


def per_seed(results_dirs: list[pathlib.Path]) -> pd.DataFrame:
    """One row per evaluation: experiment (label), seed, the training iteration of the
    evaluated checkpoint, the rates and the episodes per terrain they are out of; a seed
    evaluated twice for one experiment is an error."""
    entries = tables.thesis_entries()
    rows = []
    for directory in map(pathlib.Path, results_dirs):
        measured = tables.measured_row(directory, entries)
        rows.append(
            {
                "Exp.": measured.label,
                "seed": training_seed(measured),
                "iteration": str(measured.record.iteration),
                **{rate: measured.values.get(rate) for rate in RATES},
                **{column: measured.values.get(column) for column in EPISODE_COLUMNS},
            }
        )
    frame = pd.DataFrame(rows, columns=["Exp.", "seed", "iteration", *RATES, *EPISODE_COLUMNS])
    repeated = frame[frame.duplicated(["Exp.", "seed"], keep=False)]
    if not repeated.empty:
        first = repeated.iloc[0]
        raise ValueError(
            f"{first['Exp.']} seed {first['seed']} is evaluated more than once; give one of them"
        )
    return frame.sort_values(["Exp.", "seed"]).reset_index(drop=True)


def interquartile_mean(values: np.ndarray) -> float:
    """The mean of the middle half: int(n / 4) values cut from each end (scipy's trim_mean)."""
    ordered = np.sort(np.asarray(values, dtype=float))
    cut = len(ordered) // 4
    return float(ordered[cut : len(ordered) - cut].mean())


def bootstrap_interval(
    values: np.ndarray,
    statistic: Callable[[np.ndarray], float],
    resamples: int,
    rng: np.random.Generator,
    confidence: float = 0.95,
) -> tuple[float, float]:
    """The percentile interval of `statistic` over the values resampled with replacement."""
    values = np.asarray(values, dtype=float)
    draws = rng.integers(0, len(values), size=(resamples, len(values)))
    estimates = np.array([statistic(values[draw]) for draw in draws])
    tail = (1 - confidence) / 2
    return float(np.quantile(estimates, tail)), float(np.quantile(estimates, 1 - tail))


def aggregate(frame: pd.DataFrame, resamples: int = 10_000) -> pd.DataFrame:
    """Per experiment: the seeds, and for each rate its mean and IQM over the seeds, each
    with its bootstrap interval (`<rate>_mean_low`, ...)."""
    if resamples < 1:
        raise ValueError(f"resamples must be positive, got {resamples}")
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    rows = []
    for label, group in frame.groupby("Exp.", sort=False):
        row = {"Exp.": label, "seeds": ", ".join(str(seed) for seed in group["seed"])}
        for rate in RATES:
            values = group[rate].dropna().to_numpy(dtype=float)
            for name, statistic in (("mean", np.mean), ("iqm", interquartile_mean)):
                if len(values) == 0:
                    row[f"{rate}_{name}"] = None
                    continue
                row[f"{rate}_{name}"] = float(statistic(values))
                low, high = bootstrap_interval(values, statistic, resamples, rng)
                row[f"{rate}_{name}_low"], row[f"{rate}_{name}_high"] = low, high
        rows.append(row)
    return pd.DataFrame(rows)


def render(frame: pd.DataFrame, aggregated: pd.DataFrame, fmt: str) -> str:
    """Both tables, per seed and over the seeds, as markdown (a rate with its interval in
    one cell) or csv (the aggregate only, bounds as columns)."""
    if fmt == "csv":
        return aggregated.to_csv(index=False)
    return (
        "Per seed:\n\n"
        + tables.render(frame.drop(columns=list(EPISODE_COLUMNS)), "markdown")
        + "\nOver the seeds (95 % bootstrap intervals over the seeds):\n\n"
        + tables.render(aggregated, "markdown")
    )


def table_over_seeds(
    frame: pd.DataFrame, aggregated: pd.DataFrame, names: tuple[str, ...], thesis: pd.DataFrame | None
) -> pd.DataFrame:
    """The rows `names` over the seeds: per row and rate the mean over the seeds with its
    bootstrap interval and each seed's value, "66 % (49-80) [68, 80, 49]"; with `thesis`
    (tables.paper_table) each beside the thesis's number, and whether every thesis number
    lies inside the seeds' range."""
    records = []
    for name in names:
        group, over = frame[frame["Exp."] == name], aggregated[aggregated["Exp."] == name]
        if group.empty:
            continue
        record: dict[str, str] = {"Exp.": name, "seeds": over.iloc[0]["seeds"]}
        outside = []
        for rate in RATES:
            values = group[rate].dropna().to_numpy(dtype=float)
            if len(values):
                mean, low, high = (over.iloc[0][f"{rate}_mean{suffix}"] for suffix in ("", "_low", "_high"))
                per_seed_values = ", ".join(f"{100 * value:.0f}" for value in values)
                record[rate] = f"{100 * mean:.0f} % ({100 * low:.0f}-{100 * high:.0f}) [{per_seed_values}]"
            else:
                record[rate] = "-"
            if thesis is None:
                continue
            reported = thesis.loc[name, rate]
            record[f"{rate} (thesis)"] = "-" if pd.isna(reported) else f"{100 * reported:.0f} %"
            in_range = pd.isna(reported) or not len(values)
            if not in_range and not values.min() - 1e-9 <= reported <= values.max() + 1e-9:
                outside.append(rate)
        if thesis is not None:
            record["thesis in seed range"] = "no: " + ", ".join(outside) if outside else "yes"
        records.append(record)
    return pd.DataFrame(records)
