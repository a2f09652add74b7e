"""`drs plot` and `drs render`: each figure from fixture data, the numbers behind them,
and the videos' frames and overlay."""

import pathlib
import shutil

import imageio.v2 as imageio
import numpy as np
import pandas as pd
import pytest
import yaml

from analysis import episode_figures, figures, learning_curve
from analysis.cli import main
from analysis.episode import OPEN_LOOP, load_policy, run_episode
from envs import constants as C
from envs.rewards import velocity_reward

REPO = pathlib.Path(__file__).parent.parent
EXP6 = REPO / "results" / "exp6_ray_clamp"
CHECKPOINT = EXP6 / "checkpoint_000013"


def _assert_images(directory: pathlib.Path, names: list[str]) -> None:
    """A PNG (decodable, not one flat colour) and a non-empty PDF for each name."""
    for name in names:
        png, pdf = directory / f"{name}.png", directory / f"{name}.pdf"
        image = imageio.imread(png)
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 300, name
        assert len(np.unique(image.reshape(-1, image.shape[-1]), axis=0)) > 20, name
        assert pdf.read_bytes().startswith(b"%PDF") and pdf.stat().st_size > 5000, name


@pytest.fixture
def learning_curve_csv(tmp_path) -> pathlib.Path:
    """A learning curve in the layout `drs curve` writes."""
    rng = np.random.default_rng(0)
    iterations = np.arange(1, 61)
    mean = np.linspace(-200, 250, 60) + rng.normal(0, 20, 60)
    frame = pd.DataFrame(
        {
            "episode_return_mean": mean,
            "episode_return_min": mean - 150,
            "episode_return_max": mean + 60,
            "entropy": np.linspace(11.5, 2.0, 60),
        },
        index=pd.Index(iterations, name="training_iteration"),
    )
    path = tmp_path / "run" / "learning_curve.csv"
    path.parent.mkdir()
    frame.to_csv(path)
    return path


def test_plot_training_from_curve_csv(learning_curve_csv, tmp_path, capsys):
    assert main(["plot", "training", str(learning_curve_csv), "--out", str(tmp_path / "out")]) == 0
    _assert_images(tmp_path / "out", ["training"])
    assert "training.png" in capsys.readouterr().out


def test_plot_training_defaults_to_the_run_directory(learning_curve_csv):
    assert main(["plot", "training", str(learning_curve_csv)]) == 0
    _assert_images(learning_curve_csv.parent, ["training"])


def _threshold_lines(axis, vertical: bool = False) -> set[float]:
    """Where the axis's success-threshold lines stand (data coordinates)."""
    lines = [line for line in axis.lines if line.get_label() == "success threshold"]
    return {float(value) for line in lines for value in (line.get_xdata() if vertical else line.get_ydata())}


def test_training_and_test_figures_draw_the_runs_threshold_in_the_units_of_its_returns(
    learning_curve_csv, tmp_path, monkeypatch
):
    drawn = []
    save = figures.save
    monkeypatch.setattr(figures, "save", lambda figure, *args: drawn.append(figure) or save(figure, *args))
    record = yaml.safe_load((REPO / "results" / "exp6" / "drs_run.yaml").read_text())
    record["experiment"]["config"]["env_config"].update(success_threshold=250.0, reward_scale=5.0)
    (learning_curve_csv.parent / "drs_run.yaml").write_text(yaml.safe_dump(record))
    evaluation = tmp_path / "evaluation"
    shutil.copytree(REPO / "results" / "exp6" / "evaluation", evaluation)
    info = yaml.safe_load((evaluation / "evaluation.yaml").read_text())
    info["env_config"].update(success_threshold=200.0, reward_scale=2.0)
    (evaluation / "evaluation.yaml").write_text(yaml.safe_dump(info))

    assert main(["plot", "training", str(learning_curve_csv), "--out", str(tmp_path / "out")]) == 0
    assert main(["plot", "test", str(evaluation), "--out", str(tmp_path / "out")]) == 0
    training, test = drawn
    assert _threshold_lines(training.axes[0]) == {1250.0}  # RLlib's returns are of the scaled reward
    assert _threshold_lines(test.axes[1], vertical=True) == {400.0}
    assert learning_curve.recorded_threshold(None) == C.SUCCESS_THRESHOLD  # a run without a record


def test_plot_test_from_the_committed_evaluation(tmp_path):
    assert main(["plot", "test", str(EXP6 / "evaluation"), "--out", str(tmp_path)]) == 0
    _assert_images(tmp_path, ["test"])


