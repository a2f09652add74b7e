"""`drs table`: the thesis's layout from evaluation results, and --paper numbers taken
from the one data file."""

import pandas as pd
import pytest
import yaml

from analysis.tables import build_table, experiment_name, paper_table, render
from tuning import cli, experiment


def _results(
    tmp_path, name: str, rough: tuple[float, float], flat: tuple[float, float], finished: float | None = None
):
    """A fixture evaluation directory for thesis.yaml's entry `name` (with a finished rate,
    or without, as evaluations made before it existed)."""
    directory = tmp_path / name
    directory.mkdir()
    env_config = experiment.load_file("experiments/thesis.yaml")[name]["config"]["env_config"]
    (directory / "evaluation.yaml").write_text(yaml.safe_dump({"env_config": env_config}))
    summary = pd.DataFrame(
        [
            {
                "terrain": "rough",
                "episodes": 100,
                "success_rate": rough[0],
                "falling_rate": rough[1],
                "gait": "trotting",
            },
            {
                "terrain": "flat",
                "episodes": 100,
                "success_rate": flat[0],
                "falling_rate": flat[1],
                "gait": "trotting",
            },
        ]
    )
    if finished is not None:
        summary["finished_rate"] = finished
    summary.to_csv(directory / "summary.csv", index=False)
    return directory


def test_every_thesis_entry_is_recognised_from_its_env_config():
    for name, entry in experiment.load_file("experiments/thesis.yaml").items():
        assert experiment_name(entry["config"]["env_config"]) == name


def test_table_4_2_layout_and_paper_numbers(tmp_path):
    dirs = [
        _results(tmp_path, "exp4", (0.80, 0.15), (0.90, 0.06)),
        _results(tmp_path, "exp2", (0.7, 0.2), (0.8, 0.1)),
    ]
    frame = build_table(dirs, "4.2", paper=True)
    assert list(frame["Exp."]) == ["exp2", "exp4"]  # the thesis's row order
    assert list(frame.columns[:5]) == ["Exp.", "lidar", "target_velocity", "penalty", "gait"]
    thesis = paper_table("4.2")
    exp4 = frame.set_index("Exp.").loc["exp4"]
    for column in ("rough_success", "rough_falling", "flat_success", "flat_falling"):
        assert exp4[f"{column} (thesis)"] == thesis.loc["exp4", column]
        assert exp4[f"{column} (diff)"] == pytest.approx(exp4[column] - thesis.loc["exp4", column])
    assert exp4["lidar"] == "new" and exp4["target_velocity"] == "[4, 0]"
    markdown = render(frame, "markdown")
    assert "| exp4 | new | [4, 0] | static | trotting | 80% | 85% | -5% |" in markdown
    assert render(frame, "latex").startswith("\\begin{tabular}")
    assert render(frame, "csv").splitlines()[0].startswith("Exp.,lidar")


def test_table_rejects_results_outside_it_and_non_evaluation_dirs(tmp_path, capsys):
    exp6 = _results(tmp_path, "exp6", (0.9, 0.1), (0.9, 0.1))
    assert cli.main(["table", str(exp6), "--table", "4.1"]) == 2
    assert "none of the results belongs to table 4.1" in capsys.readouterr().err
    assert cli.main(["table", str(tmp_path)]) == 2
    assert "not a drs evaluate directory" in capsys.readouterr().err


def test_the_table_shows_finished_without_falling_beside_success(tmp_path):
    frame = build_table([_results(tmp_path, "exp6", (0.1, 0.3), (0.2, 0.2), finished=0.6)], "4.3")
    row = frame.set_index("Exp.").loc["exp6"]
    assert row["rough_success"] == 0.1 and row["rough_finished"] == 0.6 and row["flat_finished"] == 0.6
    (tmp_path / "old").mkdir()
    old = build_table([_results(tmp_path / "old", "exp5", (0.1, 0.3), (0.2, 0.2))], "4.3")
    assert old.set_index("Exp.").loc["exp5", "rough_finished"] is None  # N/A in the table
    assert "N/A" in render(old, "markdown")
