"""`drs results`: RESULTS.md from results/<row>/, the thesis's conclusions checked from the
measured rates and their intervals."""

import pickle

import pandas as pd
import yaml

from analysis import results
from analysis.evaluation import wilson_interval
from tuning import cli, experiment


def _row(
    results_dir, name: str, rough: tuple[int, int], flat: tuple[int, int], seed: int = 0, directory_name=None
) -> None:
    """results/<name>/evaluation with (successes, falls) out of 100 episodes per terrain."""
    directory = results_dir / (directory_name or name) / "evaluation"
    directory.mkdir(parents=True)
    env_config = experiment.load_file("experiments/thesis.yaml")[name]["config"]["env_config"]
    info = {
        "experiment": name,
        "training_seed": seed,
        "env_config": env_config,
        "checkpoint": "../checkpoint_000099",
    }
    (directory / "evaluation.yaml").write_text(yaml.safe_dump(info))
    rows = []
    for terrain, (successes, falls) in (("rough", rough), ("flat", flat)):
        row = {"terrain": terrain, "episodes": 100, "gait": "trotting"}
        for rate, count in (("success", successes), ("falling", falls)):
            low, high = wilson_interval(count, 100)
            row.update({f"{rate}_rate": count / 100, f"{rate}_low": low, f"{rate}_high": high})
        rows.append(row)
    pd.DataFrame(rows).to_csv(directory / "summary.csv", index=False)
    episodes = []
    for terrain, (successes, falls) in (("rough", rough), ("flat", flat)):
        for index in range(100):  # successes return 350, falls end early, the rest finish at 250
            success, fallen = index < successes, successes <= index < successes + falls
            velocity = 450.0 if success else 350.0
            episodes.append(
                {
                    "terrain": terrain,
                    "return": -100.0 if fallen else velocity - 100.0,
                    "success": success,
                    "fallen": fallen,
                    "finished": not fallen,
                    "reward/velocity": velocity,
                    "reward/torque": -100.0,
                    "reward/joint_acceleration": -0.5,
                    "reward/fall": -300.0 if fallen else 0.0,
                }
            )
    pd.DataFrame(episodes).to_csv(directory / "episodes.csv", index=False)


def test_results_checks_the_conclusions_it_has_rows_for(tmp_path):
    _row(tmp_path, "exp5", rough=(70, 25), flat=(80, 17))
    _row(tmp_path, "exp6", rough=(91, 7), flat=(92, 5))
    text = results.report(tmp_path)
    assert "| exp6 | not trained yet" not in text and "| exp1 | not trained yet | - |" in text
    assert "No row of table 4.1 has been evaluated yet." in text
    assert "| exp5 | new | v_x* = 4 | static |" in text and "| exp6 | new | v_x* = 4 | DRS |" in text
    # DRS against exp5: the falling rates and their ratio, from the rows.
    beyond = "exp5's rate higher beyond the 95 % intervals"
    assert f"rough: exp5 falls in 25 % (18-34), exp6 in 7 % (3-14) (3.6x; {beyond})" in text
    within = "exp5's rate higher in the point estimate, within the intervals"  # 11 % touches 11 %
    assert f"flat: exp5 falls in 17 % (11-26), exp6 in 5 % (2-11) (3.4x; {within})" in text
    assert "exp5 70 % (60-78): higher beyond the 95 % intervals" in text  # exp6's 91 % (84-95)
    assert "Not checked yet: exp3 not evaluated." in text
    assert f"drs table {tmp_path}/exp5/evaluation {tmp_path}/exp6/evaluation --table 4.3 --paper" in text


def test_the_lidar_conclusion_compares_falling_too_where_neither_succeeds(tmp_path):
    _row(tmp_path, "exp2", rough=(0, 10), flat=(1, 6))
    _row(tmp_path, "exp4", rough=(0, 5), flat=(0, 4))
    text = results.report(tmp_path)
    within = "exp2's rate higher in the point estimate, within the intervals"
    assert (
        f"rough: exp4 succeeds in 0 % (0-4) against exp2's 0 % (0-4), not higher; "
        f"it falls in 5 % (2-11) against 10 % (6-17) ({within})"
    ) in text
    assert "flat: exp4 succeeds in 0 % (0-4) against exp2's 1 % (0-5), not higher" in text


def test_results_command_writes_the_file(tmp_path, capsys):
    _row(tmp_path, "exp3", rough=(0, 19), flat=(0, 17))
    out = tmp_path / "RESULTS.md"
    assert cli.main(["results", "--results", str(tmp_path), "--out", str(out)]) == 0
    assert (
        "exp3 (v* = 5 m/s) succeeds in rough 0 % (0-4), flat 0 % (0-4): the claim holds." in out.read_text()
    )
    assert "![Every row against the thesis](comparison.png)" in out.read_text()  # the headline figure
    assert (tmp_path / "comparison.png").stat().st_size > 10_000
    assert cli.main(["results", "--results", str(tmp_path / "nowhere")]) == 2
    assert "no such directory" in capsys.readouterr().err
    # A wrong or emptier --results does not replace a report of more rows.
    _row(tmp_path, "exp1", rough=(50, 1), flat=(60, 1))
    assert cli.main(["results", "--results", str(tmp_path), "--out", str(out)]) == 0  # 2 rows
    fewer = tmp_path / "fewer"
    _row(fewer, "exp3", rough=(0, 19), flat=(0, 17))
    assert cli.main(["results", "--results", str(fewer), "--out", str(out)]) == 2
    assert "reports 2 evaluated rows" in capsys.readouterr().err and "exp1" in out.read_text()
    assert cli.main(["results", "--results", str(fewer), "--out", str(out), "--force"]) == 0
    (tmp_path / "empty").mkdir()
    assert cli.main(["results", "--results", str(tmp_path / "empty"), "--out", str(out)]) == 2
    assert "no evaluated row" in capsys.readouterr().err


