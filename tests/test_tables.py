"""`drs table`: the thesis's layout from evaluation results, and --paper numbers taken
from the one data file."""

import pathlib
import pickle
import shutil
import subprocess
from dataclasses import replace

import pandas as pd
import pytest
import yaml

from analysis import cli, tables
from analysis.evaluation import EvaluationRecord
from analysis.tables import build_table, paper_table, render
from tuning import experiment_file


def evaluation_record(name: str, **changes) -> EvaluationRecord:
    """What `drs evaluate` records of a checkpoint of thesis.yaml's entry `name` at its
    budget, with `changes` to the record's fields or, for other keys, to its env_config."""
    entry = experiment_file.load_file("experiments/thesis.yaml")[name]
    fields = {key: changes.pop(key) for key in list(changes) if key in EvaluationRecord.__dataclass_fields__}
    record = EvaluationRecord(
        experiment=name,
        training_seed=None,
        run_record=None,
        checkpoint="../checkpoint_000099",
        iteration=entry["stop"]["training_iteration"],
        env_config={**entry["config"]["env_config"], **changes},
        terrains=("rough", "flat"),
        episodes_per_terrain=100,
        seeds="1000..1099",
        policy="deterministic (the Gaussian's mean)",
        evaluated="2026-12-01T10:00:00",
    )
    return replace(record, **fields)


def _results(
    tmp_path,
    name: str,
    rough: tuple[float, float],
    flat: tuple[float, float],
    finished: float | None = None,
    recorded: str | None = None,
    evaluated: str = "2026-12-01T10:00:00",
    directory_name: str | None = None,
    **env_changes,
):
    """A fixture evaluation directory for thesis.yaml's entry `name` (with a finished rate,
    or without, as evaluations made before it existed) at the entry's budget; `recorded` is
    the experiment its evaluation.yaml names (default: `name`)."""
    directory = tmp_path / (directory_name or name)
    directory.mkdir()
    evaluation_record(name, experiment=recorded or name, evaluated=evaluated, **env_changes).write(directory)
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
    _check_latex(render(frame, "latex", "4.2"), tmp_path)
    assert render(frame, "csv").splitlines()[0].startswith("Exp.,lidar")


def _check_latex(latex: str, tmp_path: pathlib.Path) -> None:
    """Booktabs rules, grouped terrain headers, the thesis's words, a caption and a label;
    compiled where pdflatex is installed."""
    for part in (r"\toprule", r"\midrule", r"\bottomrule", r"\caption{", r"\label{tab:table-4-2}"):
        assert part in latex, part
    assert r"\multicolumn{7}{c}{Rough terrain} & \multicolumn{7}{c}{Flat terrain}" in latex
    assert r"$\mathbf{v}^*$ (m/s)" in latex and "Success (thesis)" in latex and r"\hline" not in latex
    assert "rough" not in latex.replace("Rough", "")  # no raw identifiers
    assert r"exp4 & new & [4, 0] & static & trotting & 80\%" in latex
    if shutil.which("pdflatex"):
        document = (
            "\\documentclass{article}\\usepackage{booktabs}\\begin{document}" + latex + "\\end{document}"
        )
        (tmp_path / "table.tex").write_text(document)
        run = subprocess.run(
            ["pdflatex", "-interaction=nonstopmode", "table.tex"], cwd=tmp_path, capture_output=True
        )
        assert run.returncode == 0, run.stdout[-2000:]


def test_a_damaged_evaluation_is_one_line(tmp_path, capsys):
    empty = _results(tmp_path, "exp6", (0.9, 0.1), (0.9, 0.1))
    (empty / "evaluation.yaml").write_text("")
    assert cli.main(["table", str(empty)]) == 2
    assert "damaged evaluation" in capsys.readouterr().err
    (tmp_path / "b").mkdir()
    no_terrain = _results(tmp_path / "b", "exp6", (0.9, 0.1), (0.9, 0.1))
    summary = pd.read_csv(no_terrain / "summary.csv").drop(columns="terrain")
    summary.to_csv(no_terrain / "summary.csv", index=False)
    assert cli.main(["table", str(no_terrain)]) == 2
    assert "lacks terrain" in capsys.readouterr().err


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


