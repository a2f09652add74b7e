"""`drs results`: RESULTS.md from results/<row>/, the thesis's conclusions checked from the
measured rates and their intervals."""

import pandas as pd
import yaml

from analysis import cli, results
from analysis.evaluation import wilson_interval
from tests.test_tables import evaluation_record


def _row(
    results_dir, name: str, rough: tuple[int, int], flat: tuple[int, int], seed: int = 0, directory_name=None
) -> None:
    """results/<name>/evaluation with (successes, falls) out of 100 episodes per terrain."""
    directory = results_dir / (directory_name or name) / "evaluation"
    directory.mkdir(parents=True)
    evaluation_record(name, training_seed=seed).write(directory)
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


def _conclusion(text: str, title: str) -> str:
    """A conclusion's paragraph and its table of comparisons."""
    return text.split(f"**{title}.**")[1].split("\n**")[0]


def test_results_tests_the_conclusions_it_has_rows_for(tmp_path):
    _row(tmp_path, "exp5", rough=(70, 25), flat=(80, 17))
    _row(tmp_path, "exp6", rough=(91, 7), flat=(92, 5))
    text = results.report(tmp_path)
    assert "| exp6 | not trained yet" not in text and "| exp1 | not trained yet | - |" in text
    one_seed = text.split("## The thesis's protocol: one seed")[1]
    assert "No row of table 4.1 has been evaluated yet." in one_seed
    assert "| exp5 | new | v_x* = 4 | static |" in one_seed and "| exp6 | new | v_x* = 4 | DRS |" in one_seed
    # DRS against exp5, seed 0: Boschloo on the same 100 episodes; 25/100 against 7/100 is
    # significant, 17/100 against 5/100 too (both p < 0.05), in the claimed direction.
    cuts = _conclusion(text, "DRS cuts the falling rate of exp5 by about 3.5x")
    assert cuts.startswith(" Seed 0: **holds**; over the seeds: **cannot be told with these seeds**.")
    assert "| exp6 < exp5: rough falling | 7 % against 25 %, p = 0.00" in cuts
    assert "How many times as often exp5 falls as exp6: rough: seed 0 3.6x" in cuts
    # One seed a side: the permutation test cannot go below p = 1.
    assert "P(improvement) 1.00 (1.00-1.00), p = 1 (at best 1 with 1 + 1 seeds) | cannot be told" in cuts
    best = _conclusion(text, "DRS (exp6) has the best success rate and the lowest falling rate")
    assert "| exp6 > exp5: rough success | 91 % against 70 %, p = 0.00" in best and "| holds |" in best
    assert "Not evaluated yet: exp1, exp2, exp4." in best and "not checked in full" in best
    assert _conclusion(text, "A target of v* = 5 m/s (exp3) fails").startswith(" Not checked yet.")
    assert f"drs table {tmp_path}/exp5/evaluation {tmp_path}/exp6/evaluation --table 4.3 --paper" in text


def test_a_conclusion_that_goes_the_other_way_does_not_hold(tmp_path):
    _row(tmp_path, "exp2", rough=(60, 10), flat=(70, 6))
    _row(tmp_path, "exp4", rough=(20, 5), flat=(72, 4))
    lidar = _conclusion(results.report(tmp_path), "The new LIDAR (exp4) helps against the old (exp2)")
    assert lidar.startswith(" Seed 0: **does not hold**")  # rough: 20 % against 60 %, the other way
    assert "| exp4 > exp2: rough success | 20 % against 60 %" in lidar and "| does not hold |" in lidar
    assert "| exp4 > exp2: flat success | 72 % against 70 %, p = 0.76" in lidar  # can't be told alone
    _row(tmp_path, "exp3", rough=(8, 19), flat=(0, 17))  # 8 successes: told from none
    fails = _conclusion(results.report(tmp_path), "A target of v* = 5 m/s (exp3) fails")
    assert fails.startswith(" Seed 0: **does not hold**; over the seeds: **does not hold**.")
    assert "| exp3: no rough success | 8 of 100, p = 0.00" in fails
    assert "| exp3: no flat success | 0 of 100, p = 1 against none | holds |" in fails


def test_results_command_writes_the_file(tmp_path, capsys):
    _row(tmp_path, "exp3", rough=(0, 19), flat=(0, 17))
    (tmp_path / "exp3" / "figures").mkdir()
    (tmp_path / "exp3" / "figures" / "gait.png").write_bytes(b"drawn by drs publish")
    out = tmp_path / "RESULTS.md"
    assert cli.main(["results", "--results", str(tmp_path), "--out", str(out)]) == 0
    assert "![exp3's gait](exp3/figures/gait.png)" in out.read_text().split("## Gaits")[1]
    fails = _conclusion(out.read_text(), "A target of v* = 5 m/s (exp3) fails")
    assert fails.startswith(" Seed 0: **holds**; over the seeds: **holds**.")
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


