"""Tables 4.1-4.3 in the thesis's layout from `drs evaluate` results.

    drs table RESULTS... [--table 4.3] [--format markdown|latex|csv] [--paper]
                         [--duplicates error|latest|all]

Each RESULTS is an evaluation directory (summary.csv + evaluation.yaml). Its row is the
experiment its run record names (evaluation.yaml's `experiment`, written by `drs
evaluate` from drs_run.yaml). An evaluation whose env or PPO settings (its run record's)
differ from that experiment's entry in experiments/thesis.yaml is a variant, labelled with
what differs; so is, in a table, one whose budget differs (the evaluated checkpoint's
iteration against the entry's stop.training_iteration).
experiments/thesis.yaml is looked for beside the code, then in the working directory;
without it no row can be placed, and the table is refused in one line.
"""

import pathlib
import sys
from dataclasses import dataclass
from typing import Any

import pandas as pd

from analysis.evaluation import EvaluationRecord
from analysis.protocol import EPISODES_PER_TERRAIN, seed_range
from envs.config import EnvConfig
from envs.terrain import TERRAIN_KINDS
from tuning.checkpoints import DEFAULTS_OF_OLDER_CHECKPOINTS
from tuning.errors import ConfigError
from tuning.experiment import Experiment
from tuning.experiment_file import load_file
from tuning.run_record import RunRecord

PAPER_TABLES = pathlib.Path(__file__).parent / "thesis_tables.csv"
THESIS_FILE = pathlib.Path("experiments") / "thesis.yaml"
# Where thesis.yaml is: beside the code (a checkout, or a package that ships it), else in
# the working directory (the repository of an installed copy: the docker image's /opt/drs).
THESIS_LOCATIONS = (pathlib.Path(__file__).parent.parent / THESIS_FILE, THESIS_FILE)
RATE_COLUMNS = ("rough_success", "rough_falling", "flat_success", "flat_falling")
# Measured beside the thesis's columns (the thesis does not report it): reached the end
# without falling, whatever the return; success additionally needs return > threshold.
FINISHED_COLUMNS = ("rough_finished", "flat_finished")
TABLES = {
    "4.1": ("exp1", "exp2", "exp3"),
    "4.2": ("exp2", "exp4"),
    "4.3": ("baseline", "exp1", "exp2", "exp3", "exp4", "exp5", "exp6"),
}
DUPLICATE_POLICIES = ("error", "latest", "all")
# Env parameters that do not make a different row: the terrain an evaluation chose, and
# which implementation ran the PD loop and LIDAR (compiled or Python: the same results, bit for bit).
NOT_A_VARIANT = ("terrain", "inner_loops")
# A run's settings that make a variant where they differ from the entry's: what the update
# computes (vf_clip's meaning, the initial weights; the lean learner and sampler compute
# RLlib's) and every setting of config but these: the env (compared on its own), the
# training seed (a row's seeds are one row, analysis/seeds.py), how many processes and envs
# sample the batch (the batch and each env's fragment stay the same), the learner's own
# options (compile_update, jax_update, a --restore origin), the evaluation during training.
VARIANT_ENTRY_KEYS = ("vf_clip", "model_init")
NOT_A_PPO_VARIANT = (
    "env_config",
    "seed",
    "num_env_runners",
    "num_envs_per_env_runner",
    "num_cpus_per_env_runner",
    "learner_config_dict",
    "evaluation_interval",
)


@dataclass
class Measured:
    """One evaluation directory's row."""

    source: pathlib.Path
    record: EvaluationRecord  # its evaluation.yaml, read once
    experiment: str  # the thesis.yaml entry (or the recorded name of another file's entry)
    variant: str  # "" for the entry's settings as thesis.yaml defines them, else "key=value, ..."
    values: dict[str, Any]
    budget: str = ""  # "" for the entry's budget, else "iterations=N"

    @property
    def label(self) -> str:
        """The row over the seeds (analysis/seeds.py, which shows each seed's iteration)."""
        return f"{self.experiment} ({self.variant})" if self.variant else self.experiment

    @property
    def table_label(self) -> str:
        """The row of a table: the thesis's only with its settings and its budget."""
        differs = ", ".join(filter(None, (self.variant, self.budget)))
        return f"{self.experiment} ({differs})" if differs else self.experiment


