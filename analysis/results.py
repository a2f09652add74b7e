"""RESULTS.md from the committed rows: tables 4.1-4.3 over the training seeds beside the
thesis's numbers, the curves over the seeds, the seed-0 tables of the thesis's protocol
(drs table --paper), what trained each row, and the thesis's conclusions tested
(analysis/conclusions.py).

    drs results [--results results] [--out RESULTS.md]

A row's result is `results/<row>/` for the rows of table 4.3 (baseline, exp1 ... exp6):
its evaluation/ (drs evaluate), drs_run.yaml and learning_curve.csv. Rows not there yet
are reported as missing, and a conclusion that needs them as not yet checked. The same
row trained with another seed N is `results/<row>_seed<N>/`.
"""

import datetime
import os
import pathlib
import re

import pandas as pd

from analysis import collapses, conclusions, seeds, tables
from analysis.evaluation import EvaluationRecord, finished_without_falling
from analysis.protocol import EPISODES_PER_TERRAIN, seed_range
from envs import constants as C
from tuning import collapse
from tuning.errors import DrsError
from tuning.run_record import RunRecord

NEARBY_THRESHOLDS = (250.0, 275.0, 300.0, 325.0, 350.0)  # "How much hangs on the threshold"
TABLE_TITLES = {
    "4.1": "Table 4.1: target velocity (experiments 1-3)",
    "4.2": "Table 4.2: old against new LIDAR (experiments 2 and 4)",
    "4.3": "Table 4.3: the final evaluation (baseline, experiments 1-6)",
}


THESIS_ROWS = tables.TABLES["4.3"]
BEYOND_THE_THESIS_ROWS = conclusions.rows_of(conclusions.BEYOND_THE_THESIS)  # the PBT rows, exp6


