"""Reward terms of eq. 4.1-4.2 (baseline) and eq. 4.5, 4.9-4.10 (new reward, DRS).

Each term is a small named function of the step's measurements; `RewardConfig` says which
terms are on and with which coefficients, so every row of tables 4.1-4.3 is a
configuration. Terms return their signed contribution (penalties are negative).
"""

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from envs import constants as C

REWARD_KINDS = ("baseline", "velocity")
VELOCITY_DIMS = ("xy", "x")  # tracked velocity: [v_x, v_y] vs [v_x*, 0], or v_x alone
PENALTY_KINDS = ("static", "drs")
DRS_COEFFICIENT_ORDERS = ("text", "table")
# What q-double-dot of eq. 4.5 is measured in (docs/fidelity.md): the change of joint
# velocity per second (rad/s^2) or per policy step (rad/s per 40 ms step, 25x smaller,
# so the squared term is 625x smaller).
ACCELERATION_UNITS = ("per_second", "per_step")


@dataclass(slots=True)
class StepMeasurements:
    """What one policy step measured, in SI units."""

    x: float  # body x, m from the start
    body_angle: float  # rad
    velocity: np.ndarray  # (2,) body velocity, m/s
    joint_torque: np.ndarray  # (8,) mean |torque| over the PD ticks, N m
    joint_acceleration: np.ndarray  # (8,) (qdot_t - qdot_{t-1}) / policy step, rad/s^2
    foot_contact: np.ndarray  # (4,) bool


@dataclass(frozen=True)
class RewardConfig:
    kind: str = "velocity"
    target_velocity: float = C.TARGET_VELOCITY
    velocity_dims: str = "x"
    penalty: str = "drs"
    drs_coefficients: str = "text"
    joint_acceleration_unit: str = "per_step"
    fall_penalty: float = C.FALL_PENALTY
    scale: float = 1.0  # multiplies the whole reward (section 4.4 tuned with 5)

    def __post_init__(self) -> None:
        for name, value, valid in (
            ("reward", self.kind, REWARD_KINDS),
            ("velocity_dims", self.velocity_dims, VELOCITY_DIMS),
            ("penalty", self.penalty, PENALTY_KINDS),
            ("drs_coefficients", self.drs_coefficients, DRS_COEFFICIENT_ORDERS),
            ("joint_acceleration_unit", self.joint_acceleration_unit, ACCELERATION_UNITS),
        ):
            if value not in valid:
                raise ValueError(f"{name} must be one of {valid}, got {value!r}")

    def penalty_coefficients(self, foot_contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """k1 (torque) and k2 (joint acceleration) per joint, eq. 4.9-4.10.

        "text" follows algorithm 5 and the relation c4 <= c5, c6 <= c7 of section 4.3.5:
        a leg in contact gets the smaller coefficient of each pair. "table" uses table B.1
        as printed (c4 = 0.00096 in contact), which contradicts that relation."""
        if self.penalty == "static":
            return np.full(C.NUM_JOINTS, C.STATIC_K1), np.full(C.NUM_JOINTS, C.STATIC_K2)
        k1_pair, k2_pair = (C.DRS_C4, C.DRS_C5), (C.DRS_C6, C.DRS_C7)
        if self.drs_coefficients == "text":
            k1_pair, k2_pair = sorted(k1_pair), sorted(k2_pair)
        per_joint_contact = np.repeat(foot_contact, 2)  # hip and knee follow their foot
        k1 = np.where(per_joint_contact, k1_pair[0], k1_pair[1])
        k2 = np.where(per_joint_contact, k2_pair[0], k2_pair[1])
        return k1, k2


# --- Baseline terms, eq. 4.1-4.2 -------------------------------------------------------
def robot_shaping(m: StepMeasurements) -> float:
    """RS_t = c3 x - c4 |theta_body|, with x measured from the start so that RS_0 = 0."""
    return C.BASELINE_C3 * m.x - C.BASELINE_C4 * abs(m.body_angle)


def baseline_torque(m: StepMeasurements) -> float:
    return -C.BASELINE_C2 * float(np.sum(m.joint_torque))


def baseline_velocity_error(m: StepMeasurements, target: float) -> float:
    return -C.BASELINE_C5 * abs(float(m.velocity[0]) - target)


# --- New reward terms, eq. 4.5 ---------------------------------------------------------
def velocity_reward(velocity: np.ndarray | float, target: float, dims: str = "x") -> float:
    """c1 (c2 - c3 |v - v*|^2), on [v_x, v_y] against [v*, 0] ("xy") or on v_x alone ("x")."""
    v = np.atleast_1d(np.asarray(velocity, dtype=np.float64))
    error_sq = (v[0] - target) ** 2
    if dims == "xy":
        error_sq += v[1] ** 2
    return float(C.VELOCITY_C1 * (C.VELOCITY_C2 - C.VELOCITY_C3 * error_sq))


def torque_penalty(m: StepMeasurements, k1: np.ndarray) -> float:
    """-||k1 o tau||_1 (printed with a "+" in eq. 4.5: a typo, it is a penalty)."""
    return -float(k1 @ np.abs(m.joint_torque))  # k1 >= 0


def joint_acceleration_penalty(m: StepMeasurements, k2: np.ndarray, unit: str = "per_step") -> float:
    """-||k2 o qddot||_2^2, qddot over the policy step in rad/s^2 ("per_second") or as the
    change of joint velocity over the step, rad/s ("per_step")."""
    weighted = k2 * m.joint_acceleration
    if unit == "per_step":
        weighted *= C.POLICY_DT
    return -float(weighted @ weighted)


# --- The terms of each reward kind: one table computes them and names them ----------
# Each term: (name, f(config, measurements, previous robot shaping, (k1, k2) or None)).
TermFunction = Callable[[RewardConfig, StepMeasurements, float, Any], float]
REWARD_TERMS: dict[str, tuple[tuple[str, TermFunction], ...]] = {
    "baseline": (
        ("progress", lambda c, m, shaping, k: C.BASELINE_C1 * (robot_shaping(m) - shaping)),
        ("torque", lambda c, m, shaping, k: baseline_torque(m)),
        ("velocity_error", lambda c, m, shaping, k: baseline_velocity_error(m, c.target_velocity)),
    ),
    "velocity": (
        (
            "velocity",
            lambda c, m, previous, k: velocity_reward(m.velocity, c.target_velocity, c.velocity_dims),
        ),
        ("torque", lambda c, m, previous, k: torque_penalty(m, k[0])),
        (
            "joint_acceleration",
            lambda c, m, previous, k: joint_acceleration_penalty(m, k[1], c.joint_acceleration_unit),
        ),
    ),
}
FALL = "fall"  # eq. 4.1 / 4.5's first case: P_falling instead of every other term


def reward_terms(
    config: RewardConfig, m: StepMeasurements, previous_shaping: float, fallen: bool = False
) -> dict[str, float]:
    """The unscaled reward terms of one step, "fall" last: P_falling and zeros if the
    agent fell, else the kind's terms and a zero fall term."""
    table = REWARD_TERMS[config.kind]
    if fallen:
        return {**dict.fromkeys((name for name, _ in table), 0.0), FALL: config.fall_penalty}
    coefficients = config.penalty_coefficients(m.foot_contact) if config.kind == "velocity" else None
    terms = {name: term(config, m, previous_shaping, coefficients) for name, term in table}
    terms[FALL] = 0.0
    return terms


def term_names(config: RewardConfig) -> tuple[str, ...]:
    """The names `reward_terms` returns for this config, in its order."""
    return (*(name for name, _ in REWARD_TERMS[config.kind]), FALL)