def paper_table(table: str) -> pd.DataFrame:
    paper = pd.read_csv(PAPER_TABLES, dtype={"table": str})
    return paper[paper["table"] == table].drop(columns="table").set_index("exp")


def thesis_entries() -> dict[str, dict]:
    """experiments/thesis.yaml's entries; ConfigError where it is not to be found (without
    it no row could say whether it is the thesis's settings or a variant)."""
    for path in THESIS_LOCATIONS:
        if path.is_file():
            return load_file(path)
    places = " nor ".join(str(path.resolve()) for path in THESIS_LOCATIONS)
    raise ConfigError(f"{THESIS_FILE} is neither {places}: the rows are labelled against it")


def full_env_config(env_config: dict) -> dict:
    """Every env parameter, defaults filled in (the env's own signature), terrain aside."""
    full = {**EnvConfig.defaults(), **DEFAULTS_OF_OLDER_CHECKPOINTS, **env_config}
    return {key: value for key, value in full.items() if key not in NOT_A_VARIANT}


def differences(env_config: dict, entry_env_config: dict) -> dict:
    """The env parameters in which an evaluated env differs from an entry's."""
    evaluated, entry = full_env_config(env_config), full_env_config(entry_env_config)
    return {
        key: evaluated.get(key)
        for key in sorted(set(evaluated) | set(entry))
        if evaluated.get(key) != entry.get(key)
    }


def _flat(config: dict, prefix: str = "") -> dict:
    """Nested settings as dotted keys: {"_model_config.fcnet_hiddens": [256, 256], ...}."""
    flat = {}
    for key, value in config.items():
        if isinstance(value, dict):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def training_differences(record: RunRecord | None, entry: dict) -> dict:
    """The PPO settings in which a run (its record) differs from a thesis.yaml entry; a
    setting the run left to RLlib's default shows as None."""
    if record is None:
        return {}
    run, thesis = record.experiment(), Experiment(name="thesis", **entry)
    changed = {
        key: getattr(run, key) for key in VARIANT_ENTRY_KEYS if getattr(run, key) != getattr(thesis, key)
    }
    ours, theirs = (
        _flat({key: value for key, value in e.config.items() if key not in NOT_A_PPO_VARIANT})
        for e in (run, thesis)
    )
    for key in sorted(set(ours) | set(theirs)):
        if ours.get(key) != theirs.get(key):
            changed[key] = ours.get(key)
    return changed


def budget_difference(entry: dict, iteration: int) -> str:
    """The label "iterations=N" where the evaluated checkpoint's iteration is not the entry's budget."""
    budget = entry.get("stop", {}).get("training_iteration")
    return "" if budget is None or iteration == budget else f"iterations={iteration}"