def row_directories(results: pathlib.Path, names: tuple[str, ...] = THESIS_ROWS) -> dict[str, pathlib.Path]:
    """The evaluation directory of each row `names` (table 4.3's) that results/ holds."""
    return {
        row: results / row / "evaluation"
        for row in names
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


def seed_directories(
    results: pathlib.Path, fewest: int = 2, names: tuple[str, ...] = THESIS_ROWS
) -> dict[str, list[pathlib.Path]]:
    """The evaluation directories of each row `names` (table 4.3's) evaluated with at least
    `fewest` seeds: results/<row>/ and results/<row>_seed<N>/."""
    found = {}
    for row in names:
        candidates = row_seed_directories(results, row)
        evaluations = [c / "evaluation" for c in candidates if (c / "evaluation" / "summary.csv").is_file()]
        if len(evaluations) >= fewest:
            found[row] = evaluations
    return found


def _left_out(in_training: dict[str, list[str]]) -> str:
    """The sentence naming the seeds still in training that the tables over the seeds leave out."""
    names = [name for row in in_training.values() for name in row]
    return f"Not in these tables, not evaluated yet: {', '.join(names)}." if names else ""


def training_budget(row_dir: pathlib.Path, curve: pd.DataFrame | None) -> str:
    """Iterations, env steps and training time (the sum of the iterations' times) of a
    row's learning curve, and the sessions of its record."""
    parts = []
    if curve is not None:
        last = curve.iloc[-1]
        parts.append(
            f"{int(last['training_iteration'])} iterations, {last['env_steps'] / 1e6:.2f}M env steps"
        )
        if "time_this_iter_s" in curve.columns:
            parts.append(f"{curve['time_this_iter_s'].sum() / 3600:.1f} h training")
    if RunRecord.is_run_dir(row_dir):
        record = RunRecord.read(str(row_dir))
        parts.append(f"seed {record.seed}")
        if record.sessions:
            count = len(record.sessions)
            parts.append(f"{count} recorded session{'s' if count > 1 else ''}")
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
    if last.abs().max() < collapse.THRESHOLD:  # in every one of the last iterations
        return f"{mean}: collapsed, one value for every state"
    return mean


def evaluated(evaluation_dir: pathlib.Path) -> str:
    """The checkpoint an evaluation ran and its training iteration, as it recorded them."""
    record = EvaluationRecord.read(evaluation_dir)
    return f"{pathlib.PurePath(record.checkpoint).name} (iteration {record.iteration})"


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


GAIT_PAIRS = ("diagonal_a", "diagonal_b", "front", "rear")  # a trot: +, +, -, -
GAIT_FIGURE = pathlib.Path("figures") / "gait.png"  # in a row's directory, as drs publish writes it


def gait_table(directories: dict[str, pathlib.Path]) -> pd.DataFrame:
    """Per evaluated directory and terrain: the labels of its episodes and the means over
    them of the numbers the labels are read from (analysis/evaluation.py, gait_measures):
    the correlation of the commanded hips of each pair of legs, each foot's duty factor and
    the stride frequency. Evaluations made before drs measured them say so."""
    records = []
    for name, directory in directories.items():
        episodes = pd.read_csv(directory / "episodes.csv")
        for terrain, group in episodes.groupby("terrain", sort=False):
            record = {"row": name, "terrain": terrain}
            if "gait/stride_hz" not in group:  # its labels are of an older rule: not shown
                records.append({**record, "labels": "evaluated before drs measured gaits"})
                continue
            labels = group["gait"].value_counts()
            record["labels"] = ", ".join(f"{count} {gait}" for gait, count in labels.items())
            record["hip correlation: " + " / ".join(GAIT_PAIRS)] = " / ".join(
                f"{group[f'gait/sync/{pair}'].mean():+.2f}" for pair in GAIT_PAIRS
            )
            record["duty: " + " / ".join(C.LEG_NAMES)] = " / ".join(
                f"{group[f'gait/duty/{leg}'].mean():.2f}" for leg in C.LEG_NAMES
            )
            record["stride (Hz)"] = f"{group['gait/stride_hz'].mean():.2f}"
            records.append(record)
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
        scale = EvaluationRecord.read(directory).env.reward_scale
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


SEEDS_FIGURE = "seeds"  # results/<row>/figures/seeds.png: the row's curves over its seeds


def seed_figures(results: pathlib.Path) -> dict[str, pathlib.Path]:
    """results/<row>/figures/seeds.png for each row with at least two evaluated seeds that
    have a learning curve: return, success, falling and the critic's fit over the seeds."""
    from analysis import figures
    from analysis.learning_curve import read_training_curves

    written = {}
    for row, evaluations in seed_directories(results).items():
        curves = {
            evaluation.parent.name: read_training_curves(evaluation.parent / "learning_curve.csv")
            for evaluation in evaluations
            if (evaluation.parent / "learning_curve.csv").is_file()
        }
        if len(curves) >= 2:
            figure = figures.seeds_figure(curves, row)
            written[row] = figures.save(figure, results / row / "figures", SEEDS_FIGURE, (".png",))[0]
    return written


BEYOND_FIGURE = "pbt_against_exp6"  # results/pbt_against_exp6.png


def beyond_figure(results: pathlib.Path) -> pathlib.Path | None:
    """results/pbt_against_exp6.png: the learning curves of every evaluated seed of the rows
    beyond the thesis and of the row they are compared with, on common axes, one colour
    per row."""
    from analysis import figures
    from analysis.learning_curve import read_training_curves

    evaluations = seed_directories(results, 1, BEYOND_THE_THESIS_ROWS)
    if not set(evaluations) & set(conclusions.PBT_ROWS):
        return None
    curves = {
        row: [
            read_training_curves(evaluation.parent / "learning_curve.csv")
            for evaluation in row_evaluations
            if (evaluation.parent / "learning_curve.csv").is_file()
        ]
        for row, row_evaluations in evaluations.items()
    }
    curves = {row: runs for row, runs in curves.items() if runs}
    if not curves:
        return None
    figure = figures.comparison_figure(curves, window=20)
    return figures.save(figure, results, BEYOND_FIGURE, (".png",))[0]


def _tables(directories: dict[str, pathlib.Path], heading: str) -> list[str]:
    """The seed-0 tables 4.1-4.3 beside the thesis's numbers (drs table --paper)."""
    lines = []
    for table, title in TABLE_TITLES.items():
        lines += ["", f"{heading} {title}", ""]
        present = [directories[name] for name in tables.TABLES[table] if name in directories]
        if not present:
            lines.append(f"No row of table {table} has been evaluated yet.")
            continue
        lines.append(tables.render(tables.build_table(present, table, paper=True), "markdown").rstrip())
        lines += ["", f"Regenerate: `drs table {' '.join(map(str, present))} --table {table} --paper`"]
    return lines


def _tables_over_seeds(per_seed: pd.DataFrame, everything: list[pathlib.Path], left_out: str) -> list[str]:
    lines = [
        "",
        "## Tables 4.1-4.3 over the training seeds",
        "",
        "Each cell: the mean over the row's training seeds, its 95 % bootstrap interval over the seeds "
        "(with so few seeds it spans at most the seeds' own range) and each seed's rate in brackets, in "
        "the order of the seeds column; `(thesis)` the thesis's number. The last column says whether each "
        "of the thesis's numbers lies inside the range of our seeds (with one seed: equals it).",
    ]
    if left_out:
        lines += ["", left_out]
    aggregated = seeds.aggregate(per_seed)
    for table, title in TABLE_TITLES.items():
        frame = seeds.table_over_seeds(per_seed, aggregated, tables.TABLES[table], tables.paper_table(table))
        lines += ["", f"### {title}", ""]
        if frame.empty:
            lines.append(f"No row of table {table} has been evaluated yet.")
        else:
            lines.append(tables.render(frame, "markdown").rstrip())
    lines += [
        "",
        f"Regenerate (the mean and IQM over the seeds): `drs seeds {' '.join(map(str, everything))}`",
    ]
    return lines


def report(
    results: pathlib.Path,
    figure: pathlib.Path | None = None,
    seed_figures: dict[str, pathlib.Path] | None = None,
    gait_figures: dict[str, pathlib.Path] | None = None,
    beyond_figure: pathlib.Path | None = None,
) -> str:
    """RESULTS.md's text; `figure`, `seed_figures`, `gait_figures` and `beyond_figure`
    (relative to where it is written) are shown first, with the curves over the seeds, with
    the gaits and with the rows beyond the thesis."""
    directories = row_directories(results)
    entries = tables.thesis_entries()
    rows = {name: tables.measured_row(path, entries).values for name, path in directories.items()}
    lines = [
        "# Results: tables 4.1-4.3 reproduced",
        "",
        f"Generated by `drs results` on {datetime.date.today():%Y-%m-%d} from `{results}/<row>/`. Every "
        f"rate is measured by `drs evaluate` (deterministic policy, {EPISODES_PER_TERRAIN} episodes per "
        f"terrain, terrain seeds {seed_range()}). The main tables give each row over its training seeds; "
        "the thesis's own protocol, one trained policy per row, follows with each rate's 95 % Wilson "
        "interval in brackets, "
        "`(thesis)` columns the thesis's numbers and `(diff)` ours minus the thesis's. Success: reached "
        "the end, never fell, return above 300.",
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
    for name in dict.fromkeys(THESIS_ROWS + BEYOND_THE_THESIS_ROWS):
        for index, directory in enumerate(row_seed_directories(results, name)):
            line, iteration = _trained(name if index == 0 else directory.name, directory)
            if index == 0 and line is None and name in THESIS_ROWS:
                line = f"| {name} | not trained yet | - | - |"
            if line is not None:
                lines.append(line)
            if iteration is not None:
                pending = f"{directory.name} (in training, iteration {iteration})"
                in_training.setdefault(name, []).append(pending)
    everything = [directory for row in seed_directories(results, fewest=1).values() for directory in row]
    no_seeds = pd.DataFrame(columns=["Exp.", "seed", *tables.RATE_COLUMNS])
    per_seed = seeds.per_seed(everything) if everything else no_seeds
    if everything:
        lines += _tables_over_seeds(per_seed, everything, _left_out(in_training))
    if seed_figures:
        lines += ["", "## Curves over the seeds", ""]
        for row, path in seed_figures.items():
            lines += [f"![{row} over its seeds]({path.as_posix()})", ""]
        lines.pop()
    lines += ["", "## The thesis's protocol: one seed", "", "Seed 0 of each row (`results/<row>/`)."]
    lines += _tables(directories, "###")
    if directories:
        lines += [
            "",
            "## Where the returns go",
            "",
            "Episodes that reached the end of the course, per row and terrain (seed 0): their median "
            "return and the mean of each reward term over them (eq. 4.1 / 4.5; `drs evaluate`'s "
            "episodes.csv).",
            "",
            tables.render(returns_breakdown(directories), "markdown").rstrip(),
            "",
            "## How much hangs on the threshold",
            "",
            f"The thesis does not print its success threshold; {C.SUCCESS_THRESHOLD:g} is this project's "
            "reading (docs/fidelity.md). The same episodes (seed 0), counted as successes at other "
            "thresholds, and the quartiles of the returns of those that finished: where the returns bunch "
            "near the threshold, a few points of reward per episode move the success rate by tens of "
            "percent.",
            "",
            tables.render(threshold_sensitivity(directories), "markdown").rstrip(),
        ]
    if everything:
        lines += [
            "",
            "## Gaits",
            "",
            "The gait column's numbers, from the commanded hip angles and the foot contacts after the "
            "first second of each test episode (`drs evaluate`; a trot moves the diagonal pairs together, "
            "+1, and front against rear, -1), and the labels they give; then one episode per row "
            "(rough, terrain seed 1000, `drs plot gait`) to check the label by eye.",
            "",
            tables.render(gait_table({d.parent.name: d for d in everything}), "markdown").rstrip(),
        ]
        for name, path in (gait_figures or {}).items():
            lines += ["", f"![{name}'s gait]({path.as_posix()})"]
    several = seed_directories(results)
    if several:
        lines += ["", "## Each seed", ""]
        multi = [directory for row in several.values() for directory in row]
        frame = seeds.per_seed(multi)
        lines.append(seeds.render(frame, seeds.aggregate(frame), "markdown").rstrip())
    lines += collapses.section({row: row_seed_directories(results, row) for row in THESIS_ROWS}, per_seed)
    lines += ["", "## The thesis's conclusions, tested", "", conclusions.HOW_THEY_ARE_TESTED, ""]
    lines += conclusions.report(rows, per_seed)
    lines += _beyond_the_thesis(results, entries, beyond_figure)
    return "\n".join(lines).rstrip() + "\n"


def _beyond_the_thesis(
    results: pathlib.Path, entries: dict[str, dict], figure: pathlib.Path | None
) -> list[str]:
    """The section on the PBT sweeps' hyperparameters (pbt_best, pbt_refine_best) against
    appendix A (exp6): the rows over their seeds and conclusions.BEYOND_THE_THESIS tested;
    nothing until a PBT row is evaluated."""
    directories = row_directories(results, BEYOND_THE_THESIS_ROWS)
    if not set(directories) & set(conclusions.PBT_ROWS):
        return []
    rows = {name: tables.measured_row(path, entries).values for name, path in directories.items()}
    evaluations = [d for row in seed_directories(results, 1, BEYOND_THE_THESIS_ROWS).values() for d in row]
    per_seed = seeds.per_seed(evaluations)
    frame = seeds.table_over_seeds(per_seed, seeds.aggregate(per_seed), BEYOND_THE_THESIS_ROWS, None)
    lines = [
        "",
        "## Beyond the thesis: the PBT sweeps' hyperparameters against appendix A",
        "",
        "`pbt_best` and `pbt_refine_best` (experiments/thesis.yaml) are exp6 with the final "
        "hyperparameters of the best member of a 1000-iteration PBT sweep: the first one's, whose "
        "members start from random hyperparameters (`results/pbt/`), and the refinement's, whose "
        "members start from appendix A (`results/pbt_refine/`; each README says how the member was "
        "chosen). `pbt_refine_replay` is exp6 with that member's whole hyperparameter schedule "
        "replayed (its policy file; no weights copied). Each is trained from scratch with exp6's seeds "
        "and evaluated with the same protocol. Cells as in the tables over the seeds; the tests as in "
        "the thesis's conclusions above.",
        "",
        tables.render(frame, "markdown").rstrip(),
        "",
    ]
    if figure:
        lines += [f"![The PBT rows' and exp6's learning curves, every seed]({figure.as_posix()})", ""]
    return lines + conclusions.report(rows, per_seed, conclusions.BEYOND_THE_THESIS)


ROWS_MARKER = re.compile(r"<!-- drs results: (\d+) evaluated rows -->")


class FewerRows(DrsError):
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

    def shown(path: pathlib.Path) -> pathlib.Path:
        return pathlib.Path(os.path.relpath(path, out.resolve().parent))

    figure = comparison_figure(results)
    curves = {row: shown(path) for row, path in seed_figures(results).items()}
    gaits = {
        row: shown(directory.parent / GAIT_FIGURE)
        for row, directory in row_directories(results).items()
        if (directory.parent / GAIT_FIGURE).is_file()
    }
    beyond = beyond_figure(results)
    text = report(
        results, shown(figure) if figure else None, curves, gaits, shown(beyond) if beyond else None
    )
    out.write_text(text + f"\n<!-- drs results: {rows} evaluated rows -->\n")
    return out