def test_the_main_tables_are_over_the_seeds_and_the_seed_0_tables_follow(tmp_path):
    _row(tmp_path, "exp6", rough=(68, 6), flat=(77, 2))
    _row(tmp_path, "exp6", rough=(50, 10), flat=(60, 5), seed=1, directory_name="exp6_seed1")
    _row(tmp_path, "exp3", rough=(0, 19), flat=(0, 17))
    text = results.report(tmp_path)
    over_seeds = text.split("## Tables 4.1-4.3 over the training seeds")[1].split("\n## ")[0]
    table_4_3 = over_seeds.split("### Table 4.3")[1]
    # mean 59 % of (68, 50); thesis 91 % lies outside [50, 68]; falling 7 % inside [6, 10]
    assert "| exp6 | 0, 1 | 59 % (50-68) [68, 50] | 91 % | 8 % (6-10) [6, 10] | 7 % |" in table_4_3
    assert table_4_3.split("| exp6 |")[1].split("\n")[0].endswith("| no: rough_success, flat_success |")
    assert "| exp3 | 0 | 0 % (0-0) [0] | 0 % | 19 % (19-19) [19] | 19 % |" in table_4_3  # one seed
    assert "| 17 % | yes |" in table_4_3
    assert f"drs seeds {tmp_path}/exp3/evaluation {tmp_path}/exp6/evaluation {tmp_path}/exp6_seed1" in text
    one_seed = text.split("## The thesis's protocol: one seed")[1].split("\n## ")[0]
    assert "68% (58-76)" in one_seed and "50% (40-60)" not in one_seed  # the thesis's row: seed 0
    assert "## Each seed" in text and "| exp6 | 0, 1 | 59% (50-68)" in text  # the mean and IQM
    assert "Not in these tables" not in over_seeds
    (tmp_path / "exp6_seed2").mkdir()  # committed checkpoint-only: a curve, no evaluation
    curve = {"training_iteration": [1, 355], "env_steps": [4000.0, 1420000.0]}
    pd.DataFrame(curve).to_csv(tmp_path / "exp6_seed2" / "learning_curve.csv", index=False)
    over_seeds = results.report(tmp_path).split("## Tables 4.1-4.3 over the training seeds")[1]
    assert "Not in these tables, not evaluated yet: exp6_seed2 (in training, iteration 355)." in over_seeds


def test_the_conclusions_are_tested_over_the_seeds_each_row_has(tmp_path):
    for directory, seed, rates in (
        ("exp5", 0, ((42, 8), (58, 8))),
        ("exp5_seed1", 1, ((22, 16), (14, 22))),
        ("exp5_seed2", 2, ((30, 12), (40, 12))),
        ("exp6", 0, ((68, 6), (77, 2))),
        ("exp6_seed1", 1, ((80, 6), (85, 5))),
        ("exp6_seed2", 2, ((70, 5), (75, 4))),
    ):
        _row(tmp_path, directory.split("_")[0], *rates, seed=seed, directory_name=directory)
    cuts = _conclusion(results.report(tmp_path), "DRS cuts the falling rate of exp5 by about 3.5x")
    # Every exp6 seed falls less than every exp5 seed: P(improvement) 1, and p = 0.1, the
    # smallest three seeds a side can give: it cannot be told at 5 %.
    assert (
        "| exp6 < exp5: rough falling | 6 % against 8 %, p = 0.6 | cannot be told with these seeds |" in cuts
    )
    assert (
        "6 % [6, 6, 5] against 12 % [8, 16, 12], P(improvement) 1.00 (1.00-1.00), p = 0.1 (at best 0.1 "
        "with 3 + 3 seeds) | cannot be told with these seeds |"
    ) in cuts
    assert "over the seeds' means 2.1x" in cuts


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
    assert "| exp6 | no learning curve committed | - | checkpoint_000099 (iteration 1000) |" in trained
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