def test_success_batches_in_the_test_figure_follow_the_episodes():
    episodes = pd.DataFrame(
        {
            "terrain": ["rough"] * 20,
            "seed": range(20),
            "return": np.linspace(-100, 400, 20),
            "success": [True] * 7 + [False] * 3 + [True] * 2 + [False] * 8,
            "fallen": [False] * 10 + [True] * 10,
            "distance": 50.0,
            "mean_x_velocity": 3.0,
            "gait": "trotting",
        }
    )
    figure = figures.evaluation_figure(episodes, "synthetic", 300.0)
    batches = figure.axes[2]
    assert [bar.get_height() for bar in batches.patches] == pytest.approx([0.7, 0.2])
    stacked = figure.axes[0].patches  # success, fell, other failure
    assert [bar.get_height() for bar in stacked] == pytest.approx([0.45, 0.5, 0.05])


def test_plot_episode_of_the_open_loop_trot(tmp_path):
    args = ["plot", "episode", OPEN_LOOP, "--terrain", "flat", "--max-steps", "80", "--out", str(tmp_path)]
    assert main(args) == 0
    _assert_images(tmp_path, ["joints_25hz", "torques_100hz", "pd_error", "velocity"])


def test_plot_episode_of_a_checkpoint(tmp_path):
    args = ["plot", "episode", str(CHECKPOINT), "--seed", "3", "--max-steps", "60", "--out", str(tmp_path)]
    assert main(args) == 0
    _assert_images(tmp_path, ["joints_25hz", "torques_100hz", "pd_error", "velocity"])


def test_the_gait_figure_shows_the_open_loop_trot_as_a_trot(tmp_path):
    args = ["plot", "gait", OPEN_LOOP, "--terrain", "flat", "--max-steps", "200", "--out", str(tmp_path)]
    assert main(args) == 0
    _assert_images(tmp_path, ["gait"])
    policy, env_config = load_policy(OPEN_LOOP)
    episode = run_episode(policy, env_config, "flat", seed=0, render=True, max_steps=200)
    figure = episode_figures.gait_figure(episode, "open-loop")
    assert figure.texts[0].get_text().startswith("open-loop: trotting\nhip correlation diagonal_a +1.00")
    frames = [axis for axis in figure.axes if axis.images]
    assert len(frames) == episode_figures.GAIT_FRAMES
    # The frames span one stride of the 2 Hz trot, from t = 4 s: 0.5 s in 8 steps of 1/16 s.
    assert [axis.get_title() for axis in frames[:2]] == ["t = 4.00 s", "t = 4.08 s"]
    footfalls = next(axis for axis in figure.axes if axis.get_title().startswith("footfalls"))
    assert [label.get_text() for label in footfalls.get_yticklabels()] == list(C.LEG_NAMES)
    assert len(footfalls.collections) == C.NUM_LEGS  # one band of contacts per leg
    figures.plt.close(figure)


def test_episode_record_has_25_hz_and_100_hz_rows():
    policy, env_config = load_policy(OPEN_LOOP)
    episode = run_episode(policy, env_config, "flat", seed=0, max_steps=30)
    assert episode.steps == 30
    assert episode.stacked("joint_targets").shape == (30, C.NUM_JOINTS)
    assert episode.stacked("torques").shape == (30 * C.PD_TICKS, C.NUM_JOINTS)
    assert episode.stacked("pd_errors").shape == (30 * C.PD_TICKS, C.NUM_JOINTS)
    assert episode.distances[-1] == pytest.approx(episode.final_info["distance"])


def test_velocity_reward_figure_marks_the_zero_crossings(tmp_path):
    low, high = figures.velocity_reward_zeros(C.TARGET_VELOCITY)
    assert (low, high) == pytest.approx((2.586, 5.414), abs=1e-3)
    assert velocity_reward(low, C.TARGET_VELOCITY) == pytest.approx(0.0, abs=1e-12)
    assert velocity_reward(high, C.TARGET_VELOCITY) == pytest.approx(0.0, abs=1e-12)
    assert main(["plot", "velocity-reward", "--out", str(tmp_path)]) == 0
    _assert_images(tmp_path, ["velocity_reward"])


