"""RESULTS.md from the committed rows: tables 4.1-4.3 beside the thesis's numbers (drs
table --paper), what trained each row, and the thesis's conclusions checked against the
measured rates and their 95 % Wilson intervals.

    drs results [--results results] [--out RESULTS.md]

A row's result is `results/<row>/` for the rows of table 4.3 (baseline, exp1 ... exp6):
its evaluation/ (drs evaluate), drs_run.yaml and learning_curve.csv. Rows not there yet
are reported as missing, and a conclusion that needs them as not yet checked. The same
row trained with another seed N is `results/<row>_seed<N>/`; where a row has several
seeds, a section reports them (drs seeds), and where exp5 and exp6 both have, the DRS
conclusions are checked on their means over the seeds as well.
"""

import datetime
import os
import pathlib
import re
from collections.abc import Callable

import pandas as pd
import yaml

from analysis import seeds, tables
from analysis.evaluation import evaluated_checkpoint, evaluated_env_config, finished_without_falling
from envs import constants as C
from envs.terrain import TERRAIN_KINDS
from tuning import checkpoints

Rates = dict[str, float | None]  # <rate>, <rate>_low, <rate>_high for each of tables.RATE_COLUMNS
Rows = dict[str, Rates]
COLLAPSED_EXPLAINED_VARIANCE = 0.005  # below this in every one of the last iterations
NEARBY_THRESHOLDS = (250.0, 275.0, 300.0, 325.0, 350.0)  # "How much hangs on the threshold"
TABLE_TITLES = {
    "4.1": "Table 4.1: target velocity (experiments 1-3)",
    "4.2": "Table 4.2: old against new LIDAR (experiments 2 and 4)",
    "4.3": "Table 4.3: the final evaluation (baseline, experiments 1-6)",
}


def row_directories(results: pathlib.Path) -> dict[str, pathlib.Path]:
    """The evaluation directory of each row of table 4.3 that results/ holds."""
    return {
        row: results / row / "evaluation"
        for row in tables.TABLES["4.3"]
        if (results / row / "evaluation" / "summary.csv").is_file()
    }


def row_seed_directories(results: pathlib.Path, row: str) -> list[pathlib.Path]:
    """A row's directories, whether or not they exist: results/<row>/ (seed 0), then its
    other seeds' results/<row>_seed<N>/ in the order of N (seed2 before seed10)."""
    other_seeds = {}
    for directory in results.glob(f"{row}_seed*"):
        match = re.fullmatch(rf"{re.escape(row)}_seed(\d+)", directory.name)
        if match:
            other_seeds[int(match[1])] = directory
    return [results / row, *(other_seeds[seed] for seed in sorted(other_seeds))]


def seed_directories(results: pathlib.Path) -> dict[str, list[pathlib.Path]]:
    """The evaluation directories of each row of table 4.3 trained with more than one
    seed: results/<row>/ and results/<row>_seed<N>/."""
    found = {}
    for row in tables.TABLES["4.3"]:
        candidates = row_seed_directories(results, row)
        evaluations = [c / "evaluation" for c in candidates if (c / "evaluation" / "summary.csv").is_file()]
        if len(evaluations) > 1:
            found[row] = evaluations
    return found


def _left_out(in_training: dict[str, list[str]], rows: tuple[str, ...]) -> str:
    """The sentence naming the seeds of `rows` that the means over the seeds leave out."""
    names = [name for row in rows for name in in_training.get(row, [])]
    return f" Not in these means, not evaluated yet: {', '.join(names)}." if names else ""


def _rate(row: Rates, column: str) -> str:
    value, low, high = (row.get(f"{column}{suffix}") for suffix in ("", "_low", "_high"))
    interval = f" ({100 * low:.0f}-{100 * high:.0f})" if low is not None else ""
    return f"{100 * value:.0f} %{interval}"


def _above(row: Rates, column: str, other: Rates) -> str:
    """How `row`'s rate compares with `other`'s: beyond the intervals, in the point
    estimates only, or not at all."""
    value, other_value = row[column], other[column]
    if row.get(f"{column}_low", value) > other.get(f"{column}_high", other_value):
        return "higher beyond the 95 % intervals"
    if value > other_value:
        return "higher in the point estimate, within the intervals"
    return "not higher"


def _needs(rows: Rows, names: tuple[str, ...]) -> str | None:
    missing = [name for name in names if name not in rows]
    return f"Not checked yet: {', '.join(missing)} not evaluated." if missing else None