def test_the_gaits_section_gives_the_numbers_behind_each_label(tmp_path):
    _row(tmp_path, "exp6", rough=(68, 6), flat=(77, 2))
    _row(tmp_path, "exp5", rough=(42, 8), flat=(58, 8))
    directory = tmp_path / "exp6" / "evaluation"
    episodes = pd.read_csv(directory / "episodes.csv")
    trot = {"diagonal_a": 0.9, "diagonal_b": 0.7, "front": -0.8, "rear": -0.6, "lateral_left": -0.7}
    for pair, value in {**trot, "lateral_right": -0.7}.items():
        episodes[f"gait/sync/{pair}"] = value
    for leg, duty in zip(("front-left", "front-right", "rear-left", "rear-right"), (0.4, 0.5, 0.6, 0.3)):
        episodes[f"gait/duty/{leg}"], episodes[f"gait/swing/{leg}"] = duty, 0.3
    episodes["gait/stride_hz"] = [2.0 if index % 2 else 3.0 for index in range(len(episodes))]
    episodes["gait"] = ["trotting"] * 150 + ["skipping"] * 50  # flat: 50 trotting, 50 skipping
    episodes.to_csv(directory / "episodes.csv", index=False)
    section = results.report(tmp_path).split("## Gaits")[1].split("\n## ")[0]
    assert (
        "| exp6 | rough | 100 trotting | +0.90 / +0.70 / -0.80 / -0.60 | 0.40 / 0.50 / 0.60 / 0.30 | 2.50 |"
        in (section)
    )
    assert "| exp6 | flat | 50 trotting, 50 skipping |" in section
    assert "| exp5 | rough | evaluated before drs measured gaits | - | - | - |" in section


def test_pbt_best_is_compared_with_exp6_over_the_same_seeds_beyond_the_thesis(tmp_path):
    _row(tmp_path, "exp6", rough=(68, 6), flat=(77, 2))
    assert "## Beyond the thesis" not in results.report(tmp_path)  # nothing until pbt_best is evaluated
    rows = [("pbt_best", seed, (successes, 1), (0, 1)) for seed, successes in enumerate((0, 2, 1))]
    rows += [("exp6", 1, (74, 6), (70, 4)), ("exp6", 2, (49, 6), (70, 4))]
    for name, seed, rough, flat in rows:
        _row(tmp_path, name, rough, flat, seed=seed, directory_name=name + (f"_seed{seed}" if seed else ""))
    text = results.report(tmp_path)
    trained = text.split("## What was trained")[1].split("\n## ")[0]
    assert "| pbt_best | no learning curve committed | - | checkpoint_000099 (iteration 1000) |" in trained
    assert "| pbt_best_seed2 | no learning curve committed |" in trained
    beyond = text.split("## Beyond the thesis: the PBT sweeps' hyperparameters against appendix A")[1]
    assert "| pbt_best | 0, 1, 2 | 1 % (0-2) [0, 2, 1] | 1 % (1-1) [1, 1, 1] |" in beyond
    assert "| exp6 | 0, 1, 2 | 64 % (49-74) [68, 74, 49] |" in beyond
    assert "(thesis)" not in beyond.split("\n**")[0]  # the thesis has no pbt_best
    more = _conclusion(
        text,
        "The first PBT sweep's best hyperparameters (pbt_best) succeed more often than appendix A's (exp6)",
    )
    assert more.startswith(" Seed 0: **does not hold**; over the seeds: **cannot be told with these seeds**.")
    assert "| pbt_best > exp6: rough success | 0 % against 68 %, p = " in more
    # Every exp6 seed beats every pbt_best seed: P(improvement) 0, p = 0.1 at best with 3 + 3.
    assert "P(improvement) 0.00 (0.00-0.00), p = 0.1 (at best 0.1 with 3 + 3 seeds)" in more
    # The thesis's own conclusions are unchanged by the row beyond it.
    assert "**DRS (exp6) has the best success rate" in text.split("## Beyond the thesis")[0]


def test_the_results_command_draws_pbt_best_against_exp6_from_their_curves(tmp_path):
    _row(tmp_path, "exp6", rough=(68, 6), flat=(77, 2))
    out = tmp_path / "RESULTS.md"
    assert cli.main(["results", "--results", str(tmp_path), "--out", str(out)]) == 0
    assert not (tmp_path / "pbt_against_exp6.png").exists()  # no row beyond the thesis: no figure
    _row(tmp_path, "pbt_best", rough=(0, 1), flat=(0, 2))
    for row, slope in (("exp6", 1.0), ("pbt_best", 0.5)):
        curve = {"training_iteration": [1, 2, 3], "env_steps": [4e3, 8e3, 12e3]}
        curve["episode_return_mean"] = curve["distance"] = [slope * i for i in curve["training_iteration"]]
        pd.DataFrame(curve).to_csv(tmp_path / row / "learning_curve.csv", index=False)
    assert cli.main(["results", "--results", str(tmp_path), "--out", str(out)]) == 0
    assert (tmp_path / "pbt_against_exp6.png").stat().st_size > 10_000
    beyond = out.read_text().split("## Beyond the thesis")[1]
    assert "![The PBT rows' and exp6's learning curves, every seed](pbt_against_exp6.png)" in beyond