def test_a_row_with_several_seeds_gets_a_section_and_keeps_seed_0_in_the_tables(tmp_path):
    _row(tmp_path, "exp6", rough=(68, 6), flat=(77, 2))
    _row(tmp_path, "exp6", rough=(50, 10), flat=(60, 5), seed=1, directory_name="exp6_seed1")
    text = results.report(tmp_path)
    assert "## Several seeds" in text
    assert f"drs seeds {tmp_path}/exp6/evaluation {tmp_path}/exp6_seed1/evaluation" in text
    assert "| exp6 | 0, 1 | 59% (50-68)" in text  # the mean of the two seeds' rough success
    table_4_3 = text.split("## Table 4.3")[1].split("##")[0]
    assert "68% (58-76)" in table_4_3 and "50% (40-60)" not in table_4_3  # the thesis's row: seed 0


def test_the_drs_conclusions_are_checked_on_the_seed_means_where_exp5_and_exp6_have_several(tmp_path):
    _row(tmp_path, "exp6", rough=(68, 6), flat=(77, 2))
    _row(tmp_path, "exp6", rough=(80, 6), flat=(85, 5), seed=1, directory_name="exp6_seed1")
    text = results.report(tmp_path)
    assert "**Over the seeds" not in text  # exp5 has no second seed: nothing to compare over seeds
    _row(tmp_path, "exp5", rough=(42, 8), flat=(58, 8))
    _row(tmp_path, "exp5", rough=(22, 16), flat=(14, 22), seed=1, directory_name="exp5_seed1")
    paragraph = results.report(tmp_path).split("**Over the seeds: DRS (exp6) against exp5.**")[1]
    assert paragraph.startswith(" Means over the seeds (exp5: seeds 0, 1; exp6: seeds 0, 1)")
    for directory, iteration in (("exp5", 1000), ("exp5_seed1", 136)):  # seed 1 was stopped early
        checkpoint = tmp_path / directory / "checkpoint_000099"  # the one evaluation.yaml names
        checkpoint.mkdir()
        (checkpoint / "algorithm_state.pkl").write_bytes(pickle.dumps({"training_iteration": iteration}))
    paragraph = results.report(tmp_path).split("**Over the seeds: DRS (exp6) against exp5.**")[1]
    assert "(exp5: seeds 0, 1, evaluated at iteration 1000 except 1 at iteration 136; exp6: seeds 0, 1)" in (
        paragraph
    )
    # rough success: exp6 averages 74 % over (68, 80), exp5 32 % over (42, 22)
    assert "rough: exp6 succeeds in 74 % (68-80) against exp5's 32 % (22-42), higher beyond" in paragraph
    # rough falling: 12 % over (8, 16) against 6 % over (6, 6), 2.0x
    assert "rough: exp5 falls in 12 % (8-16), exp6 in 6 % (6-6) (2.0x; exp5's rate higher beyond" in paragraph
    assert "flat: exp5 falls in 15 % (8-22), exp6 in 4 % (2-5) (4.3x;" in paragraph


def test_the_means_over_the_seeds_name_the_seeds_still_in_training_they_leave_out(tmp_path):
    for directory, seed, rates in (
        ("exp5", 0, ((42, 8), (58, 8))),
        ("exp5_seed1", 1, ((22, 16), (14, 22))),
        ("exp6", 0, ((68, 6), (77, 2))),
        ("exp6_seed1", 1, ((80, 6), (85, 5))),
    ):
        _row(tmp_path, directory.split("_")[0], *rates, seed=seed, directory_name=directory)
    text = results.report(tmp_path)
    assert "Not in these means" not in text
    (tmp_path / "exp5_seed2").mkdir()  # committed checkpoint-only: a curve, no evaluation
    curve = {"training_iteration": [1, 355], "env_steps": [4000.0, 1420000.0]}
    pd.DataFrame(curve).to_csv(tmp_path / "exp5_seed2" / "learning_curve.csv", index=False)
    text = results.report(tmp_path)
    left_out = "Not in these means, not evaluated yet: exp5_seed2 (in training, iteration 355)."
    assert left_out in text.split("## Several seeds")[1].split("## ")[0]
    paragraph = text.split("**Over the seeds: DRS (exp6) against exp5.**")[1]
    assert paragraph.startswith(" Means over the seeds (exp5: seeds 0, 1; exp6: seeds 0, 1)")
    assert left_out in paragraph