def _drs_is_best(rows: Rows) -> str:
    others = [name for name in ("exp1", "exp2", "exp4", "exp5") if name in rows]
    if "exp6" not in rows or not others:
        return _needs(rows, ("exp6", "exp1", "exp2", "exp4", "exp5")) or ""
    lines = []
    for terrain in TERRAIN_KINDS:
        success, falling = f"{terrain}_success", f"{terrain}_falling"
        exp6 = rows["exp6"]
        verdicts = [
            f"{name} {_rate(rows[name], success)}: {_above(exp6, success, rows[name])}" for name in others
        ]
        lowest = all(exp6[falling] <= rows[name][falling] for name in others if name != "exp1")
        lines.append(
            f"{terrain.capitalize()}: exp6 succeeds in {_rate(exp6, success)} of episodes; against "
            + "; ".join(verdicts)
            + f". Its falling rate {_rate(exp6, falling)} is "
            + ("the lowest" if lowest else "not the lowest")
            + " of the experiments with a high target (2, 4, 5)."
        )
    missing = _needs(rows, ("exp1", "exp2", "exp4", "exp5"))
    return " ".join(lines) + (f" {missing}" if missing else "")


def _v5_fails(rows: Rows) -> str:
    if "exp3" not in rows:
        return _needs(rows, ("exp3",)) or ""
    exp3 = rows["exp3"]
    rates = ", ".join(f"{t} {_rate(exp3, f'{t}_success')}" for t in TERRAIN_KINDS)
    fails = all(exp3[f"{t}_success"] == 0 for t in TERRAIN_KINDS)
    return f"exp3 (v* = 5 m/s) succeeds in {rates}: the claim {'holds' if fails else 'does not hold'}."


def _new_lidar_helps(rows: Rows) -> str:
    missing = _needs(rows, ("exp2", "exp4"))
    if missing:
        return missing
    exp2, exp4 = rows["exp2"], rows["exp4"]
    parts = [
        f"{t}: exp4 succeeds in {_rate(exp4, f'{t}_success')} against exp2's {_rate(exp2, f'{t}_success')}, "
        f"{_above(exp4, f'{t}_success', exp2)}; it falls in {_rate(exp4, f'{t}_falling')} against "
        f"{_rate(exp2, f'{t}_falling')} (exp2's rate {_above(exp2, f'{t}_falling', exp4)})"
        for t in TERRAIN_KINDS
    ]
    return "; ".join(parts) + (
        " (thesis: success +6 points on both terrains; falling 13 % / 8 % for exp2, 14 % / 5 % for exp4)."
    )


def _drs_cuts_falling(rows: Rows) -> str:
    missing = _needs(rows, ("exp5", "exp6"))
    if missing:
        return missing
    parts = []
    for t in TERRAIN_KINDS:
        exp5, exp6 = rows["exp5"][f"{t}_falling"], rows["exp6"][f"{t}_falling"]
        ratio = "no falls in exp6" if exp6 == 0 else f"{exp5 / exp6:.1f}x"
        parts.append(
            f"{t}: exp5 falls in {_rate(rows['exp5'], f'{t}_falling')}, exp6 in "
            f"{_rate(rows['exp6'], f'{t}_falling')} ({ratio}; exp5's rate "
            f"{_above(rows['exp5'], f'{t}_falling', rows['exp6'])})"
        )
    return "; ".join(parts) + " (thesis: 25 % / 17 % against 7 % / 5 %, about 3.5x)."


def seed_means(aggregated: pd.DataFrame) -> Rows:
    """Each experiment's rates averaged over its seeds (`seeds.aggregate`), with the bounds
    of the bootstrap over the seeds in place of the Wilson interval."""
    return {
        record["Exp."]: {
            f"{rate}{suffix}": record.get(f"{rate}_mean{suffix}")
            for rate in tables.RATE_COLUMNS
            for suffix in ("", "_low", "_high")
        }
        for record in aggregated.to_dict("records")
    }


def _seeds_of(per_seed: pd.DataFrame, experiment: str) -> str:
    """ "seeds 0, 1, 2", and which of them were evaluated at an earlier iteration than the last."""
    group = per_seed[per_seed["Exp."] == experiment]
    text = "seeds " + ", ".join(str(seed) for seed in group["seed"])
    iterations = pd.to_numeric(group["iteration"], errors="coerce")
    earlier = group[iterations < iterations.max()]
    if not earlier.empty:
        at = ", ".join(f"{row.seed} at iteration {row.iteration}" for row in earlier.itertuples())
        text += f", evaluated at iteration {iterations.max():.0f} except {at}"
    return text


