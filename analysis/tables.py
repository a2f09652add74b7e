"""Tables 4.1-4.3 in the thesis's layout from `drs evaluate` results.

    drs table RESULTS... [--table 4.3] [--format markdown|latex|csv] [--paper]

Each RESULTS is an evaluation directory (summary.csv + evaluation.yaml). Its row of the
table is found by matching its env_config to the entries of experiments/thesis.yaml.
"""

import pathlib

import pandas as pd
import yaml

PAPER_TABLES = pathlib.Path(__file__).parent / "thesis_tables.csv"
THESIS_EXPERIMENTS = pathlib.Path(__file__).parent.parent / "experiments" / "thesis.yaml"
MATCHED_KEYS = ("reward", "lidar", "target_velocity", "velocity_dims", "penalty")
RATE_COLUMNS = ("rough_success", "rough_falling", "flat_success", "flat_falling")
# Measured beside the thesis's columns (the thesis does not report it): reached the end
# without falling, whatever the return; success additionally needs return > threshold.
FINISHED_COLUMNS = ("rough_finished", "flat_finished")
TABLES = {
    "4.1": ("exp1", "exp2", "exp3"),
    "4.2": ("exp2", "exp4"),
    "4.3": ("baseline", "exp1", "exp2", "exp3", "exp4", "exp5", "exp6"),
}


def paper_table(table: str) -> pd.DataFrame:
    paper = pd.read_csv(PAPER_TABLES, dtype={"table": str})
    return paper[paper["table"] == table].drop(columns="table").set_index("exp")


def experiment_name(env_config: dict) -> str:
    """The thesis.yaml entry whose environment this is (terrain and reward scale aside)."""
    from tuning.experiment import load_file

    defaults = {"reward": "velocity", "velocity_dims": "x", "penalty": "drs", "lidar": "new"}
    wanted = {key: env_config.get(key, defaults.get(key)) for key in MATCHED_KEYS}
    for name, entry in load_file(THESIS_EXPERIMENTS).items():
        candidate = entry["config"]["env_config"]
        if wanted["reward"] == "baseline" == candidate["reward"]:
            return name
        if all(candidate.get(key) == wanted[key] for key in MATCHED_KEYS):
            return name
    raise ValueError(f"env_config {wanted} matches no experiment of {THESIS_EXPERIMENTS.name}")


def measured_row(results_dir: pathlib.Path) -> tuple[str, dict]:
    info = yaml.safe_load((results_dir / "evaluation.yaml").read_text())
    summary = pd.read_csv(results_dir / "summary.csv").set_index("terrain")
    row = {}
    for terrain in ("rough", "flat"):
        if terrain in summary.index:
            row[f"{terrain}_success"] = float(summary.loc[terrain, "success_rate"])
            row[f"{terrain}_falling"] = float(summary.loc[terrain, "falling_rate"])
            if "finished_rate" in summary.columns:  # not in evaluations made before it existed
                row[f"{terrain}_finished"] = float(summary.loc[terrain, "finished_rate"])
            row[f"{terrain}_episodes"] = int(summary.loc[terrain, "episodes"])
    gaits = [summary.loc[t, "gait"] for t in ("rough", "flat") if t in summary.index]
    row["gait"] = gaits[0] if gaits else None
    return experiment_name(info["env_config"]), row


def build_table(results_dirs: list[pathlib.Path], table: str = "4.3", paper: bool = False) -> pd.DataFrame:
    """One row per experiment of the table that has results; --paper adds the thesis's
    numbers and the differences (measured - thesis)."""
    if table not in TABLES:
        raise ValueError(f"table must be one of {', '.join(TABLES)}, got {table!r}")
    thesis = paper_table(table)
    measured = dict(measured_row(pathlib.Path(d)) for d in results_dirs)
    rows = []
    for name in TABLES[table]:
        if name not in measured:
            continue
        row = {"Exp.": name, **thesis.loc[name, ["lidar", "target_velocity", "penalty"]].to_dict()}
        row["gait"] = measured[name]["gait"]
        for column in RATE_COLUMNS:
            value = measured[name].get(column)
            row[column] = value
            if paper:
                row[f"{column} (thesis)"] = thesis.loc[name, column]
                row[f"{column} (diff)"] = (
                    None
                    if value is None or pd.isna(thesis.loc[name, column])
                    else (value - thesis.loc[name, column])
                )
        for column in FINISHED_COLUMNS:
            row[column] = measured[name].get(column)
        rows.append(row)
    if not rows:
        raise ValueError(f"none of the results belongs to table {table} ({', '.join(TABLES[table])})")
    return pd.DataFrame(rows)


def _cell(column: str, value) -> str:
    if value is None or (isinstance(value, float) and pd.isna(value)):
        return "N/A"
    if isinstance(value, float):
        return f"{100 * value:+.0f}%" if column.endswith("(diff)") else f"{100 * value:.0f}%"
    return str(value)


def render(frame: pd.DataFrame, fmt: str) -> str:
    if fmt == "csv":
        return frame.to_csv(index=False)
    header = list(frame.columns)
    cells = [[_cell(c, v) for c, v in zip(header, row)] for row in frame.itertuples(index=False)]
    if fmt == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in cells]
        return "\n".join(lines) + "\n"
    if fmt == "latex":
        escape = str.maketrans({"%": r"\%", "_": r"\_", "*": r"$^*$"})
        lines = [r"\begin{tabular}{" + "l" * len(header) + "}", r"\hline"]
        lines.append(" & ".join(h.translate(escape) for h in header) + r" \\ \hline")
        lines += [" & ".join(c.translate(escape) for c in row) + r" \\" for row in cells]
        lines += [r"\hline", r"\end{tabular}"]
        return "\n".join(lines) + "\n"
    raise ValueError(f"format must be markdown, latex or csv, got {fmt!r}")
