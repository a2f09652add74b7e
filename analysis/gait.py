"""The gait column of the thesis's tables, read off one episode: how each pair of legs'
hips move together, each foot's duty factor and each hip's swing, and the label they give
(crawling, dragging, trotting, pacing, bounding or skipping)."""

import numpy as np

from envs import constants as C
from envs.constants import LEG_NAMES

CRAWLING_SPEED = 0.5  # m/s: figure 4.5b, "the crawling agent (at < 0.5 m/s)"
# Gaits (gait_measures, gait_label). Legs: 0 front-left, 1 front-right, 2 rear-left, 3
# rear-right. Each gait: the pairs that move together, the pairs that move against each other.
LEG_PAIRS = {
    "diagonal_a": (0, 3),
    "diagonal_b": (1, 2),
    "lateral_left": (0, 2),
    "lateral_right": (1, 3),
    "front": (0, 1),
    "rear": (2, 3),
}
GAITS = {
    "trotting": (("diagonal_a", "diagonal_b"), ("front", "rear", "lateral_left", "lateral_right")),
    "pacing": (("lateral_left", "lateral_right"), ("front", "rear", "diagonal_a", "diagonal_b")),
    "bounding": (("front", "rear"), ("lateral_left", "lateral_right", "diagonal_a", "diagonal_b")),
}
GAIT_IN_PHASE = 0.5  # |correlation| of two hips' commanded angles that counts as (anti-)phase
GAIT_SETTLE_STEPS = C.POLICY_HZ  # the first second, the start from rest, is left out
DRAG_DUTY = 0.95  # a foot on the ground this share of the time is dragged
DRAG_SWING = 0.05  # rad: a hip that swings less than this does not step


def gait_measures(joint_targets: np.ndarray, foot_contacts: np.ndarray) -> dict[str, float]:
    """The numbers a gait is read from, after the first second (the start from rest):
    the correlation of the commanded hip angles of each pair of legs (+1: in phase, -1:
    in anti-phase), each foot's duty factor (share of steps in contact), each hip's swing
    (standard deviation, rad) and the stride frequency (the hips' dominant frequency, Hz).
    The commanded angles, not the reached ones: the PD controller's lag and velocity clip
    blur the reached angles and the contacts of even the open-loop trot beyond reading."""
    hips = np.asarray(joint_targets, dtype=float)[GAIT_SETTLE_STEPS:, 0::2]
    contacts = np.asarray(foot_contacts, dtype=float)[GAIT_SETTLE_STEPS:]
    measures: dict[str, float] = {}
    swings = hips.std(axis=0) if len(hips) > 1 else np.zeros(C.NUM_LEGS)
    for name, (a, b) in LEG_PAIRS.items():
        moving = len(hips) > 2 and min(swings[a], swings[b]) > 1e-9
        measures[f"sync/{name}"] = (
            float(np.corrcoef(hips[:, a], hips[:, b])[0, 1]) if moving else float("nan")
        )
    for leg in range(C.NUM_LEGS):
        measures[f"duty/{LEG_NAMES[leg]}"] = float(contacts[:, leg].mean()) if len(contacts) else float("nan")
        measures[f"swing/{LEG_NAMES[leg]}"] = float(swings[leg])
    if len(hips) > 2:
        spectrum = np.abs(np.fft.rfft(hips - hips.mean(axis=0), axis=0)).sum(axis=1)
        frequencies = np.fft.rfftfreq(len(hips), 1 / C.POLICY_HZ)
        measures["stride_hz"] = float(frequencies[1 + np.argmax(spectrum[1:])])
    else:
        measures["stride_hz"] = float("nan")
    return measures


def gait_label(measures: dict[str, float], mean_x_velocity: float) -> str:
    """The thesis's gait column: "crawling" below 0.5 m/s (figure 4.5b); "dragging" when a
    foot barely leaves the ground or a hip barely swings; "trotting", "pacing" or
    "bounding" when the pairs of legs that gait moves together correlate by at least
    GAIT_IN_PHASE and the pairs it moves against each other by at most -GAIT_IN_PHASE
    (GAITS); otherwise "skipping", the thesis's word for an irregular gait."""
    if mean_x_velocity < CRAWLING_SPEED:
        return "crawling"
    legs = range(C.NUM_LEGS)
    if any(measures[f"duty/{LEG_NAMES[leg]}"] >= DRAG_DUTY for leg in legs) or any(
        measures[f"swing/{LEG_NAMES[leg]}"] < DRAG_SWING for leg in legs
    ):
        return "dragging"
    for gait, (together, against) in GAITS.items():
        if all(measures[f"sync/{pair}"] >= GAIT_IN_PHASE for pair in together) and all(
            measures[f"sync/{pair}"] <= -GAIT_IN_PHASE for pair in against
        ):
            return gait
    return "skipping"