def _drs_over_seeds(
    per_seed: pd.DataFrame, aggregated: pd.DataFrame, in_training: dict[str, list[str]]
) -> str | None:
    """The DRS conclusions on the means over the seeds, where exp5 and exp6 both have several."""
    means = seed_means(aggregated)
    if "exp5" not in means or "exp6" not in means:
        return None
    success = "; ".join(
        f"{t}: exp6 succeeds in {_rate(means['exp6'], f'{t}_success')} against exp5's "
        f"{_rate(means['exp5'], f'{t}_success')}, {_above(means['exp6'], f'{t}_success', means['exp5'])}"
        for t in TERRAIN_KINDS
    )
    which = "; ".join(f"{name}: {_seeds_of(per_seed, name)}" for name in ("exp5", "exp6"))
    return (
        f"Means over the seeds ({which}), with 95 % "
        "bootstrap intervals over the seeds, which with so few seeds span at most the seeds' own range."
        f"{_left_out(in_training, ('exp5', 'exp6'))} Success, {success}. Falling, {_drs_cuts_falling(means)}"
    )


CONCLUSIONS: tuple[tuple[str, Callable[[Rows], str]], ...] = (
    ("DRS (exp6) has the best success rate and the lowest falling rate", _drs_is_best),
    ("A target of v* = 5 m/s (exp3) fails", _v5_fails),
    ("The new LIDAR (exp4) helps against the old (exp2)", _new_lidar_helps),
    ("DRS cuts the falling rate of exp5 by about 3.5x", _drs_cuts_falling),
)


def training_budget(row_dir: pathlib.Path, curve: pd.DataFrame | None) -> str:
    """Iterations, env steps and training time (the sum of the iterations' times) of a
    row's learning curve, and the sessions of its record."""
    record_path = row_dir / "drs_run.yaml"
    parts = []
    if curve is not None:
        last = curve.iloc[-1]
        parts.append(
            f"{int(last['training_iteration'])} iterations, {last['env_steps'] / 1e6:.2f}M env steps"
        )
        if "time_this_iter_s" in curve.columns:
            parts.append(f"{curve['time_this_iter_s'].sum() / 3600:.1f} h training")
    if record_path.is_file():
        record = yaml.safe_load(record_path.read_text())
        parts.append(f"seed {record.get('seed')}")
        sessions = record.get("sessions")
        if sessions:
            parts.append(f"{len(sessions)} recorded session{'s' if len(sessions) > 1 else ''}")
    return ", ".join(parts) or "no learning curve committed"


def critic_fit(curve: pd.DataFrame | None, window: int = 10) -> str:
    """The share of the return's variance the critic explained (over each iteration's batch),
    averaged over the last `window` iterations of the learning curve; a critic that explains
    nothing at all there predicts one value for every state: it has collapsed
    (docs/fidelity.md, "The initial weights decide whether the critic survives")."""
    if curve is None or "vf_explained_var_batch" not in curve.columns:
        return "-"
    last = curve["vf_explained_var_batch"].tail(window)
    mean = f"{round(last.mean(), 2) + 0.0:.2f}"  # + 0.0: no "-0.00"
    if last.abs().max() < COLLAPSED_EXPLAINED_VARIANCE:
        return f"{mean}: collapsed, one value for every state"
    return mean


def evaluated(evaluation_dir: pathlib.Path) -> str:
    """The checkpoint an evaluation ran and its training iteration."""
    checkpoint = evaluated_checkpoint(evaluation_dir)
    if checkpoint:
        return f"{checkpoint.name} (iteration {checkpoints.training_iteration(checkpoint)})"
    return pathlib.Path(yaml.safe_load((evaluation_dir / "evaluation.yaml").read_text())["checkpoint"]).name


def _points(value: float) -> str:
    return f"{value:+.1f}" if abs(value) < 10 else f"{value:+.0f}"