def test_pd_response_improves_with_control_frequency_then_levels_off(tmp_path):
    """Figure 3.6's conclusion, on the environment's hip: 25 Hz control tracks a 25 Hz
    sampled sinusoid worse than 100 Hz, and 200 Hz adds little over 100 Hz."""

    def rms(control_hz: float) -> float:
        _, reference, angles = figures.pd_response(control_hz)
        return float(np.sqrt(np.mean((angles - reference) ** 2)))

    at_25, at_100, at_200 = rms(25), rms(100), rms(200)
    assert at_25 > 1.3 * at_100
    assert abs(at_200 - at_100) < 0.05 * at_100
    time, _, _ = figures.pd_response(100, duration=1.0)
    assert len(time) == figures.PLOT_HZ
    assert main(["plot", "pd-response", "--frequencies", "25", "100", "--out", str(tmp_path)]) == 0
    _assert_images(tmp_path, ["pd_response"])


@pytest.mark.parametrize(
    "args, message",
    [
        (["plot", "test", "no/such/dir"], "no such file"),
        (["plot", "training", "no/such/run"], "no such file"),
        (["plot", "pd-response", "--frequencies", "0"], "at least 1 Hz"),
        (["render", "no/such/checkpoint", "--out", "x.mp4"], "not an RLlib checkpoint"),
        (["render", OPEN_LOOP, "--out", "x.avi"], ".mp4 or .gif"),
        (["render", OPEN_LOOP, "--every", "0"], "positive"),
        (["render", OPEN_LOOP, "--seed", "-1", "--out", "x.mp4"], "--seed: must be non-negative, got -1"),
        (["plot", "episode", OPEN_LOOP, "--seed", "-1"], "--seed: must be non-negative, got -1"),
        (["plot", "episode", OPEN_LOOP, "--max-steps", "0"], "--max-steps: must be positive, got 0"),
        (["plot", "training", "HEADER_ONLY"], "no training iteration with a return in it"),
    ],
)
def test_bad_plot_and_render_input_is_one_line_and_exit_2(args, message, capsys, tmp_path):
    if "HEADER_ONLY" in args:  # what drs curve writes for a run without rows
        (tmp_path / "curve.csv").write_text("training_iteration,episode_return_mean\n")
        args = [str(tmp_path / "curve.csv") if a == "HEADER_ONLY" else a for a in args]
    status = None
    try:
        status = main(args)
    except SystemExit as exit_:  # argparse's own errors
        status = exit_.code
    assert status == 2
    error = capsys.readouterr().err
    assert message in error and error.count("\n") == 1


def test_render_mp4_has_one_frame_per_step_and_the_overlay(tmp_path):
    out = tmp_path / "episode.mp4"
    assert main(["render", OPEN_LOOP, "--terrain", "flat", "--max-steps", "40", "--out", str(out)]) == 0
    reader = imageio.get_reader(out)
    frames = [frame for frame in reader]
    assert reader.get_meta_data()["fps"] == C.POLICY_HZ
    assert len(frames) == 41  # the reset frame and one per step
    plain = run_episode(*load_policy(OPEN_LOOP), "flat", seed=0, render=True, max_steps=40).frames
    corner = (slice(8, 60), slice(8, 180))
    # The text panel differs from the bare render in the top-left corner, not elsewhere.
    assert np.abs(frames[20][corner].astype(int) - plain[20][corner]).mean() > 10
    assert np.abs(frames[20][200:].astype(int) - plain[20][200:]).mean() < 3  # video compression only


def test_render_gif_keeps_one_frame_in_every(tmp_path):
    out = tmp_path / "episode.gif"
    assert main(["render", OPEN_LOOP, "--max-steps", "20", "--every", "4", "--out", str(out)]) == 0
    assert len(imageio.mimread(out)) == 6  # frames 0, 4, ..., 20


def test_the_velocity_figure_draws_the_episodes_own_target_band_and_threshold():
    policy, _ = load_policy(OPEN_LOOP)
    slow_config = {"target_velocity": 2.0, "success_threshold": 250.0, "reward_scale": 2.0}
    slow = run_episode(policy, slow_config, "flat", seed=0, max_steps=5)
    speed, gained = episode_figures.velocity_figure(slow, "trot").axes
    (band,) = speed.patches
    corners = band.get_path().transformed(band.get_patch_transform()).vertices[:, 1]
    np.testing.assert_allclose([corners.min(), corners.max()], figures.velocity_reward_zeros(2.0))
    target = next(line for line in speed.lines if line.get_label().startswith("$v^*$"))
    assert target.get_label() == "$v^*$ = 2 m/s" and set(target.get_ydata()) == {2.0}
    assert _threshold_lines(gained) == {500.0}  # the return so far is of the scaled reward
    baseline_config = {"reward": "baseline", "target_velocity": 2.0}
    baseline = run_episode(policy, baseline_config, "flat", seed=0, max_steps=5)
    assert not episode_figures.velocity_figure(baseline, "trot").axes[0].patches  # eq. 4.1: no band


