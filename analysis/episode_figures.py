"""The figures of one episode (`drs plot episode`, `drs plot gait`): figures 4.7-4.8 (and
4.11-4.12, 4.18-4.19) and 3.7-3.8 (joints at 25 Hz, torques at 100 Hz, PD errors), the
velocity, and the gait column's frames, footfalls and hip angles over a stride."""

import pathlib

import matplotlib.pyplot as plt
import numpy as np

from analysis.episode import Episode
from analysis.figures import (
    BAND,
    FALLING,
    RAW,
    SMOOTH,
    THRESHOLD,
    THRESHOLD_LINE,
    save,
    velocity_reward_zeros,
)
from envs import constants as C

JOINT_NAMES = ("hip", "knee")
START_PHASE_STEPS = 50  # figure 3.8: the start phase is the first 50 policy steps


def _joint_grid(title: str) -> tuple[plt.Figure, np.ndarray]:
    figure, axes = plt.subplots(2, C.NUM_LEGS, figsize=(15, 5.5), sharex=True)
    for leg, name in enumerate(C.LEG_NAMES):
        for row, joint in enumerate(JOINT_NAMES):
            axes[row, leg].set_title(f"leg {leg} ({name}) {joint}", fontsize=9)
            axes[row, leg].grid(alpha=0.3)
    for axis in axes[-1]:
        axis.set_xlabel("time (s)")
    figure.suptitle(title)
    return figure, axes