def returns_breakdown(directories: dict[str, pathlib.Path]) -> pd.DataFrame:
    """Per row and terrain, the episodes that reached the end: how many, how many of those
    succeeded (return above the threshold), their median return and the mean of each
    reward term over them. A row that finishes but does not succeed fails on its return."""
    records = []
    for name, directory in directories.items():
        episodes = pd.read_csv(directory / "episodes.csv")
        # reward/fall is paid on the step of a fall only: 0 in every finished episode.
        terms = [c for c in episodes.columns if c.startswith("reward/") and c != "reward/fall"]
        if "finished" not in episodes.columns:  # evaluated before drs recorded it
            continue
        for terrain, group in episodes.groupby("terrain", sort=False):
            finished = group[group["finished"].astype(bool)]
            if finished.empty:
                records.append({"row": name, "terrain": terrain, "finished": f"0/{len(group)}"})
                continue
            records.append(
                {
                    "row": name,
                    "terrain": terrain,
                    "finished": f"{len(finished)}/{len(group)}",
                    "of those succeeded": f"{int(finished['success'].astype(bool).sum())}/{len(finished)}",
                    "median return": f"{finished['return'].median():.0f}",
                    **{term: _points(finished[term].mean()) for term in terms},
                }
            )
    return pd.DataFrame(records).fillna("-")


def threshold_sensitivity(
    directories: dict[str, pathlib.Path], thresholds: tuple[float, ...] = NEARBY_THRESHOLDS
) -> pd.DataFrame:
    """Per row and terrain, the success rate the same episodes would have at other return
    thresholds (finished without falling and above T), and the quartiles of the returns
    of the finished episodes: how much a table cell hangs on the one threshold. Thresholds
    and quartiles are of the unscaled return, whatever reward_scale a row trained with."""
    records = []
    for name, directory in directories.items():
        episodes = pd.read_csv(directory / "episodes.csv")
        scale = evaluated_env_config(directory).reward_scale
        for terrain, group in episodes.groupby("terrain", sort=False):
            finished = finished_without_falling(group)
            unscaled = group["return"] / scale
            returns = unscaled[finished]
            quartiles = (
                " / ".join(f"{value:.0f}" for value in returns.quantile([0.25, 0.5, 0.75]))
                if len(returns)
                else "-"
            )
            record = {"row": name, "terrain": terrain, "finished: return quartiles": quartiles}
            for threshold in thresholds:
                rate = (finished & (unscaled > threshold)).mean()
                record[f"success at {threshold:g}"] = f"{rate:.0%}"
            records.append(record)
    return pd.DataFrame(records)


def _trained(label: str, row_dir: pathlib.Path) -> tuple[str | None, int | None]:
    """The "What was trained" line of a row directory (results/<row>/ or <row>_seed<N>/),
    None where nothing of it is there yet; and its last iteration where it is in training
    (a learning curve, no evaluation): what the means over the seeds leave out."""
    curve_path = row_dir / "learning_curve.csv"
    curve = pd.read_csv(curve_path) if curve_path.is_file() else None
    budget, critic = training_budget(row_dir, curve), critic_fit(curve)
    if (row_dir / "evaluation" / "summary.csv").is_file():
        return f"| {label} | {budget} | {critic} | {evaluated(row_dir / 'evaluation')} |", None
    if curve is not None:
        line = f"| {label} | in training: {budget} | {critic} | not yet |"
        return line, int(curve["training_iteration"].iloc[-1])
    return None, None


COMPARISON_FIGURE = "comparison.png"


def comparison_figure(results: pathlib.Path) -> pathlib.Path | None:
    """results/comparison.png: every evaluated row of table 4.3 against the thesis."""
    from analysis import figures

    directories = row_directories(results)
    if not directories:
        return None
    table = tables.build_table(list(directories.values()), "4.3", paper=True)
    several = [directory for row in seed_directories(results).values() for directory in row]
    figure = figures.thesis_comparison_figure(table, seeds.per_seed(several) if several else None)
    return figures.save(figure, results, COMPARISON_FIGURE.removesuffix(".png"), (".png",))[0]


