"""RESULTS.md's "Where the critic collapses": the rule of tuning/collapse.py replayed over
committed learning curves, per row, and the static penalty against DRS at equal v*."""

import dataclasses

import pandas as pd
from scipy import stats

from analysis import collapses, results
from tests.test_results import _row
from tuning.collapse import NOT_COLLAPSED
from tuning.run_record import RunRecord

ENV = {"reward": "velocity", "penalty": "static", "target_velocity": 4.0, "lidar": "new"}


def _curve(low: range, iterations: int = 400) -> pd.DataFrame:
    """A learning curve whose critic explains nothing in the iterations `low`, 0.8 elsewhere."""
    steps = range(1, iterations + 1)
    return pd.DataFrame(
        {
            "training_iteration": steps,
            "env_steps": [4000.0 * i for i in steps],
            "vf_explained_var_batch": [0.0 if i in low else 0.8 for i in steps],
        }
    )


def test_the_span_runs_from_the_flag_to_the_iteration_the_critic_explains_again():
    assert collapses.collapse_span(_curve(range(0))) == (NOT_COLLAPSED, NOT_COLLAPSED)
    assert collapses.collapse_span(_curve(range(1, 60))) == (NOT_COLLAPSED, NOT_COLLAPSED)  # the early phase
    assert collapses.collapse_span(_curve(range(1, 300))) == (150, 300)
    assert collapses.collapse_span(_curve(range(200, 401))) == (249, NOT_COLLAPSED)  # to the end
    assert collapses.collapse_span(_curve(range(200, 240))) == (NOT_COLLAPSED, NOT_COLLAPSED)  # too short


def _training(row: str, seed: int, penalty: str, collapsed: bool, success: float = 0.5) -> collapses.Training:
    return collapses.Training(
        row=row,
        seed=seed,
        setting=collapses.setting_of({**ENV, "penalty": penalty}),
        reward="velocity",
        penalty=penalty,
        target_velocity=4.0,
        collapsed_at=150 if collapsed else NOT_COLLAPSED,
        explains_again_at=NOT_COLLAPSED,
        last_iteration=1000,
        success={"rough": 0.0 if collapsed else success, "flat": 0.0 if collapsed else success},
    )


def test_static_against_drs_is_fishers_test_of_the_collapse_counts_at_equal_target_velocity():
    static = [_training("exp5", seed, "static", seed < 7) for seed in range(13)]
    drs = [_training("exp6", seed, "drs", False) for seed in range(5)]
    other_velocity = dataclasses.replace(static[0], target_velocity=2.0, row="exp1")
    frame = collapses.static_against_drs([*static, *drs, other_velocity])
    assert len(frame) == 1  # v* = 2 has no DRS row: not compared
    line = frame.iloc[0]
    expected = stats.fisher_exact([[7, 6], [0, 5]]).pvalue
    assert (line["v*"], line["static penalty"], line["DRS"]) == ("4", "7 of 13 (exp5)", "0 of 5 (exp6)")
    assert line["Fisher p"] == f"{expected:.2g}" == "0.1"
    assert line["static collapses more often"] == "cannot be told with these seeds"
    every_static = [_training("exp5", seed, "static", True) for seed in range(10)]
    assert (
        collapses.static_against_drs([*every_static, *drs]).iloc[0]["static collapses more often"] == "holds"
    )


def test_per_row_splits_the_success_between_the_collapsed_seeds_and_the_others():
    trainings = [_training("exp5", 0, "static", False, 0.4), _training("exp5", 1, "static", True)]
    trainings.append(dataclasses.replace(_training("exp5", 2, "static", True), explains_again_at=181))
    line = collapses.per_row(trainings).iloc[0]
    assert line["setting"] == "eq. 4.5, static, v* = 4" and line["collapsed"] == "2 of 3"
    assert line["which"] == "seed 1: 150-1000 (the end); seed 2: 150-181"
    assert line["rough success: collapsed"] == "0 %" and line["rough success: the others"] == "40 %"


def test_results_reads_each_seed_from_its_run_record_and_learning_curve(tmp_path):
    for seed, (penalty, low) in enumerate((("static", range(1, 1001)), ("static", range(0)))):
        row, directory = "exp5", "exp5" if seed == 0 else f"exp5_seed{seed}"
        _row(
            tmp_path,
            row,
            rough=(0 if low else 40, 100 if low else 5),
            flat=(0, 100),
            seed=seed,
            directory_name=directory,
        )
        RunRecord(name=row, entry={"config": {"env_config": {**ENV, "penalty": penalty}}}, seed=seed).write(
            str(tmp_path / directory)
        )
        _curve(low, 1000).to_csv(tmp_path / directory / "learning_curve.csv", index=False)
    (tmp_path / "exp6").mkdir()  # a row without a run record or curve is left out
    text = results.report(tmp_path)
    section = text.split("## Where the critic collapses")[1].split("\n## ")[0]
    assert "| exp5 | eq. 4.5, static, v* = 4 | 1 of 2 | seed 0: 150-1000 (the end) | 0 % | 40 % |" in section
    assert "| exp6 |" not in section and "Fisher" not in section  # no DRS training to compare with
