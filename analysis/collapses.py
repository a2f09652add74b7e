"""Which committed trainings' critics collapsed, per row and per reward setting.

A critic counts as collapsed as `drs run` reports it (tuning/collapse.py: explained variance
below 0.005 for 50 iterations in a row after iteration 100), replayed over each committed
learning curve. A collapsed critic gives PPO a constant baseline, and every collapsed seed of
the thesis's rows has scored 0 % success (docs/fidelity.md, "Where the critic collapses").

The rows are grouped by what sets their value targets: the reward (eq. 4.1 or 4.5), the
penalty (static or DRS) and the target velocity v*; the LIDAR and the tracked velocity
components are set aside. At each v* trained with both penalties, Fisher's exact test says
whether the static penalty's trainings collapse more often than DRS's.
"""

import pathlib
from dataclasses import dataclass

import pandas as pd
from scipy import stats

from analysis import statistics, tables
from tuning.collapse import AFTER, NOT_COLLAPSED, THRESHOLD, WINDOW, CriticCollapse
from tuning.run_record import RunRecord

CURVE = "learning_curve.csv"
EXPLAINED_VARIANCE = "vf_explained_var_batch"
REWARD_NAMES = {"baseline": "eq. 4.1", "velocity": "eq. 4.5"}
PENALTY_NAMES = {"static": "static", "drs": "DRS"}


def collapse_span(curve: pd.DataFrame) -> tuple[int, int]:
    """The first iteration at which the rule flags the curve's critic and the iteration at
    which that collapse ends, the critic explaining again (exp4 seed 2: 150 and 903);
    NOT_COLLAPSED for one that never happens."""
    monitor, flagged = CriticCollapse(), NOT_COLLAPSED
    for iteration, value in zip(curve["training_iteration"], curve[EXPLAINED_VARIANCE]):
        now = monitor.update(int(iteration), float(value))["critic_collapsed_at"]
        if flagged == NOT_COLLAPSED:
            flagged = now
        elif now == NOT_COLLAPSED:
            return flagged, int(iteration)
    return flagged, NOT_COLLAPSED


@dataclass(frozen=True)
class Training:
    """One committed training of a row: its setting, its critic, its success rates."""

    row: str
    seed: int
    setting: str  # reward, penalty, v*
    reward: str
    penalty: str
    target_velocity: float
    collapsed_at: int  # NOT_COLLAPSED where the rule never flagged it
    explains_again_at: int  # where that collapse ended; NOT_COLLAPSED where it lasted to the end
    last_iteration: int
    success: dict[str, float]  # per terrain; empty where it is not evaluated yet

    @property
    def collapsed(self) -> bool:
        return self.collapsed_at != NOT_COLLAPSED


def setting_of(env_config: dict) -> str:
    """What sets a row's value targets, as the table names it: "eq. 4.5, static, v* = 4"."""
    reward = REWARD_NAMES.get(env_config["reward"], env_config["reward"])
    penalty = PENALTY_NAMES.get(env_config["penalty"], env_config["penalty"])
    parts = [reward] if env_config["reward"] == "baseline" else [reward, penalty]
    return ", ".join([*parts, f"v* = {env_config['target_velocity']:g}"])


def training(directory: pathlib.Path, row: str, per_seed: pd.DataFrame) -> Training | None:
    """A row directory's training (results/<row>/ or <row>_seed<N>/), its success read off
    `per_seed` (analysis/seeds.py's frame); None without a learning curve that has the
    critic's explained variance, or without a run record."""
    curve_path = directory / CURVE
    record = RunRecord.read(str(directory)) if RunRecord.is_run_dir(directory) else None
    if record is None or not curve_path.is_file():
        return None
    curve = pd.read_csv(curve_path)
    if EXPLAINED_VARIANCE not in curve.columns:
        return None
    env_config = record.entry["config"]["env_config"]
    evaluated = per_seed[(per_seed["Exp."] == row) & (per_seed["seed"] == record.seed)]
    success = {} if evaluated.empty else {t: evaluated.iloc[0][f"{t}_success"] for t in ("rough", "flat")}
    flagged, ended = collapse_span(curve)
    return Training(
        row=row,
        seed=int(record.seed),
        setting=setting_of(env_config),
        reward=env_config["reward"],
        penalty=env_config["penalty"],
        target_velocity=float(env_config["target_velocity"]),
        collapsed_at=flagged,
        explains_again_at=ended,
        last_iteration=int(curve["training_iteration"].iloc[-1]),
        success=success,
    )