def report(results: pathlib.Path, figure: pathlib.Path | None = None) -> str:
    """RESULTS.md's text; `figure` (relative to where it is written) is shown first."""
    directories = row_directories(results)
    entries = tables.thesis_entries()
    rows = {name: tables.measured_row(path, entries).values for name, path in directories.items()}
    lines = [
        "# Results: tables 4.1-4.3 reproduced",
        "",
        f"Generated by `drs results` on {datetime.date.today():%Y-%m-%d} from `{results}/<row>/`. Every "
        "rate is measured by `drs evaluate` (deterministic policy, 100 episodes per terrain, terrain seeds "
        "1000-1099) with its 95 % Wilson interval in brackets; `(thesis)` columns are the thesis's numbers, "
        "`(diff)` ours minus the thesis's. Success: reached the end, never fell, return above 300.",
        "",
        *([f"![Every row against the thesis]({figure.as_posix()})", ""] if figure else []),
        "## What was trained",
        "",
        "The critic column: the share of the return's variance the critic explained, mean of the "
        "last 10 iterations (`vf_explained_var_batch`).",
        "",
        "| row | budget | critic | evaluated |",
        "| --- | --- | --- | --- |",
    ]
    in_training: dict[str, list[str]] = {}  # per row, its seed directories still in training
    for name in tables.TABLES["4.3"]:
        for index, directory in enumerate(row_seed_directories(results, name)):
            line, iteration = _trained(name if index == 0 else directory.name, directory)
            if index == 0 and line is None:
                line = f"| {name} | not trained yet | - | - |"
            if line is not None:
                lines.append(line)
            if iteration is not None:
                pending = f"{directory.name} (in training, iteration {iteration})"
                in_training.setdefault(name, []).append(pending)
    for table, title in TABLE_TITLES.items():
        lines += ["", f"## {title}", ""]
        present = [directories[name] for name in tables.TABLES[table] if name in directories]
        if present:
            frame = tables.build_table(present, table, paper=True)
            lines.append(tables.render(frame, "markdown").rstrip())
        else:
            lines.append(f"No row of table {table} has been evaluated yet.")
        if present:
            lines += ["", f"Regenerate: `drs table {' '.join(map(str, present))} --table {table} --paper`"]
    if directories:
        lines += [
            "",
            "## Where the returns go",
            "",
            "Episodes that reached the end of the course, per row and terrain: their median return "
            "and the mean of each reward term over them (eq. 4.1 / 4.5; `drs evaluate`'s episodes.csv).",
            "",
            tables.render(returns_breakdown(directories), "markdown").rstrip(),
            "",
            "## How much hangs on the threshold",
            "",
            f"The thesis does not print its success threshold; {C.SUCCESS_THRESHOLD:g} is this project's "
            "reading (docs/fidelity.md). The same episodes, counted as successes at other thresholds, "
            "and the quartiles of the returns of those that finished: where the returns bunch near the "
            "threshold, a few points of reward per episode move the success rate by tens of percent.",
            "",
            tables.render(threshold_sensitivity(directories), "markdown").rstrip(),
        ]
    several, over_seeds = seed_directories(results), None
    if several:
        lines += ["", "## Several seeds", ""]
        everything = [directory for directories in several.values() for directory in directories]
        frame = seeds.per_seed(everything)
        aggregated = seeds.aggregate(frame)
        lines.append(seeds.render(frame, aggregated, "markdown").rstrip())
        if in_training:
            lines += ["", _left_out(in_training, tuple(in_training)).strip()]
        lines += ["", f"Regenerate: `drs seeds {' '.join(map(str, everything))}`"]
        over_seeds = _drs_over_seeds(frame, aggregated, in_training)
    lines += ["", "## The thesis's conclusions, checked", ""]
    for title, check in CONCLUSIONS:
        lines += [f"**{title}.** {check(rows)}", ""]
    if over_seeds:
        lines += [f"**Over the seeds: DRS (exp6) against exp5.** {over_seeds}", ""]
    return "\n".join(lines).rstrip() + "\n"


ROWS_MARKER = re.compile(r"<!-- drs results: (\d+) evaluated rows -->")


class FewerRows(ValueError):
    """The new report would hold fewer evaluated rows than the one it replaces."""


def write(results: pathlib.Path, out: pathlib.Path, force: bool = False) -> pathlib.Path:
    """RESULTS.md from `results`; refused where it would hold no row, or fewer rows than the
    report it replaces (a wrong --results), unless `force`."""
    rows = len(row_directories(results))
    if rows == 0:
        raise FewerRows(f"{results}: no evaluated row (<row>/evaluation/summary.csv) to report")
    previous = ROWS_MARKER.search(out.read_text()) if out.is_file() else None
    if previous and int(previous.group(1)) > rows and not force:
        raise FewerRows(
            f"{out} reports {previous.group(1)} evaluated rows, {results} has {rows}: "
            "not replaced (--force replaces it)"
        )
    figure = comparison_figure(results)
    shown = pathlib.Path(os.path.relpath(figure, out.resolve().parent)) if figure else None
    out.write_text(report(results, shown) + f"\n<!-- drs results: {rows} evaluated rows -->\n")
    return out
