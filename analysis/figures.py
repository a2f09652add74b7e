"""The thesis's figures, regenerated with matplotlib (each as PNG and PDF).

drs plot training RUN_DIR|learning_curve.csv   figures 4.1, 4.16a-b: return and entropy
drs plot seeds RUN_DIR|ROW_DIR ...             one row's learning curves over training seeds
drs plot test EVALUATION_DIR                   figures 4.2, 4.16: test outcomes
drs plot episode CHECKPOINT|open-loop          figures 4.7-4.8 (and 4.11-4.12, 4.18-4.19),
                                               3.7-3.8: joints, torques, PD errors
drs plot gait CHECKPOINT|open-loop             the gait column: frames over a stride, footfalls
drs plot velocity-reward                       figure 4.9: the velocity reward's shape
drs plot pd-response                           figure 3.6: PD control frequency
"""

import itertools
import pathlib
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from analysis.protocol import EPISODES_PER_TERRAIN
from envs import constants as C
from envs.rewards import velocity_reward

RAW, SMOOTH, BAND, THRESHOLD = "lightskyblue", "navy", "gold", "green"  # figure 4.1's colours
THRESHOLD_LINE = {"color": THRESHOLD, "linestyle": ":", "linewidth": 2, "label": "success threshold"}
SUCCESS, FALLING, OTHER_FAILURE, BATCH = "tab:green", "tab:red", "silver", "gold"
TERRAIN_COLOURS = {"rough": "tab:brown", "flat": "tab:blue"}
BATCH_EPISODES = 10  # figure 4.16: each bar is the success rate of 10 test episodes
PD_TEST_FREQUENCY, PD_TEST_AMPLITUDE = 0.5, 0.3  # Hz, rad: the sinusoid of the PD test
PLANT_DT = 1e-4  # s, integration step of the mass-spring-damper of figure 3.6
PLOT_HZ = 250  # figure 3.6 is "plotted in 250 Hz"