def joints_figure(episode: Episode, title: str) -> plt.Figure:
    """The 25 Hz joint targets (the policy's commands) and the joint angles reached."""
    figure, axes = _joint_grid(f"{title}: joint trajectories at {C.POLICY_HZ} Hz")
    time = np.arange(1, episode.steps + 1) * C.POLICY_DT
    targets, angles = episode.stacked("joint_targets"), episode.stacked("joint_positions")
    for joint in range(C.NUM_JOINTS):
        axis = axes[joint % 2, joint // 2]
        axis.step(time, targets[:, joint], where="post", color=RAW, linewidth=1.2, label="target")
        axis.plot(time, angles[:, joint], color=SMOOTH, linewidth=1, label="angle")
    axes[0, 0].set_ylabel("hip (rad)")
    axes[1, 0].set_ylabel("knee (rad)")
    axes[0, 0].legend(fontsize=8)
    return figure


def torques_figure(episode: Episode, title: str) -> plt.Figure:
    """The PD controller's 100 Hz torque commands."""
    figure, axes = _joint_grid(f"{title}: torque commands at {C.PD_HZ} Hz")
    torques = episode.stacked("torques")
    time = np.arange(len(torques)) * C.PD_DT
    for joint in range(C.NUM_JOINTS):
        axes[joint % 2, joint // 2].plot(time, torques[:, joint], color=SMOOTH, linewidth=0.7)
        axes[joint % 2, joint // 2].set_ylim(-1.1 * C.TORQUE_LIMIT, 1.1 * C.TORQUE_LIMIT)
    axes[0, 0].set_ylabel("hip torque (N m)")
    axes[1, 0].set_ylabel("knee torque (N m)")
    return figure


def pd_error_figure(episode: Episode, title: str) -> plt.Figure:
    """Histograms of |target - angle| at every PD tick, all joints: the start phase (the
    first 50 policy steps) and after it, as figure 3.8."""
    errors = np.abs(episode.stacked("pd_errors"))
    split = START_PHASE_STEPS * C.PD_TICKS
    figure, axes = plt.subplots(1, 2, figsize=(11, 4))
    for axis, part, label in (
        (axes[0], errors[:split], f"start phase (steps 1-{START_PHASE_STEPS})"),
        (axes[1], errors[split:], f"after {START_PHASE_STEPS} steps"),
    ):
        if part.size:
            axis.hist(part.ravel(), bins=40, color=SMOOTH)
            axis.axvline(0.05, color=FALLING, linestyle="--", label="0.05 rad")
            axis.legend(title=f"max {part.max():.2f} rad, {np.mean(part < 0.05):.0%} < 0.05", fontsize=8)
        axis.set(title=label, xlabel="|PD error| (rad)", ylabel="PD ticks x joints")
        axis.set_yscale("log")
    figure.suptitle(f"{title}: PD error histograms")
    return figure


def velocity_figure(episode: Episode, title: str) -> plt.Figure:
    """Figure 4.17a: the x-velocity along the course, against the episode's v* and, for the
    velocity reward of eq. 4.5, the band where it is positive; below it the return so far
    against the success threshold."""
    distance, velocity = np.asarray(episode.distances), np.asarray(episode.x_velocities)
    target = episode.config.target_velocity
    figure, (speed, gained) = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    if episode.config.reward == "velocity":  # eq. 4.1's velocity error has no such band
        low, high = velocity_reward_zeros(target)
        speed.axhspan(low, high, color=BAND, alpha=0.25, label="velocity reward > 0")
    speed.plot(distance, velocity, color=SMOOTH, linewidth=0.9, label="x-velocity")
    speed.axhline(target, color=THRESHOLD, linestyle=":", label=f"$v^*$ = {target:g} m/s")
    speed.set(
        ylabel="x-velocity (m/s)", title=f"mean {velocity.mean():.2f} m/s, std {velocity.std():.2f} m/s"
    )
    speed.legend(fontsize=8, loc="lower right")
    gained.plot(distance, np.cumsum(episode.rewards), color=SMOOTH, linewidth=1.2, label="return so far")
    gained.axhline(episode.config.scaled_success_threshold, **THRESHOLD_LINE)
    gained.set(xlabel="distance (m)", ylabel="return", title=_terms_title(episode.reward_terms))
    gained.legend(fontsize=8, loc="upper left")
    for axis in (speed, gained):
        axis.grid(alpha=0.3)
    figure.suptitle(f"{title}: x-velocity and return")
    return figure


def episode_figures(
    episode: Episode, title: str, out_dir: pathlib.Path, suffixes: tuple[str, ...] = (".png", ".pdf")
) -> list[pathlib.Path]:
    """`drs plot episode`: figures 4.7-4.8 and 3.7-3.8 (joints, torques, PD errors) and the
    velocity of one episode."""
    paths = save(joints_figure(episode, title), out_dir, "joints_25hz", suffixes)
    paths += save(torques_figure(episode, title), out_dir, "torques_100hz", suffixes)
    paths += save(pd_error_figure(episode, title), out_dir, "pd_error", suffixes)
    paths += save(velocity_figure(episode, title), out_dir, "velocity", suffixes)
    return paths


GAIT_FRAMES = 8  # frames over one stride
GAIT_WINDOW_S = 3.0  # s of footfalls and hip angles shown
GAIT_START_S = 4.0  # s: where the window starts, well after the start from rest
GAIT_CROP_PX = (-90, 150)  # the frames' columns around the robot, px from where the camera keeps it


def gait_figure(episode: Episode, title: str) -> plt.Figure:
    """One episode's gait, to check its label by eye: frames over one stride, the
    footfall diagram (a bar where a foot is on the ground) and the commanded hip angles
    over GAIT_WINDOW_S, and the numbers the label is read from (analysis/evaluation.py)."""
    from analysis.gait import gait_label, gait_measures
    from envs.rendering import CAMERA_LEAD, VIEWPORT_W

    contacts, targets = episode.stacked("foot_contacts"), episode.stacked("joint_targets")
    measures = gait_measures(targets, contacts)
    label = gait_label(measures, float(np.mean(episode.x_velocities)))
    window = int(GAIT_WINDOW_S * C.POLICY_HZ)
    start = max(0, min(int(GAIT_START_S * C.POLICY_HZ), episode.steps - window))
    steps = np.arange(start, min(start + window, episode.steps))
    figure = plt.figure(figsize=(13, 8))
    grid = figure.add_gridspec(3, GAIT_FRAMES, height_ratios=[1.6, 1, 1])
    stride_steps = C.POLICY_HZ / measures["stride_hz"] if measures["stride_hz"] > 0 else window
    centre = int(CAMERA_LEAD * VIEWPORT_W)
    if episode.frames:
        for index in range(GAIT_FRAMES):
            step = min(start + round(index * stride_steps / GAIT_FRAMES), len(episode.frames) - 1)
            axis = figure.add_subplot(grid[0, index])
            axis.imshow(episode.frames[step][:, centre + GAIT_CROP_PX[0] : centre + GAIT_CROP_PX[1]])
            axis.set_title(f"t = {step / C.POLICY_HZ:.2f} s", fontsize=8)
            axis.axis("off")
    seconds = steps / C.POLICY_HZ
    footfalls = figure.add_subplot(grid[1, :])
    for leg in range(C.NUM_LEGS):
        on_ground = contacts[steps, leg].astype(bool)
        footfalls.fill_between(seconds, leg - 0.4, leg + 0.4, where=on_ground, step="mid", color="black")
    footfalls.set_yticks(range(C.NUM_LEGS), C.LEG_NAMES)
    footfalls.set_ylim(-0.6, C.NUM_LEGS - 0.4)
    footfalls.invert_yaxis()
    footfalls.set_title("footfalls: black where the foot is on the ground", fontsize=10)
    hips = figure.add_subplot(grid[2, :], sharex=footfalls)
    for leg, name in enumerate(C.LEG_NAMES):  # front legs dashed: a trot's diagonals overlap
        hips.plot(seconds, targets[steps, 2 * leg], label=name, linestyle="--" if leg < 2 else "-")
    hips.set(xlabel="time (s)", ylabel="commanded hip angle (rad)")
    hips.legend(fontsize=8, ncol=C.NUM_LEGS)
    hips.grid(alpha=0.3)
    sync = ", ".join(
        f"{pair} {measures[f'sync/{pair}']:+.2f}" for pair in ("diagonal_a", "diagonal_b", "front", "rear")
    )
    duty = ", ".join(f"{name} {measures[f'duty/{name}']:.2f}" for name in C.LEG_NAMES)
    figure.suptitle(
        f"{title}: {label}\nhip correlation {sync}; duty {duty}; stride {measures['stride_hz']:.2f} Hz",
        fontsize=10,
    )
    return figure


def _terms_title(terms: dict[str, float]) -> str:
    return (
        "return "
        + f"{sum(terms.values()):.0f} = "
        + " + ".join(f"{name} {value:.0f}" for name, value in terms.items())
    )
