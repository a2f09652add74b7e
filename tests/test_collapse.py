"""A collapsed critic is told while it happens (tuning/collapse.py): the rule flags the
committed learning curves whose critic had not learned by iteration 150 (explained variance
under 0.005 from iteration 101 on: for good in exp2 seeds 1, 2 and 4, exp3 seed 2, exp5 seeds 2
and 3, exp6 seed 5; until iteration 903 in exp4 seed 2, 386 in exp4 seed 3, 181 in exp5 seed 4,
178 in exp6 seed 6)
and none of the others; the progress line says so; `stop.critic_collapsed: true` ends such a trial."""

import pathlib

import pandas as pd
import pytest

from analysis import collapses
from tuning import experiment, experiment_file
from tuning.collapse import NOT_COLLAPSED, CriticCollapse
from tuning.progress import progress_line
from tuning.runner import build_stopper

RESULTS = pathlib.Path(__file__).parent.parent / "results"


COLLAPSED_BY_150 = {
    "exp2_seed1",
    "exp2_seed2",
    "exp2_seed4",
    "exp3_seed2",
    "exp4_seed2",
    "exp4_seed3",
    "exp5_seed2",
    "exp5_seed3",
    "exp5_seed4",
    "exp6_seed5",
    "exp6_seed6",
}


def test_the_rule_flags_the_critics_not_learned_by_iteration_150_and_no_other_committed_curve():
    curves = {path.parent.name: path for path in RESULTS.glob("*/learning_curve.csv")}
    with_critic = {
        name: path for name, path in curves.items() if "vf_explained_var_batch" in pd.read_csv(path)
    }
    assert len(with_critic) >= 11
    spans = {name: collapses.collapse_span(pd.read_csv(path)) for name, path in with_critic.items()}
    flagged = {name: start for name, (start, _) in spans.items() if start != NOT_COLLAPSED}
    assert flagged == dict.fromkeys(COLLAPSED_BY_150, 150)
    for name in COLLAPSED_BY_150:  # the data behind the expectation: no explained variance at all
        explained = pd.read_csv(with_critic[name]).set_index("training_iteration")["vf_explained_var_batch"]
        assert explained.loc[101:150].max() < 0.005


def test_a_late_collapse_and_a_replay_after_restore():
    monitor = CriticCollapse()
    for iteration in range(1, 120):
        assert (
            monitor.update(iteration, 0.0 if iteration < 60 else 0.8)["critic_collapsed"] == 0
        )  # early phase
    outcome = [monitor.update(iteration, 0.001) for iteration in range(120, 170)]
    assert outcome[-2]["critic_collapsed"] == 0 and outcome[-1] == {
        "critic_collapsed": 1,
        "critic_collapsed_at": 169,
    }
    # A PBT exploit brings a donor's critic: it explains again, and is no longer collapsed.
    assert monitor.update(170, 0.001)["critic_collapsed_at"] == 169
    assert monitor.update(171, 0.6) == {"critic_collapsed": 0, "critic_collapsed_at": NOT_COLLAPSED}
    restored = CriticCollapse()
    restored.replay([(i, 0.001) for i in range(120, 150)])
    assert restored.update(150, 0.001)["critic_collapsed_at"] == NOT_COLLAPSED
    assert [restored.update(i, 0.001) for i in range(151, 170)][-1]["critic_collapsed_at"] == 169


def test_the_progress_line_and_the_opt_in_stopper():
    result = {"training_iteration": 150, "drs": {"critic_collapsed": 1, "critic_collapsed_at": 150}}
    assert "CRITIC COLLAPSED (explained variance < 0.005 since iteration 101)" in progress_line(
        "exp5", result, 1000, 9
    )
    assert "COLLAPSED" not in progress_line("exp5", {"training_iteration": 3, "drs": {}}, 1000, 9)
    stopper = build_stopper({"training_iteration": 1000, "critic_collapsed": True})
    assert stopper("trial", result) and not stopper("trial", {"training_iteration": 150, "drs": {}})
    entry = experiment_file.load_file("experiments/thesis.yaml")["exp5"]
    experiment.Experiment.from_entry(
        "exp5", experiment_file.apply_overrides(entry, ["stop.critic_collapsed=true"])
    )
    with pytest.raises(experiment.ConfigError, match="critic_collapsed"):
        experiment.Experiment.from_entry(
            "exp5", experiment_file.apply_overrides(entry, ["stop.critic_collapsed=3"])
        )
