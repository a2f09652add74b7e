"""`drs seeds`: several training seeds of one experiment, per seed and aggregated (mean and
interquartile mean with a bootstrap interval over the seeds)."""

from dataclasses import replace

import numpy as np
import pytest
import yaml

from analysis import cli, seeds
from analysis.evaluation import EvaluationRecord
from tests.test_tables import _results
from tuning.errors import ConfigError


def _seed_results(tmp_path, name: str, seed: int, rough_success: float, flat_success: float):
    directory = _results(
        tmp_path,
        name,
        (rough_success, 0.05),
        (flat_success, 0.02),
        recorded=name,
        directory_name=f"{name}_seed{seed}",
    )
    info = yaml.safe_load((directory / "evaluation.yaml").read_text())
    (directory / "evaluation.yaml").write_text(yaml.safe_dump({**info, "training_seed": seed}))
    return directory


def test_interquartile_mean_cuts_a_quarter_from_each_end():
    assert seeds.interquartile_mean(np.array([0.0, 0.5, 0.6, 1.0])) == pytest.approx(0.55)
    assert seeds.interquartile_mean(np.array([0.2, 0.9, 0.4])) == pytest.approx(0.5)  # n < 4: the mean
    values = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 100.0])
    assert seeds.interquartile_mean(values) == pytest.approx(np.mean(values[2:7]))  # the outlier is cut


def test_the_bootstrap_interval_brackets_the_estimate_and_narrows_with_agreeing_seeds():
    rng = np.random.default_rng(0)
    low, high = seeds.bootstrap_interval(np.array([0.6, 0.7, 0.8]), np.mean, 2000, rng)
    assert 0.6 - 1e-12 <= low < 0.7 < high <= 0.8 + 1e-12  # within the seeds, rounding aside
    assert seeds.bootstrap_interval(np.array([0.7, 0.7, 0.7]), np.mean, 200, rng) == pytest.approx((0.7, 0.7))


def test_seeds_are_reported_each_and_over_all(tmp_path):
    directories = [
        _seed_results(tmp_path, "exp6", seed, rough, flat)
        for seed, rough, flat in ((0, 0.68, 0.77), (1, 0.50, 0.60), (2, 0.80, 0.90))
    ]
    directories.append(_seed_results(tmp_path, "exp5", 0, 0.40, 0.45))
    frame = seeds.per_seed(directories)
    assert frame[["Exp.", "seed"]].values.tolist() == [["exp5", 0], ["exp6", 0], ["exp6", 1], ["exp6", 2]]
    aggregated = seeds.aggregate(frame, resamples=500).set_index("Exp.")
    assert aggregated.loc["exp6", "seeds"] == "0, 1, 2"
    assert aggregated.loc["exp6", "rough_success_mean"] == pytest.approx((0.68 + 0.50 + 0.80) / 3)
    assert aggregated.loc["exp6", "flat_success_iqm"] == pytest.approx((0.77 + 0.60 + 0.90) / 3)
    assert (
        0.50
        <= aggregated.loc["exp6", "rough_success_mean_low"]
        < aggregated.loc["exp6", "rough_success_mean"]
    )
    assert (
        aggregated.loc["exp5", "rough_success_mean_low"] == aggregated.loc["exp5", "rough_success_mean_high"]
    )
    # The same intervals every time: the resampling is seeded.
    again = seeds.aggregate(frame, resamples=500).set_index("Exp.")
    assert again.loc["exp6", "rough_success_mean_low"] == aggregated.loc["exp6", "rough_success_mean_low"]


def test_drs_seeds_prints_both_tables_and_refuses_a_seed_given_twice(tmp_path, capsys):
    first = _seed_results(tmp_path, "exp6", 0, 0.68, 0.77)
    second = _seed_results(tmp_path, "exp6", 1, 0.50, 0.60)
    assert cli.main(["seeds", str(first), str(second), "--resamples", "300"]) == 0
    output = capsys.readouterr().out
    assert "Per seed:" in output and "Over the seeds" in output
    assert "59% (50-68)" in output  # rough success: mean of 68 % and 50 %, interval over the two seeds
    (tmp_path / "again").mkdir()
    copy = _seed_results(tmp_path / "again", "exp6", 1, 0.55, 0.65)
    assert cli.main(["seeds", str(first), str(second), str(copy)]) == 2
    assert "exp6 seed 1 is evaluated more than once" in capsys.readouterr().err


def test_an_evaluation_without_a_training_seed_is_named(tmp_path, capsys):
    directory = _results(tmp_path, "exp6", (0.7, 0.05), (0.8, 0.02), recorded="exp6")
    assert cli.main(["seeds", str(directory)]) == 2
    assert "names no training seed" in capsys.readouterr().err


def test_an_evaluation_of_an_older_format_is_one_line(tmp_path):
    """Evaluations written before evaluation.yaml named the seed and the iteration were
    migrated (results/): what is left of that format is refused, not guessed at."""
    row = tmp_path / "exp6_seed2"
    row.mkdir()
    evaluation = _results(row, "exp6", (0.7, 0.05), (0.8, 0.02), directory_name="evaluation")
    info = yaml.safe_load((evaluation / "evaluation.yaml").read_text())
    info.pop("training_seed")
    (evaluation / "evaluation.yaml").write_text(yaml.safe_dump(info))
    with pytest.raises(ConfigError, match="damaged evaluation, or one of an older drs"):
        seeds.per_seed([evaluation])


def test_each_seed_says_which_iteration_was_evaluated(tmp_path):
    # A seed stopped early is evaluated at a checkpoint of its own: the per-seed table shows
    # the iteration its evaluation recorded (its checkpoint need not be there).
    directories = [_seed_results(tmp_path, "exp5", seed, 0.4, 0.5) for seed in (0, 1, 2)]
    for directory, iteration in zip(directories, (1000, 136, 500)):
        replace(EvaluationRecord.read(directory), iteration=iteration).write(directory)
    frame = seeds.per_seed(directories)
    assert frame["iteration"].tolist() == ["1000", "136", "500"]
    assert "| exp5 | 1 | 136 | 40%" in seeds.render(frame, seeds.aggregate(frame, resamples=10), "markdown")