def test_rows_are_the_experiments_the_run_records_name(tmp_path):
    # An evaluation recorded as exp5 is exp5's row, whatever its env (here exp6's) says.
    frame = build_table([_results(tmp_path, "exp5", (0.5, 0.2), (0.6, 0.1), recorded="exp5")], "4.3")
    assert list(frame["Exp."]) == ["exp5"]


def test_a_variant_is_labelled_with_what_differs_and_not_compared_with_the_thesis(tmp_path):
    dirs = [
        _results(tmp_path, "exp6", (0.9, 0.05), (0.9, 0.05), recorded="exp6"),
        _results(
            tmp_path, "exp6", (0.4, 0.5), (0.5, 0.4), recorded="exp6", directory_name="v", fall_penalty=-100.0
        ),
    ]
    frame = build_table(dirs, "4.3", paper=True).set_index("Exp.")
    assert list(frame.index) == ["exp6", "exp6 (fall_penalty=-100.0)"]
    assert frame.loc["exp6", "rough_success (thesis)"] == 0.91
    assert pd.isna(frame.loc["exp6 (fall_penalty=-100.0)", "rough_success (thesis)"])
    assert frame.loc["exp6 (fall_penalty=-100.0)", "rough_success"] == 0.4


def test_which_inner_loops_ran_is_not_a_variant(tmp_path):
    """The compiled and the Python inner loops give the same results (tests/test_compiled.py):
    a run on either is the thesis row, while any other env parameter makes a variant."""
    dirs = [
        _results(tmp_path, "exp6", (0.9, 0.05), (0.9, 0.05), recorded="exp6", inner_loops="python"),
        _results(tmp_path, "exp6", (0.4, 0.5), (0.5, 0.4), recorded="exp6", directory_name="v", lidar="old"),
    ]
    frame = build_table(dirs, "4.3", paper=True, duplicates="all").set_index("Exp.")
    assert list(frame.index) == ["exp6", "exp6 (lidar=old)"]


def _trained_row(tmp_path, row: str, iteration: int, stop: int, **config) -> pathlib.Path:
    """A results row of exp6 as `drs publish` lays it out: its run record (thesis.yaml's
    entry with `config` changed and stopped at `stop`) and the evaluation of its checkpoint
    at `iteration` (the checkpoint itself is not needed: the evaluation records both)."""
    entry = experiment_file.load_file("experiments/thesis.yaml")["exp6"]
    entry = {**entry, "config": {**entry["config"], **config}, "stop": {"training_iteration": stop}}
    record = {"name": row, "experiment_name": "exp6", "seed": entry["config"]["seed"], "experiment": entry}
    (tmp_path / row).mkdir()
    (tmp_path / row / "drs_run.yaml").write_text(yaml.safe_dump(record))
    evaluation = _results(tmp_path, "exp6", (0.9, 0.05), (0.9, 0.05), directory_name=f"{row}/evaluation")
    recorded = EvaluationRecord.read(evaluation)
    evaluated = replace(
        recorded, iteration=iteration, checkpoint="../checkpoint_000001", run_record="../drs_run.yaml"
    )
    evaluated.write(evaluation)
    return evaluation


def test_a_run_with_other_ppo_settings_or_budget_is_a_variant_not_the_thesis_row(tmp_path, capsys):
    smoke = _trained_row(
        tmp_path,
        "smoke",
        iteration=2,
        stop=2,
        train_batch_size=200,
        minibatch_size=100,
        num_epochs=1,
        _model_config={"fcnet_hiddens": [32, 32], "fcnet_activation": "tanh"},
    )
    frame = build_table([smoke], "4.3", paper=True).set_index("Exp.")
    label = (
        "exp6 (_model_config.fcnet_hiddens=[32, 32], minibatch_size=100, num_epochs=1, "
        "train_batch_size=200, iterations=2)"
    )
    assert list(frame.index) == [label]
    assert pd.isna(frame.loc[label, "rough_success (thesis)"])  # not beside the thesis's 91 %
    # Stopped early at the thesis's settings: still not the thesis's budget.
    early = _trained_row(tmp_path, "early", iteration=500, stop=1000)
    assert list(build_table([early], "4.3")["Exp."]) == ["exp6 (iterations=500)"]
    # Another seed, other sampling processes, the full budget: the thesis's row.
    thesis = _trained_row(tmp_path, "thesis", iteration=1000, stop=1000, seed=3, num_env_runners=8)
    frame = build_table([thesis], "4.3", paper=True)
    assert list(frame["Exp."]) == ["exp6"] and frame.loc[0, "rough_success (thesis)"] == 0.91
    assert cli.main(["table", "--paper", str(smoke)]) == 0
    assert f"| {label} |" in capsys.readouterr().out