def measured_row(results_dir: pathlib.Path, entries: dict[str, dict]) -> Measured:
    """An evaluation directory's row: its rates, labelled with the experiment its record
    names and with what differs from that experiment's entry in `entries` (thesis.yaml's)."""
    results_dir = pathlib.Path(results_dir)
    record = EvaluationRecord.read(results_dir)
    if record.experiment is None:
        raise ConfigError(
            f"{results_dir}: the evaluated checkpoint had no run record, so no experiment to make a row of"
        )
    summary = pd.read_csv(results_dir / EvaluationRecord.SUMMARY).set_index("terrain")
    values: dict[str, Any] = {}
    for terrain in TERRAIN_KINDS:
        if terrain not in summary.index:
            continue
        for rate in ("success", "falling", "finished"):
            if f"{rate}_rate" not in summary.columns:  # finished: not in evaluations made before it
                continue
            values[f"{terrain}_{rate}"] = float(summary.loc[terrain, f"{rate}_rate"])
            for bound in ("low", "high"):
                if f"{rate}_{bound}" in summary.columns:
                    values[f"{terrain}_{rate}_{bound}"] = float(summary.loc[terrain, f"{rate}_{bound}"])
        values[f"{terrain}_episodes"] = int(summary.loc[terrain, "episodes"])
    gaits = [summary.loc[t, "gait"] for t in TERRAIN_KINDS if t in summary.index]
    values["gait"] = gaits[0] if gaits else None
    name, variant, budget = record.experiment, "", ""
    if name in entries:
        entry = entries[name]
        changed = {
            **differences(record.env_config, entry["config"]["env_config"]),
            **training_differences(record.run(results_dir), entry),
        }
        variant = ", ".join(f"{key}={value}" for key, value in changed.items())
        budget = budget_difference(entry, record.iteration)
    return Measured(results_dir, record, name, variant, values, budget)


def choose(measured: list[Measured], duplicates: str) -> list[Measured]:
    """One evaluation per row: two of the same row are an error unless `duplicates` says
    to keep the latest or to show all."""
    if duplicates not in DUPLICATE_POLICIES:
        raise ValueError(f"duplicates must be one of {DUPLICATE_POLICIES}, got {duplicates!r}")
    by_label: dict[str, list[Measured]] = {}
    for row in measured:
        by_label.setdefault(row.table_label, []).append(row)
    chosen = []
    for label, rows in by_label.items():
        if len(rows) > 1 and duplicates == "error":
            sources = ", ".join(str(row.source) for row in rows)
            raise ValueError(
                f"{len(rows)} evaluations of {label}: {sources}; "
                "choose one, or pass --duplicates latest or --duplicates all"
            )
        chosen += [max(rows, key=lambda row: row.record.evaluated)] if duplicates == "latest" else rows
    return chosen


def build_table(
    results_dirs: list[pathlib.Path], table: str = "4.3", paper: bool = False, duplicates: str = "error"
) -> pd.DataFrame:
    """One row per experiment of the table that has results, in the thesis's order, each
    variant after its experiment; --paper adds the thesis's numbers and the differences
    (measured - thesis) to the rows that are the thesis's settings."""
    if table not in TABLES:
        raise ValueError(f"table must be one of {', '.join(TABLES)}, got {table!r}")
    thesis, entries = paper_table(table), thesis_entries()
    measured = choose([measured_row(pathlib.Path(d), entries) for d in results_dirs], duplicates)
    for row in measured:
        if row.experiment not in TABLES[table]:
            print(
                f"drs table: {row.source}: {row.table_label} is not a row of table {table}; left out",
                file=sys.stderr,
            )
    order = {name: index for index, name in enumerate(TABLES[table])}
    in_table = sorted(
        (r for r in measured if r.experiment in order), key=lambda r: (order[r.experiment], r.table_label)
    )
    if not in_table:
        raise ValueError(f"none of the results belongs to table {table} ({', '.join(TABLES[table])})")
    rows = []
    for row in in_table:
        name = row.experiment
        out = {"Exp.": row.table_label, **thesis.loc[name, ["lidar", "target_velocity", "penalty"]].to_dict()}
        out["gait"] = row.values["gait"]
        for column in RATE_COLUMNS:
            value = row.values.get(column)
            out[column] = value
            for bound in ("low", "high"):
                if f"{column}_{bound}" in row.values:
                    out[f"{column}_{bound}"] = row.values[f"{column}_{bound}"]
            if paper:
                reported = None if row.table_label != name else thesis.loc[name, column]
                out[f"{column} (thesis)"] = reported
                out[f"{column} (diff)"] = (
                    None if value is None or reported is None or pd.isna(reported) else value - reported
                )
        for column in FINISHED_COLUMNS:
            out[column] = row.values.get(column)
        if duplicates == "all":
            out["source"] = str(row.source)
        rows.append(out)
    return pd.DataFrame(rows)


