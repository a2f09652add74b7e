"""Reward terms: eq. 4.1-4.2, eq. 4.5, DRS eq. 4.9-4.10."""

import dataclasses

import numpy as np
import pytest

from envs import constants as C
from envs.config import EnvConfig
from envs.quadruped_walker import QuadrupedWalker
from envs.rewards import RewardConfig, StepMeasurements, reward_terms, velocity_reward


def test_velocity_reward_crosses_zero_at_2_586_and_5_414():
    """Figure 4.9 with v* = 4, c1 = c2 = 1, c3 = 0.5: zeros at 4 -+ sqrt(2) (the thesis
    prints 5.141 for the upper one, a digit swap)."""
    for crossing in (2.586, 5.414):
        assert velocity_reward(crossing, 4.0) == pytest.approx(0.0, abs=1e-3)
    assert velocity_reward(2.5, 4.0) < 0 < velocity_reward(2.7, 4.0)
    assert velocity_reward(5.3, 4.0) > 0 > velocity_reward(5.5, 4.0)
    assert velocity_reward(4.0, 4.0) == pytest.approx(1.0)


def test_xy_velocity_term_penalises_vertical_speed_and_x_term_does_not():
    assert velocity_reward([4.0, 1.0], 4.0, "xy") == pytest.approx(0.5)
    assert velocity_reward([4.0, 1.0], 4.0, "x") == pytest.approx(1.0)


def _measurements(contact) -> StepMeasurements:
    return StepMeasurements(
        x=1.0,
        body_angle=0.1,
        velocity=np.array([3.0, 0.5]),
        joint_torque=np.full(8, 10.0),
        joint_acceleration=np.full(8, 50.0),
        foot_contact=np.array(contact),
    )


def test_drs_coefficients_switch_with_foot_contact():
    config = RewardConfig(penalty="drs", drs_coefficients="text")
    k1, k2 = config.penalty_coefficients(np.array([True, False, True, False]))
    # Text relation (c4 <= c5, c6 <= c7): the leg in contact gets the smaller coefficient.
    np.testing.assert_allclose(k1, [0.00024, 0.00024, 0.00096, 0.00096] * 2)
    np.testing.assert_allclose(k2, [0.0012, 0.0012, 0.0024, 0.0024] * 2)
    table = RewardConfig(penalty="drs", drs_coefficients="table")
    k1, k2 = table.penalty_coefficients(np.array([True, False, True, False]))
    np.testing.assert_allclose(k1, [C.DRS_C4] * 2 + [C.DRS_C5] * 2 + [C.DRS_C4] * 2 + [C.DRS_C5] * 2)
    np.testing.assert_allclose(k2, [C.DRS_C6] * 2 + [C.DRS_C7] * 2 + [C.DRS_C6] * 2 + [C.DRS_C7] * 2)


def test_drs_penalty_is_lower_in_contact_and_static_ignores_contact():
    drs = RewardConfig(penalty="drs")
    grounded = reward_terms(drs, _measurements([True] * 4), 0.0)
    airborne = reward_terms(drs, _measurements([False] * 4), 0.0)
    assert airborne["torque"] < grounded["torque"] < 0
    assert airborne["joint_acceleration"] < grounded["joint_acceleration"] < 0
    static = RewardConfig(penalty="static")
    assert reward_terms(static, _measurements([True] * 4), 0.0) == reward_terms(
        static, _measurements([False] * 4), 0.0
    )


def test_new_reward_terms_by_hand():
    config = RewardConfig(penalty="static", velocity_dims="xy", joint_acceleration_unit="per_second")
    terms = reward_terms(config, _measurements([True] * 4), 0.0)
    assert terms["velocity"] == pytest.approx(1.0 - 0.5 * (1.0**2 + 0.5**2))
    assert terms["torque"] == pytest.approx(-C.STATIC_K1 * 8 * 10.0)
    assert terms["joint_acceleration"] == pytest.approx(-8 * (C.STATIC_K2 * 50.0) ** 2)


def test_joint_acceleration_per_step_is_the_change_of_joint_velocity_per_policy_step():
    measurements = _measurements([True] * 4)  # qddot = 50 rad/s^2 = 2 rad/s per 40 ms step
    per_second = reward_terms(
        RewardConfig(penalty="static", joint_acceleration_unit="per_second"), measurements, 0.0
    )["joint_acceleration"]
    per_step = reward_terms(
        RewardConfig(penalty="static", joint_acceleration_unit="per_step"), measurements, 0.0
    )["joint_acceleration"]
    assert per_step == pytest.approx(-8 * (C.STATIC_K2 * 50.0 * C.POLICY_DT) ** 2)
    assert per_second / per_step == pytest.approx(C.POLICY_HZ**2)  # 625


def test_the_env_takes_the_unit_and_rejects_an_unknown_one():
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 8))
    terms = {}
    for unit in ("per_second", "per_step"):
        env = QuadrupedWalker(joint_acceleration_unit=unit)
        env.reset(seed=3)
        terms[unit] = [env.step(a)[4]["reward_terms"] for a in actions]
    for second, step in zip(terms["per_second"], terms["per_step"]):
        assert second["velocity"] == step["velocity"]  # same trajectory
        assert second["joint_acceleration"] == pytest.approx(step["joint_acceleration"] * 625)
    with pytest.raises(ValueError, match="joint_acceleration_unit"):
        QuadrupedWalker(joint_acceleration_unit="rad/s")


def test_baseline_terms_by_hand():
    config = RewardConfig(kind="baseline", target_velocity=2.0)
    previous = 0.2
    terms = reward_terms(config, _measurements([True] * 4), previous)
    assert terms["progress"] == pytest.approx(130 / 30 * 1.0 - 5.0 * 0.1 - previous)
    assert terms["torque"] == pytest.approx(-0.00035 * 80.0)
    assert terms["velocity_error"] == pytest.approx(-C.BASELINE_C5 * 1.0)


def test_baseline_progress_sums_to_the_distance_travelled():
    """The shaping differences telescope: the sum of progress terms is RS at the end."""
    env = QuadrupedWalker(reward="baseline", target_velocity=2.0)
    env.reset(seed=0, options={"terrain": "flat", "obstacles": []})
    progress, info = 0.0, {}
    for _ in range(30):
        _, _, terminated, _, info = env.step(np.zeros(8, dtype=np.float32))
        progress += info["reward_terms"]["progress"]
    expected = C.BASELINE_C3 * info["distance"] - C.BASELINE_C4 * abs(env.body.angle)
    assert not terminated
    assert progress == pytest.approx(expected)


def test_the_default_reading_of_q_ddot_is_per_step_and_thesis_yaml_says_so():
    from tuning import experiment_file

    assert RewardConfig().joint_acceleration_unit == "per_step"
    assert QuadrupedWalker().reward_config.joint_acceleration_unit == "per_step"
    for name, entry in experiment_file.load_file("experiments/thesis.yaml").items():
        assert entry["config"]["env_config"]["joint_acceleration_unit"] == "per_step", name


def test_the_reward_takes_its_parameters_under_the_env_configs_names():
    """Each RewardConfig parameter is the EnvConfig parameter of the same name, but the
    reward's own kind and scale, which the env's config calls reward and reward_scale."""
    the_rewards_own = {"kind": "reward", "scale": "reward_scale"}
    names = {the_rewards_own.get(field.name, field.name) for field in dataclasses.fields(RewardConfig)}
    assert names <= set(EnvConfig.parameters())