def test_two_evaluations_of_one_experiment_are_refused_unless_asked_for(tmp_path, capsys):
    dirs = [
        _results(
            tmp_path, "exp6", (0.9, 0.05), (0.9, 0.05), recorded="exp6", evaluated="2026-12-01T10:00:00"
        ),
        _results(
            tmp_path,
            "exp6",
            (0.2, 0.7),
            (0.3, 0.6),
            recorded="exp6",
            evaluated="2026-12-02T10:00:00",
            directory_name="b",
        ),
    ]
    for order in (dirs, dirs[::-1]):
        with pytest.raises(ValueError, match="2 evaluations of exp6"):
            build_table(order, "4.3")
        latest = build_table(order, "4.3", duplicates="latest")
        assert list(latest["rough_success"]) == [0.2]  # the later evaluation, whatever the order
        shown = build_table(order, "4.3", duplicates="all")
        assert sorted(shown["rough_success"]) == [0.2, 0.9] and set(shown["source"]) == {str(d) for d in dirs}
    assert cli.main(["table", *map(str, dirs)]) == 2
    assert "--duplicates latest" in capsys.readouterr().err


def test_an_evaluation_outside_the_table_is_reported_and_left_out(tmp_path, capsys):
    dirs = [
        _results(tmp_path, "exp6", (0.9, 0.05), (0.9, 0.05), recorded="exp6"),
        _results(tmp_path, "exp5", (0.5, 0.2), (0.6, 0.1), recorded="my_sweep"),
    ]
    frame = build_table(dirs, "4.3")
    assert list(frame["Exp."]) == ["exp6"]
    assert "my_sweep is not a row of table 4.3; left out" in capsys.readouterr().err


@pytest.mark.smoke
def test_committed_evaluations_name_their_experiments_and_iterations():
    frame = build_table(["results/exp6/evaluation"], "4.3", paper=True)
    assert list(frame["Exp."]) == ["exp6"]
    per_second = build_table(["results/qddot_per_second/evaluation"], "4.3")
    assert list(per_second["Exp."]) == ["exp6 (joint_acceleration_unit=per_second, iterations=250)"]
    cells = render(frame, "markdown").splitlines()[2]
    assert "% (" in cells  # a rate with its Wilson interval


def test_without_thesis_yaml_the_table_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    """Before: rows were made without it, and a variant lost its label without a word."""
    variant = _results(tmp_path, "exp6", (0.4, 0.5), (0.5, 0.4), fall_penalty=-100.0)
    assert list(build_table([variant], "4.3")["Exp."]) == ["exp6 (fall_penalty=-100.0)"]
    monkeypatch.setattr(tables, "THESIS_LOCATIONS", (tmp_path / "nowhere.yaml", tmp_path / "neither.yaml"))
    assert cli.main(["table", str(variant)]) == 2
    error = capsys.readouterr().err
    assert (
        error.count("\n") == 1 and "experiments/thesis.yaml is neither" in error and "nowhere.yaml" in error
    )


def test_a_table_unpickles_no_checkpoint(monkeypatch):
    """The evaluated iteration is in evaluation.yaml: before, each row unpickled its checkpoint."""

    def refused(*args, **kwargs):
        raise AssertionError("a table unpickled a checkpoint")

    monkeypatch.setattr(pickle, "load", refused)
    frame = build_table(["results/exp6/evaluation", "results/qddot_per_second/evaluation"], "4.3")
    assert list(frame["Exp."]) == ["exp6", "exp6 (joint_acceleration_unit=per_second, iterations=250)"]


@pytest.mark.parametrize(
    "evaluation", sorted(pathlib.Path("results").glob("*/evaluation")), ids=lambda path: path.parent.name
)
def test_every_committed_evaluation_names_its_experiment_with_relative_paths(evaluation):
    record = EvaluationRecord.read(evaluation)
    assert record.experiment and record.training_seed is not None and record.iteration > 0
    for path in (record.checkpoint, record.run_record):
        assert not pathlib.PurePath(path).is_absolute() and (evaluation / path).exists(), path
    assert (evaluation / record.checkpoint / "algorithm_state.pkl").is_file()