def _percent(value) -> str:
    return "N/A" if value is None or pd.isna(value) else f"{100 * value:.0f}%"


def _cell(column: str, value) -> str:
    if value is None or (isinstance(value, float) and pd.isna(value)):
        return "N/A"
    if isinstance(value, float):
        return f"{100 * value:+.0f}%" if column.endswith("(diff)") else _percent(value)
    return str(value)


def _displayed(frame: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    """Header and cells for markdown and LaTeX: a rate with its 95 % Wilson interval in one
    cell, "4% (2-10)"; csv keeps the bounds as columns of their own."""
    bounds = {c for c in frame.columns if c.endswith(("_low", "_high"))}
    header = [c for c in frame.columns if c not in bounds]
    cells = []
    for _, row in frame.iterrows():
        line = []
        for column in header:
            text = _cell(column, row[column])
            low, high = row.get(f"{column}_low"), row.get(f"{column}_high")
            if text != "N/A" and low is not None and not pd.isna(low):
                text += f" ({100 * low:.0f}-{100 * high:.0f})"
            line.append(text)
        cells.append(line)
    return header, cells


# LaTeX headers: the thesis's words for the columns, grouped under Rough / Flat terrain.
LATEX_NAMES = {
    "Exp.": "Exp.",
    "lidar": "LIDAR",
    "target_velocity": r"$\mathbf{v}^*$ (m/s)",
    "penalty": "Penalty",
    "gait": "Gait",
    "success": "Success",
    "falling": "Falling",
    "finished": "Finished",
    "source": "Source",
}


def _latex_header(column: str) -> tuple[str, str]:
    """(group, name): "rough_success (thesis)" -> ("Rough terrain", "Success (thesis)")."""
    for terrain in TERRAIN_KINDS:
        if column.startswith(f"{terrain}_"):
            name, _, suffix = column.removeprefix(f"{terrain}_").partition(" ")
            return f"{terrain.capitalize()} terrain", " ".join(filter(None, (LATEX_NAMES[name], suffix)))
    return "", LATEX_NAMES.get(column, _latex_escape(column))


def _latex_escape(text: str) -> str:
    return text.translate(str.maketrans({"%": r"\%", "_": r"\_", "&": r"\&", "#": r"\#"}))


def render_latex(frame: pd.DataFrame, caption: str, label: str) -> str:
    """A booktabs table through pandas' Styler: the rates as in markdown (with their
    intervals), grouped rough / flat headers, a caption and a label."""
    header, cells = _displayed(frame)
    groups = ["", *(f"{terrain.capitalize()} terrain" for terrain in TERRAIN_KINDS)]
    order = sorted(range(len(header)), key=lambda i: groups.index(_latex_header(header[i])[0]))
    columns = pd.MultiIndex.from_tuples([_latex_header(header[i]) for i in order])
    body = pd.DataFrame([[_latex_escape(row[i]) for i in order] for row in cells], columns=columns)
    styler = body.style.hide(axis="index")
    return styler.to_latex(
        hrules=True,  # booktabs: \toprule, \midrule, \bottomrule
        column_format="l" * len(header),
        multicol_align="c",
        caption=caption,
        label=label,
        position_float="centering",
    )


def render(frame: pd.DataFrame, fmt: str, table: str = "4.3") -> str:
    if fmt == "csv":
        return frame.to_csv(index=False)
    header, cells = _displayed(frame)
    if fmt == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in cells]
        return "\n".join(lines) + "\n"
    if fmt == "latex":
        caption = (
            f"Success and falling rates (the thesis's table {table}) of the deterministic policy, "
            f"{EPISODES_PER_TERRAIN} episodes per terrain (terrain seeds {seed_range()}), with 95 \\% Wilson "
            "intervals."
        )
        return render_latex(frame, caption, f"tab:table-{table.replace('.', '-')}")
    raise ValueError(f"format must be markdown, latex or csv, got {fmt!r}")