def test_the_velocity_figure_states_the_episode_return_by_term():
    episode = run_episode(*load_policy(OPEN_LOOP), "flat", seed=0, max_steps=60)
    figure = episode_figures.velocity_figure(episode, "trot")
    speed, gained = figure.axes
    title = gained.get_title()
    assert title.startswith(f"return {sum(episode.reward_terms.values()):.0f} = velocity ")
    np.testing.assert_allclose(gained.lines[0].get_ydata(), np.cumsum(episode.rewards))
    assert f"std {np.std(episode.x_velocities):.2f} m/s" in speed.get_title()


def _seed_curve(seed: int, iterations: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    index = pd.Index(np.arange(1, iterations + 1), name="training_iteration")
    return pd.DataFrame(
        {
            "env_steps": index * 4000.0,
            "episode_return_mean": np.linspace(-500, 100 + 50 * seed, iterations)
            + rng.normal(0, 10, iterations),
            "success_rate": np.clip(np.linspace(0, 0.2 + 0.05 * seed, iterations), 0, 1),
            "falling_rate": np.linspace(1, 0.2, iterations),
            "vf_explained_var_batch": np.full(iterations, 0.8),
        },
        index=index,
    )


def test_seeds_figure_shows_each_seed_and_the_mean_with_a_band_to_the_common_iteration():
    curves = {f"exp6_seed{seed}": _seed_curve(seed, 40 + 10 * seed) for seed in range(3)}
    figure = figures.seeds_figure(curves, "exp6", window=5)
    axis = figure.axes[0]
    lines = [line for line in axis.get_lines()]
    assert len(lines) == 4  # three seeds, one mean
    assert max(lines[0].get_xdata()) == pytest.approx(40 * 4000 / 1e6)  # to the iteration all reached
    assert "/" not in figure._suptitle.get_text() and figure._suptitle.get_text().startswith(
        "exp6: 3 training seeds"
    )
    assert axis.get_xlabel() == "" and figure.axes[2].get_xlabel() == "env steps (millions)"
    assert len(axis.collections) == 1  # the band
    four = figures.seeds_figure({f"s{seed}": _seed_curve(seed, 40) for seed in range(4)}, "exp6", window=5)
    assert "IQM of the seeds" in [line.get_label() for line in four.axes[0].get_lines()]


def test_drs_plot_seeds_writes_the_figure_and_refuses_mismatched_labels(tmp_path, capsys):
    sources = []
    for seed in range(2):
        row = tmp_path / f"exp6_seed{seed}"
        row.mkdir()
        _seed_curve(seed, 30).to_csv(row / "learning_curve.csv")
        sources.append(str(row))
    assert main(["plot", "seeds", *sources, "--out", str(tmp_path / "out")]) == 0
    _assert_images(tmp_path / "out", ["seeds"])
    assert main(["plot", "seeds", *sources, "--labels", "a"]) == 2
    assert "--labels: 1 names for 2 sources" in capsys.readouterr().err


def test_drs_curve_of_a_run_with_several_trials_names_them_instead_of_mixing_them(tmp_path, capsys):
    from torch.utils.tensorboard import SummaryWriter

    run = tmp_path / "pbt"
    for trial, offset in (("PPO_a_00000", 0.0), ("PPO_a_00001", 100.0)):
        writer = SummaryWriter(str(run / trial))
        for iteration in (1, 2, 3):
            writer.add_scalar("ray/tune/env_runners/episode_return_mean", offset + iteration, iteration)
        writer.close()
    assert main(["curve", str(run), "--out", str(tmp_path / "all")]) == 2
    error = capsys.readouterr().err
    assert "holds 2 trials (PPO_a_00000, PPO_a_00001)" in error and error.count("\n") == 1
    assert main(["curve", str(run / "PPO_a_00001"), "--out", str(tmp_path / "one")]) == 0
    curve = pd.read_csv(tmp_path / "one" / "learning_curve.csv", index_col="training_iteration")
    assert curve["episode_return_mean"].tolist() == [101.0, 102.0, 103.0]  # that trial's own values


def _titles(figure) -> list[str]:
    return [figure._suptitle.get_text() if figure._suptitle else ""] + [a.get_title() for a in figure.axes]


def test_figure_titles_name_the_row_never_a_path_and_the_return_axis_keeps_the_mean_in_view(
    learning_curve_csv,
):
    evaluation = REPO / "results" / "exp6" / "evaluation"
    episodes = pd.read_csv(evaluation / "episodes.csv")
    from analysis.evaluation import evaluation_title

    test = figures.evaluation_figure(episodes, evaluation_title(evaluation), 300.0)
    assert _titles(test)[0] == "exp6, seed 0, iteration 1000"
    # The outcome bars and their intervals share their centres.
    bars = test.axes[0]
    centres = sorted(round(p.get_x() + p.get_width() / 2, 6) for p in bars.patches if p.get_height() > 0)
    caps = sorted({round(x, 6) for line in bars.lines for x in line.get_xdata()})
    assert caps and set(caps) <= set(centres)
    curves = pd.read_csv(learning_curve_csv, index_col="training_iteration")
    curves.loc[5, "episode_return_min"] = -10_000.0  # one disastrous episode
    training = figures.training_figure(curves, "exp6", 300.0)
    low, high = training.axes[0].get_ylim()
    assert low > -1_000 and curves["episode_return_mean"].min() > low and high > 300
    for figure in (test, training, figures.curves_figure(curves, "exp6", 300.0)):
        assert not any(title.startswith("/") or "/tmp/" in title for title in _titles(figure))


def test_drs_plot_compare_draws_sources_with_one_label_as_one_rows_seeds(tmp_path):
    sources = []
    for name, seed in (("exp6", 0), ("exp6", 1), ("exp6", 2), ("replay", 0)):
        run = tmp_path / f"{name}_seed{seed}"
        run.mkdir()
        _seed_curve(seed + (10 if name == "replay" else 0), 30 + seed).to_csv(run / "learning_curve.csv")
        sources.append(str(run / "learning_curve.csv"))
    labels = ["exp6", "exp6", "exp6", "replay"]
    assert main(["plot", "compare", *sources, "--labels", *labels, "--out", str(tmp_path / "out")]) == 0
    _assert_images(tmp_path / "out", ["comparison"])
    curves = {"exp6": [_seed_curve(seed, 30 + seed) for seed in range(3)], "replay": [_seed_curve(10, 30)]}
    figure = figures.comparison_figure(curves, window=1)
    legends = [axis.get_legend() for axis in figure.axes if axis.get_legend() is not None]
    assert [[text.get_text() for text in legend.get_texts()] for legend in legends] == [
        ["exp6 (3 seeds, mean)", "replay"]
    ]  # on the first panel with lines: these curves have no distance column
    returns = figure.axes[2]
    lines = returns.get_lines()
    assert len(lines) == 5  # exp6: three seeds and their mean; replay: one run
    assert len({line.get_color() for line in lines[:4]}) == 1 and lines[4].get_color() != lines[0].get_color()
    assert [line.get_label() for line in lines if not line.get_label().startswith("_")] == [
        "exp6 (3 seeds, mean)",
        "replay",
    ]
    seeds = np.stack([frame["episode_return_mean"].to_numpy()[:30] for frame in curves["exp6"]])
    np.testing.assert_allclose(lines[3].get_ydata(), seeds.mean(axis=0))  # cut to iteration 30
    assert max(lines[4].get_xdata()) == 30


def test_the_thesis_comparison_names_seed_0_and_the_other_seeds_however_many():
    """The headline figure's legend: seed 0 with its interval, every other seed as a dot (rows
    have three or five seeds), the thesis's number."""
    columns = {}
    for terrain in ("rough", "flat"):
        for outcome in ("success", "falling"):
            column = f"{terrain}_{outcome}"
            columns |= {column: [0.6, 0.1], f"{column}_low": [0.5, 0.05], f"{column}_high": [0.7, 0.2]}
            columns[f"{column} (thesis)"] = [0.9, 0.0]
    table = pd.DataFrame({"Exp.": ["exp6", "exp1"], **columns})
    per_seed = pd.DataFrame(
        {"Exp.": ["exp6"] * 5, "seed": [0, 1, 2, 3, 4], **{c: [0.5] * 5 for c in columns if "_" in c}}
    )
    figure = figures.thesis_comparison_figure(table, per_seed)
    labels = [text.get_text() for text in figure.legends[0].get_texts()]
    assert sorted(labels) == sorted(
        ["thesis", "seed 0, rough", "seed 0, flat", "other seeds, rough", "other seeds, flat"]
    )
    dots = [c for c in figure.axes[0].collections if c.get_label() == "other seeds, rough"]
    assert len(dots) == 1 and len(dots[0].get_offsets()) == 4  # seeds 1-4 of exp6, not seed 0