def _percent(values: list[float]) -> str:
    return f"{100 * sum(values) / len(values):.0f} %" if values else "-"


def per_row(trainings: list[Training]) -> pd.DataFrame:
    """Per row: its setting, how many of its trainings collapsed, which (seed: the iteration
    flagged and the one it explains again), and the mean success of its collapsed seeds and
    of the others."""
    lines = []
    for row in dict.fromkeys(t.row for t in trainings):
        runs = [t for t in trainings if t.row == row]
        collapsed = [t for t in runs if t.collapsed]
        which = "; ".join(
            f"seed {t.seed}: {t.collapsed_at}-"
            + (
                f"{t.last_iteration} (the end)"
                if t.explains_again_at == NOT_COLLAPSED
                else f"{t.explains_again_at}"
            )
            for t in collapsed
        )
        line = {
            "row": row,
            "setting": runs[0].setting,
            "collapsed": f"{len(collapsed)} of {len(runs)}",
            "which": which or "-",
        }
        for terrain in ("rough", "flat"):
            for label, group in (
                ("collapsed", collapsed),
                ("the others", [t for t in runs if not t.collapsed]),
            ):
                scored = [t.success[terrain] for t in group if t.success]
                line[f"{terrain} success: {label}"] = _percent(scored)
        lines.append(line)
    return pd.DataFrame(lines)


def static_against_drs(trainings: list[Training]) -> pd.DataFrame:
    """At each target velocity trained with both penalties under eq. 4.5: the static
    penalty's collapses against DRS's, Fisher's exact test (two-sided) and its verdict on
    "the static penalty collapses more often"."""
    lines = []
    velocity_rows = [t for t in trainings if t.reward == "velocity"]
    for target in sorted({t.target_velocity for t in velocity_rows}):
        groups = {
            penalty: [t for t in velocity_rows if t.target_velocity == target and t.penalty == penalty]
            for penalty in ("static", "drs")
        }
        if not all(groups.values()):
            continue
        counts = {penalty: (sum(t.collapsed for t in group), len(group)) for penalty, group in groups.items()}
        (static, static_n), (drs, drs_n) = counts["static"], counts["drs"]
        p_value = float(stats.fisher_exact([[static, static_n - static], [drs, drs_n - drs]]).pvalue)
        rows = {penalty: ", ".join(dict.fromkeys(t.row for t in group)) for penalty, group in groups.items()}
        lines.append(
            {
                "v*": f"{target:g}",
                "static penalty": f"{static} of {static_n} ({rows['static']})",
                "DRS": f"{drs} of {drs_n} ({rows['drs']})",
                "Fisher p": f"{p_value:.2g}",
                "static collapses more often": statistics.verdict(p_value, static / static_n > drs / drs_n),
            }
        )
    return pd.DataFrame(lines)


def section(directories: dict[str, list[pathlib.Path]], per_seed: pd.DataFrame) -> list[str]:
    """RESULTS.md's section on the collapsed critics of the rows' committed trainings
    (`directories`: per row, its seeds' directories; `per_seed`: their evaluations' rates)."""
    trainings = [
        found
        for row, seeds in directories.items()
        for directory in seeds
        if (found := training(directory, row, per_seed)) is not None
    ]
    if not trainings:
        return []
    lines = [
        "",
        "## Where the critic collapses",
        "",
        f"A critic counts as collapsed where its explained variance stayed below {THRESHOLD:g} for "
        f"{WINDOW} iterations in a row after iteration {AFTER}, as `drs run` reports it "
        "(tuning/collapse.py), replayed over each committed learning curve. Which: each collapsed "
        "seed's iterations from the one it was flagged at to the one its critic explained again. "
        "Success: the mean over the seeds' evaluations.",
        "",
        tables.render(per_row(trainings), "markdown").rstrip(),
    ]
    tests = static_against_drs(trainings)
    if not tests.empty:
        lines += [
            "",
            "The rows grouped by reward, penalty and v* (the LIDAR and the tracked velocity components set "
            "aside): at equal v*, the static penalty's trainings against DRS's, Fisher's exact test. A "
            "reading of the committed seeds, not one of the thesis's conclusions.",
            "",
            tables.render(tests, "markdown").rstrip(),
        ]
    return lines