def test_other_seeds_are_listed_in_the_order_of_their_number(tmp_path):
    for name in ("exp6_seed10", "exp6_seed2", "exp6_seedling", "exp6_seed1"):
        (tmp_path / name).mkdir()
    names = [directory.name for directory in results.row_seed_directories(tmp_path, "exp6")]
    assert names == ["exp6", "exp6_seed1", "exp6_seed2", "exp6_seed10"]


def test_a_row_in_training_says_how_far_it_is(tmp_path):
    _row(tmp_path, "exp6", rough=(68, 6), flat=(77, 2))
    (tmp_path / "exp5").mkdir()
    curve = {
        "training_iteration": [1, 630],
        "env_steps": [4000.0, 2526139.0],
        "time_this_iter_s": [20.0, 7180.0],
        "vf_explained_var_batch": [0.0, 0.8],
    }
    pd.DataFrame(curve).to_csv(tmp_path / "exp5" / "learning_curve.csv", index=False)
    (tmp_path / "exp6_seed1").mkdir()  # another seed, in training too, with a critic that collapsed
    collapsed = {**curve, "vf_explained_var_batch": [-0.0002, 0.0]}
    pd.DataFrame(collapsed).to_csv(tmp_path / "exp6_seed1" / "learning_curve.csv", index=False)
    text = results.report(tmp_path)
    trained = text.split("## What was trained")[1].split("##")[0]
    budget = "630 iterations, 2.53M env steps, 2.0 h training"
    assert f"| exp5 | in training: {budget} | 0.40 | not yet |" in trained
    assert "| exp4 | not trained yet | - | - |" in trained
    assert "| exp6 | no learning curve committed | - | checkpoint_000099 |" in trained
    assert f"| exp6_seed1 | in training: {budget} | 0.00: collapsed, one value for every state |" in trained
    assert trained.index("| exp6 |") < trained.index("| exp6_seed1 | in training: 630 iterations")


def test_the_returns_of_finished_episodes_say_why_a_row_that_finishes_fails(tmp_path):
    _row(tmp_path, "exp4", rough=(0, 5), flat=(10, 4))
    text = results.report(tmp_path)
    assert "## Where the returns go" in text
    # exp4 rough: 95 finished, none above the threshold, each returning 350 - 100 = 250.
    assert "| exp4 | rough | 95/100 | 0/95 | 250 | +350 | -100 | -0.5 |" in text
    assert "| exp4 | flat | 96/100 | 10/96 | 250 |" in text  # 86 at 250, 10 at 350: the median is 250
    assert "reward/fall" not in text.split("## Where the returns go")[1].split("##")[0]
    _row(tmp_path, "exp3", rough=(0, 100), flat=(0, 100))  # nothing finished: dashes, not nan
    assert "| exp3 | rough | 0/100 | - | - | - | - | - |" in results.report(tmp_path)


def test_the_success_rate_at_nearby_thresholds_shows_how_much_hangs_on_300(tmp_path):
    # exp6 rough: 68 episodes return 350, 26 finish at 250, 6 fall (return -100).
    _row(tmp_path, "exp6", rough=(68, 6), flat=(77, 2))
    _row(tmp_path, "exp3", rough=(0, 100), flat=(0, 100))
    section = results.report(tmp_path).split("## How much hangs on the threshold")[1].split("\n## ")[0]
    assert "| row | terrain | finished: return quartiles | success at 250 | success at 275 |" in section
    assert "| exp6 | rough | 250 / 350 / 350 | 68% | 68% | 68% | 68% | 0% |" in section
    assert "| exp6 | flat | 350 / 350 / 350 | 77% | 77% | 77% | 77% | 0% |" in section
    assert "| exp3 | rough | - | 0% | 0% | 0% | 0% | 0% |" in section  # all fell
    frame = results.threshold_sensitivity({"exp6": tmp_path / "exp6" / "evaluation"}, (200.0, 300.0))
    assert frame.loc[0, "success at 200"] == "94%" and frame.loc[0, "success at 300"] == "68%"


def test_the_nearby_thresholds_are_of_the_unscaled_return_whatever_the_reward_scale(tmp_path):
    _row(tmp_path, "exp6", rough=(68, 6), flat=(77, 2))
    directory = tmp_path / "exp6" / "evaluation"
    unscaled = results.threshold_sensitivity({"exp6": directory}, (200.0, 300.0))
    info = yaml.safe_load((directory / "evaluation.yaml").read_text())
    info["env_config"]["reward_scale"] = 5.0  # as PBT trains: every return five times larger
    (directory / "evaluation.yaml").write_text(yaml.safe_dump(info))
    episodes = pd.read_csv(directory / "episodes.csv")
    episodes["return"] *= 5.0
    episodes.to_csv(directory / "episodes.csv", index=False)
    scaled = results.threshold_sensitivity({"exp6": directory}, (200.0, 300.0))
    pd.testing.assert_frame_equal(scaled, unscaled)
    assert scaled.loc[0, "finished: return quartiles"] == "250 / 350 / 350"