def save(
    figure: plt.Figure, out_dir: pathlib.Path, name: str, suffixes: tuple[str, ...] = (".png", ".pdf")
) -> list[pathlib.Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{name}{suffix}" for suffix in suffixes]
    if figure.get_layout_engine() is None:  # a figure laid out as it was made keeps its layout
        figure.tight_layout()
    for path in paths:
        figure.savefig(path, dpi=120)
    plt.close(figure)
    return paths


def smooth(values: pd.Series, window: int) -> pd.Series:
    """Centred moving average; the ends use the points available."""
    return values.rolling(window, center=True, min_periods=1).mean()


# --- Training curves (figures 4.1, 4.16a-b) ---------------------------------------------
def _return_band(axis: plt.Axes, curves: pd.DataFrame) -> bool:
    """The min-max band of the episode returns, where the curves have it."""
    if not {"episode_return_min", "episode_return_max"} <= set(curves):
        return False
    axis.fill_between(
        curves.index,
        curves["episode_return_min"],
        curves["episode_return_max"],
        color=BAND,
        alpha=0.35,
        linewidth=0,
        label="min-max",
    )
    return True


def informative_return_range(curves: pd.DataFrame, threshold: float) -> tuple[float, float]:
    """The return axis's limits: the mean curve and the success threshold with a margin.
    The min-max band reaches far below (single episodes of -10 000) and would flatten the
    mean into a line at the top; it is clipped at the axis."""
    mean = curves["episode_return_mean"].dropna()
    low, high = min(mean.quantile(0.005), threshold), max(mean.max(), threshold)
    margin = 0.15 * (high - low or 1.0)
    return low - margin, high + margin


def training_figure(curves: pd.DataFrame, title: str, threshold: float, window: int = 20) -> plt.Figure:
    """(a) raw and smoothed mean return, the min-max band, the success `threshold` (in the
    returns' units: `recorded_threshold`); (b) the policy entropy. `curves` is `drs
    curve`'s table (one row per iteration)."""
    figure, (returns, entropy) = plt.subplots(1, 2, figsize=(12, 4.2))
    iterations = curves.index
    _return_band(returns, curves)
    returns.plot(iterations, curves["episode_return_mean"], color=RAW, linewidth=1, label="mean (raw)")
    returns.plot(
        iterations,
        smooth(curves["episode_return_mean"], window),
        color=SMOOTH,
        linewidth=2,
        label=f"mean (smoothed, {window} iterations)",
    )
    returns.axhline(threshold, **THRESHOLD_LINE)
    returns.set(
        title="(a) episode return (min-max band clipped)",
        xlabel="training iteration",
        ylabel="return",
        ylim=informative_return_range(curves, threshold),
    )
    returns.legend(fontsize=8, loc="lower right")
    if "entropy" in curves:
        entropy.plot(iterations, curves["entropy"], color=RAW, linewidth=1, label="raw")
        entropy.plot(
            iterations, smooth(curves["entropy"], window), color=SMOOTH, linewidth=2, label="smoothed"
        )
        entropy.legend(fontsize=8)
    entropy.set(title="(b) policy entropy", xlabel="training iteration", ylabel="entropy")
    for axis in (returns, entropy):
        axis.grid(alpha=0.3)
    figure.suptitle(title)
    return figure


# drs curve's panels: the training figure's return and entropy, and what else a run logs.
CURVE_PANELS = (
    ("episode_return_mean", "mean episode return"),
    ("distance", "distance (m)"),
    ("mean_x_velocity", "mean x-velocity (m/s)"),
    ("falling_rate", "falling rate"),
    ("success_rate", "success rate"),
    ("entropy", "policy entropy"),
    ("vf_explained_var_batch", "critic: explained variance (batch)"),
    ("vf_clipped_fraction", "critic: share of samples clipped"),
)


def curves_figure(curves: pd.DataFrame, title: str, threshold: float, window: int = 20) -> plt.Figure:
    """Every logged curve of a run in the training figure's style: raw and smoothed, the
    min-max band and the success threshold on the return."""
    figure, axes = plt.subplots(2, 4, figsize=(17, 6.5), sharex=True)
    for axis, (column, label) in zip(axes.flat, CURVE_PANELS):
        if column in curves:
            axis.plot(curves.index, curves[column], color=RAW, linewidth=1)
            axis.plot(curves.index, smooth(curves[column], window), color=SMOOTH, linewidth=2)
        if column == "episode_return_mean" and _return_band(axis, curves):
            axis.axhline(threshold, **THRESHOLD_LINE)
            axis.legend(loc="lower right", fontsize=8)
            axis.set_ylim(informative_return_range(curves, threshold))
        axis.set_title(label, fontsize=10)
        axis.grid(alpha=0.3)
    for axis in axes[-1]:
        axis.set_xlabel("training iteration")
    figure.suptitle(title, fontsize=11)
    return figure


COMPARED = (
    ("distance", "distance (m)"),
    ("mean_x_velocity", "mean x-velocity (m/s)"),
    ("episode_return_mean", "mean episode return"),
    ("episode_len_mean", "episode length (steps)"),
    ("entropy", "policy entropy"),
    ("vf_explained_var_batch", "critic: explained variance (batch)"),
)


def comparison_figure(curves: dict[str, list[pd.DataFrame]], window: int = 10) -> plt.Figure:
    """Several rows' learning curves on common axes (smoothed over `window` iterations),
    cut to the iterations every run reached, so that they compare at equal budget. A row
    of one run is one line; a row of several (its training seeds) is one colour, each seed
    thin and their mean (IQM from 4 seeds, `seed_statistic`) thick."""
    common = min(int(frame.index.max()) for runs in curves.values() for frame in runs)
    figure, axes = plt.subplots(2, 3, figsize=(15, 7), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for axis, (column, label) in zip(axes.flat, COMPARED):
        for (name, runs), colour in zip(curves.items(), itertools.cycle(colours)):
            present = [frame.loc[frame.index <= common, column] for frame in runs if column in frame]
            if not present:
                continue
            aligned = pd.concat([smooth(values, window) for values in present], axis=1).dropna()
            iterations, smoothed = aligned.index, aligned.to_numpy().T
            legend = name
            if len(present) > 1:
                for seed in smoothed:
                    axis.plot(iterations, seed, color=colour, linewidth=0.6, alpha=0.45)
                legend = f"{name} ({len(present)} seeds, {'IQM' if len(present) >= 4 else 'mean'})"
            axis.plot(iterations, seed_statistic(smoothed), color=colour, linewidth=1.6, label=legend)
        axis.set_title(label, fontsize=10)
        axis.grid(alpha=0.3)
    for axis in axes[-1]:
        axis.set_xlabel("training iteration")
    # The legend goes on the first panel that drew a line: a curve may lack a column (distance).
    labelled = next((axis for axis in axes.flat if axis.get_legend_handles_labels()[0]), None)
    if labelled is not None:
        labelled.legend(fontsize=8)
    figure.suptitle(f"learning curves to iteration {common} (mean over {window} iterations)")
    return figure


OVER_SEEDS = (
    ("episode_return_mean", "mean episode return (training, stochastic policy)"),
    ("success_rate", "success rate (training, stochastic policy)"),
    ("falling_rate", "falling rate (training, stochastic policy)"),
    ("vf_explained_var_batch", "critic: explained variance (batch)"),
)
SEED_BAND_RESAMPLES, SEED_BAND_SEED = 2000, 0


def seed_statistic(values: np.ndarray) -> np.ndarray:
    """Over the seeds (rows): the mean, or from 4 seeds on the interquartile mean (the
    middle half, int(n / 4) cut from each end), per column."""
    ordered = np.sort(values, axis=0)
    cut = len(ordered) // 4 if len(ordered) >= 4 else 0
    return ordered[cut : len(ordered) - cut].mean(axis=0)


def seeds_figure(curves: dict[str, pd.DataFrame], title: str, window: int = 20) -> plt.Figure:
    """One row's learning curves over training seeds, to the iteration every seed reached:
    each seed thin, the mean (IQM from 4 seeds) thick with a 95 % bootstrap band over the
    seeds, all smoothed over `window` iterations, against env steps."""
    common = min(int(frame.index.max()) for frame in curves.values())
    frames = [frame.loc[frame.index <= common] for frame in curves.values()]
    steps = (
        frames[0]["env_steps"] if "env_steps" in frames[0] else pd.Series(frames[0].index, frames[0].index)
    )
    figure, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    rng = np.random.default_rng(SEED_BAND_SEED)
    for axis, (column, label) in zip(axes.flat, OVER_SEEDS):
        present = [(name, frame) for name, frame in zip(curves, frames) if column in frame]
        if not present:
            axis.set_visible(False)
            continue
        values = np.stack([smooth(frame[column], window).to_numpy() for _, frame in present])
        for name, row in zip((name for name, _ in present), values):
            axis.plot(steps / 1e6, row, linewidth=0.8, alpha=0.6, label=name)
        draws = rng.integers(0, len(values), size=(SEED_BAND_RESAMPLES, len(values)))
        band = np.quantile(np.stack([seed_statistic(values[draw]) for draw in draws]), [0.025, 0.975], axis=0)
        centre = "IQM" if len(values) >= 4 else "mean"
        axis.fill_between(
            steps / 1e6, band[0], band[1], color="black", alpha=0.15, linewidth=0, label="95 % band"
        )
        axis.plot(
            steps / 1e6, seed_statistic(values), color="black", linewidth=2, label=f"{centre} of the seeds"
        )
        axis.set_title(label, fontsize=10)
        axis.grid(alpha=0.3)
    for axis in axes[-1]:
        axis.set_xlabel("env steps (millions)")
    axes[0, 0].legend(fontsize=8)
    seeds = len(curves)
    figure.suptitle(f"{title}: {seeds} training seeds to iteration {common} (mean over {window} iterations)")
    return figure


# --- Test results (figures 4.2, 4.16) ---------------------------------------------------
def evaluation_figure(episodes: pd.DataFrame, title: str, threshold: float) -> plt.Figure:
    """(a) success / falling / other failure per terrain with 95 % Wilson intervals,
    (b) the return histogram with the success threshold, (c) the success rate of each
    batch of 10 episodes."""
    from analysis.evaluation import summarize

    summary = summarize(episodes)
    terrains = list(summary["terrain"])
    figure, (bars, histogram, batches) = plt.subplots(1, 3, figsize=(15, 4.4))
    x = np.arange(len(terrains))
    success, falling = summary["success_rate"].to_numpy(), summary["falling_rate"].to_numpy()
    outcomes = (  # one bar each, side by side, each interval on its bar's centre
        ("success", success, summary["success_low"], summary["success_high"], SUCCESS),
        ("fell", falling, summary["falling_low"], summary["falling_high"], FALLING),
        ("failed, did not fall", 1.0 - success - falling, None, None, OTHER_FAILURE),
    )
    width = 0.26
    for index, (label, rate, low, high, colour) in enumerate(outcomes):
        centres = x + (index - 1) * width
        bars.bar(centres, rate, width=width, color=colour, label=label)
        if low is not None:
            spread = np.maximum(0.0, [rate - low, high - rate])  # rounding at p = 0 or 1
            bars.errorbar(centres, rate, yerr=spread, fmt="none", ecolor="black", capsize=3)
    bars.set_xticks(x, [f"{t}\n({n} episodes)" for t, n in zip(terrains, summary["episodes"])])
    bars.set(title="(a) outcomes (95 % Wilson intervals)", ylabel="share of episodes", ylim=(0, 1.3))
    bars.legend(fontsize=8, loc="upper center", ncol=3, frameon=False)

    edges = np.histogram_bin_edges(np.append(episodes["return"], threshold), bins=25)
    for terrain in terrains:
        returns = episodes.loc[episodes["terrain"] == terrain, "return"]
        histogram.hist(
            returns,
            bins=edges,
            alpha=0.55,
            color=TERRAIN_COLOURS.get(terrain),
            label=f"{terrain}: min {returns.min():.0f}, mean {returns.mean():.1f}, max {returns.max():.0f}",
        )
    histogram.axvline(threshold, **THRESHOLD_LINE)
    histogram.set(title="(b) test returns", xlabel="episode return", ylabel="episodes")
    histogram.xaxis.set_major_locator(plt.MaxNLocator(6))  # labels of 5-digit returns do not collide
    histogram.legend(fontsize=7, loc="upper left")

    width = 0.8 / len(terrains)
    for index, terrain in enumerate(terrains):
        group = episodes[episodes["terrain"] == terrain].reset_index(drop=True)
        rates = group["success"].astype(float).groupby(group.index // BATCH_EPISODES).mean()
        batches.bar(
            rates.index + 1 + (index - (len(terrains) - 1) / 2) * width,
            rates,
            width=width,
            color=BATCH if index == 0 else TERRAIN_COLOURS.get(terrain),
            edgecolor="black",
            linewidth=0.5,
            label=f"{terrain} (overall {group['success'].mean():.0%})",
        )
    batches.set(
        title=f"(c) success rate per batch of {BATCH_EPISODES}",
        xlabel=f"batch ({BATCH_EPISODES} consecutive terrain seeds each)",
        ylabel="success rate",
        ylim=(0, 1.3),
    )
    batches.legend(fontsize=8, loc="upper center", ncol=2, frameon=False)
    for axis in (bars, histogram, batches):
        axis.grid(alpha=0.3, axis="y")
    figure.suptitle(title)
    return figure


# --- Our rows against the thesis (the headline figure of README and RESULTS.md) ----------
def thesis_comparison_figure(table: pd.DataFrame, per_seed: pd.DataFrame | None = None) -> plt.Figure:
    """Success and falling rate of each row of table 4.3 on each terrain: ours (seed 0, with
    its 95 % Wilson interval; other seeds as small dots) beside the thesis's number (a
    hollow diamond). `table` is `drs table --paper`'s frame, `per_seed` `drs seeds`'."""
    figure, axes = plt.subplots(1, 2, figsize=(13, 4.4), sharey=True, layout="constrained")
    rows = list(table["Exp."])
    x = np.arange(len(rows))
    for axis, outcome in zip(axes, ("success", "falling")):
        for offset, terrain in ((-0.17, "rough"), (0.17, "flat")):
            column, colour = f"{terrain}_{outcome}", TERRAIN_COLOURS.get(terrain)
            ours = table[column].to_numpy(dtype=float)
            spread = np.maximum(0.0, [ours - table[f"{column}_low"], table[f"{column}_high"] - ours])
            axis.errorbar(
                x + offset, ours, yerr=spread, fmt="o", color=colour, capsize=3, label=f"seed 0, {terrain}"
            )
            axis.scatter(
                x + offset,
                table[f"{column} (thesis)"],
                marker="D",
                facecolor="none",
                edgecolor="black",
                zorder=3,
                label="thesis" if terrain == "rough" else None,
            )
            if per_seed is not None and len(per_seed):
                others = per_seed[(per_seed["seed"] != 0) & per_seed["Exp."].isin(rows)]
                positions = [rows.index(name) + offset for name in others["Exp."]]
                axis.scatter(
                    positions,
                    others[column],
                    s=12,
                    color=colour,
                    alpha=0.6,
                    label=f"other seeds, {terrain}" if len(others) else None,
                )
        axis.set_xticks(x, rows)
        axis.set(title=f"{outcome} rate, {EPISODES_PER_TERRAIN} episodes per terrain", ylim=(-0.04, 1.04))
        axis.grid(alpha=0.3, axis="y")
    axes[0].set_ylabel("share of episodes")
    handles, labels = axes[0].get_legend_handles_labels()
    # Below the panels: a seed that falls every time puts a dot at the top of any panel.
    figure.legend(handles, labels, fontsize=8, loc="outside lower center", ncol=len(labels))
    figure.suptitle("Tables 4.1-4.3: this reproduction (deterministic policy) against the thesis")
    return figure


# --- The velocity reward (figure 4.9) ---------------------------------------------------
def velocity_reward_zeros(target: float) -> tuple[float, float]:
    """Where c1 (c2 - c3 (v - v*)^2) = 0: v* -+ sqrt(c2 / c3)."""
    half_width = np.sqrt(C.VELOCITY_C2 / C.VELOCITY_C3)
    return target - half_width, target + half_width


def velocity_reward_figure(target: float = C.TARGET_VELOCITY) -> plt.Figure:
    velocities = np.linspace(0.0, 2 * target, 400)
    rewards = [velocity_reward(v, target) for v in velocities]
    low, high = velocity_reward_zeros(target)
    figure, axis = plt.subplots(figsize=(7, 4))
    axis.plot(velocities, rewards, color=SMOOTH, linewidth=2, label="velocity reward")
    axis.axhline(0.0, color="black", linewidth=0.8)
    axis.axvline(target, color=THRESHOLD, linestyle=":", label=f"$v^*$ = {target:g} m/s")
    axis.fill_between(velocities, rewards, 0, where=np.array(rewards) > 0, color=SUCCESS, alpha=0.2)
    for zero, name in ((low, "lower"), (high, "upper")):
        axis.plot(zero, 0.0, "o", color=FALLING)
        axis.annotate(f"$v^*_{{{name}}}$ = {zero:.3f}", (zero, 0.0), (zero, -2.0), ha="center", fontsize=9)
    axis.set(title="velocity reward shape (eq. 4.5)", xlabel="$v_x$ (m/s)", ylabel="reward per step")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    return figure


# --- PD control frequency (figure 3.6) --------------------------------------------------
def leg_inertia() -> float:
    """Moment of inertia of one straight leg about its hip, kg m^2 (two uniform boxes)."""
    length = C.UPPER_LEG_PX[1] * C.SCALE
    upper = C.LEG_DENSITY * C.UPPER_LEG_PX[0] * C.UPPER_LEG_PX[1] * C.SCALE**2
    lower = C.LEG_DENSITY * C.LOWER_LEG_PX[0] * C.LOWER_LEG_PX[1] * C.SCALE**2
    return upper * length**2 / 3 + lower * (length**2 / 12 + (1.5 * length) ** 2)


def pd_response(
    control_hz: float,
    duration: float = 4.0,
    frequency: float = PD_TEST_FREQUENCY,
    amplitude: float = PD_TEST_AMPLITUDE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A hip (leg inertia, Kp, Kd, torque and speed limits of the environment) following a
    sinusoid sampled at 25 Hz, its PD torque updated at `control_hz` and held in between.
    Returns time, the continuous sinusoid and the joint angle, at 250 Hz."""
    inertia = leg_inertia()
    steps = round(duration / PLANT_DT)
    policy_every = round(1 / (C.POLICY_HZ * PLANT_DT))
    control_every = round(1 / (control_hz * PLANT_DT))
    plot_every = round(1 / (PLOT_HZ * PLANT_DT))
    angle = speed = torque = target = 0.0
    angles = []
    for step in range(steps):
        if step % policy_every == 0:
            target = amplitude * np.sin(2 * np.pi * frequency * step * PLANT_DT)
        if step % control_every == 0:
            torque = np.clip(C.KP_HIP * (target - angle) - C.KD_HIP * speed, -C.TORQUE_LIMIT, C.TORQUE_LIMIT)
        speed = np.clip(speed + torque / inertia * PLANT_DT, -C.HIP_SPEED_LIMIT, C.HIP_SPEED_LIMIT)
        angle += speed * PLANT_DT
        if step % plot_every == 0:
            angles.append(angle)
    time = np.arange(len(angles)) / PLOT_HZ
    return time, amplitude * np.sin(2 * np.pi * frequency * time), np.array(angles)


def pd_response_figure(frequencies: Sequence[float] = (25, 50, 100, 200)) -> plt.Figure:
    figure, (full, zoom) = plt.subplots(1, 2, figsize=(13, 4.2), gridspec_kw={"width_ratios": (2, 1)})
    time = reference = None
    for control_hz in frequencies:
        time, reference, angles = pd_response(control_hz)
        rms = np.sqrt(np.mean((angles - reference) ** 2))
        for axis in (full, zoom):
            axis.plot(
                time, angles, linewidth=1.2, label=f"$f_{{PD}}$ = {control_hz:g} Hz (RMS error {rms:.3f} rad)"
            )
    crest = 1 / (4 * PD_TEST_FREQUENCY) + 1 / PD_TEST_FREQUENCY  # the second crest
    for axis in (full, zoom):
        axis.plot(time, reference, color="black", linestyle="--", linewidth=1, label="sinusoid")
        axis.grid(alpha=0.3)
        axis.set_xlabel("time (s)")
    zoom.set_xlim(crest - 0.3, crest + 0.3)
    zoom.set_ylim(PD_TEST_AMPLITUDE * 0.6, PD_TEST_AMPLITUDE * 1.5)
    zoom.set_title("zoom: a crest")
    full.set(
        title=f"hip response to a {PD_TEST_FREQUENCY:g} Hz sinusoid sampled at {C.POLICY_HZ} Hz "
        f"(plotted at {PLOT_HZ} Hz)",
        ylabel="angle (rad)",
    )
    full.legend(fontsize=8, loc="lower left")
    return figure
