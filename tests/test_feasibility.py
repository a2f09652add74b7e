"""The feasibility table: the ideal return of a constant-speed run per row and reading of
q-double-dot, with penalties measured on a real gait."""

import numpy as np
import pytest

from analysis import cli
from analysis.episode import open_loop_policy
from analysis.feasibility import Penalties, ideal_return, measure_penalties
from envs import constants as C


def _penalties(torque: float, acceleration_per_second: float, vertical_velocity: float = 0.0) -> Penalties:
    return Penalties(
        gait="synthetic",
        steps=1000,
        mean_speed=4.0,
        baseline_torque=0.1,
        torque={"static": torque, "drs": torque},
        joint_acceleration={
            (kind, unit): acceleration_per_second / (625 if unit == "per_step" else 1)
            for kind in ("static", "drs")
            for unit in ("per_second", "per_step")
        },
        vertical_velocity=vertical_velocity,
        vertical_velocity_near_obstacles=vertical_velocity,
        vertical_velocity_elsewhere=vertical_velocity,
        steps_near_obstacles=200,
    )


def test_the_course_takes_525_steps_at_4_m_per_s():
    assert abs(C.COURSE_LENGTH - 84.0) < 1e-9
    penalties = _penalties(torque=0.0, acceleration_per_second=0.0)
    assert ideal_return("exp6", 4.0, penalties, "per_second") == pytest.approx(525.0)


def test_the_reading_of_q_ddot_decides_whether_exp6_can_pass_300():
    # Penalties of the size measured on this project's gaits (docs/fidelity.md).
    penalties = _penalties(torque=0.15, acceleration_per_second=0.28)
    assert ideal_return("exp6", 4.0, penalties, "per_second") == pytest.approx(525 * (1 - 0.43))  # 299
    assert ideal_return("exp6", 4.0, penalties, "per_step") > 440
    assert ideal_return("exp1", 2.0, penalties, "per_second") > 500  # twice the steps at v* = 2
    assert np.isnan(ideal_return("exp1", 1.0, penalties, "per_step"))  # 2100 steps > the time limit
    baseline = ideal_return("baseline", 2.0, penalties, "per_step")
    assert baseline == pytest.approx(130 / 30 * 84.0 - 1050 * 0.1)


def test_experiments_1_to_4_pay_for_the_gaits_vertical_velocity():
    # Target [v*, 0]: a gait with a mean c1 c3 v_y^2 of 0.2 per step loses 0.2 x 525 at
    # 4 m/s in exp2 and exp4; exp5 (v_x alone) does not.
    bouncing = _penalties(torque=0.15, acceleration_per_second=0.28, vertical_velocity=0.2)
    still = _penalties(torque=0.15, acceleration_per_second=0.28)
    for row in ("exp2, exp4", "exp1", "exp3"):
        assert ideal_return(row, 4.0, still, "per_step") - ideal_return(row, 4.0, bouncing, "per_step") == (
            pytest.approx(525 * 0.2)
        )
    exp5 = ideal_return("exp5", 4.0, bouncing, "per_step")
    assert exp5 == ideal_return("exp2, exp4", 4.0, still, "per_step")
    assert ideal_return("exp6", 4.0, bouncing, "per_step") == ideal_return("exp6", 4.0, still, "per_step")


def test_measured_penalties_of_the_open_loop_trot():
    measured = measure_penalties("open-loop", open_loop_policy(), {}, [0], "flat")
    assert measured.steps > 100 and 0.5 < measured.mean_speed < 2.0
    assert 0 < measured.vertical_velocity < 0.5  # the trot moves the body up and down a little
    # The trot falls about 6.6 m out, 7 m before the first stump (flat, seed 0).
    assert measured.steps_near_obstacles == 0 and np.isnan(measured.vertical_velocity_near_obstacles)
    assert measured.vertical_velocity_elsewhere == pytest.approx(measured.vertical_velocity)
    # With a 10 m margin its last few metres count as near: a split of the same steps.
    wide = measure_penalties("open-loop", open_loop_policy(), {}, [0], "flat", obstacle_margin=10.0)
    near, elsewhere = wide.steps_near_obstacles, wide.steps - wide.steps_near_obstacles
    assert near > 0 and elsewhere > 0
    assert (
        near * wide.vertical_velocity_near_obstacles + elsewhere * wide.vertical_velocity_elsewhere
    ) / wide.steps == pytest.approx(measured.vertical_velocity)
    for kind in ("static", "drs"):
        assert measured.torque[kind] > 0
        ratio = (
            measured.joint_acceleration[(kind, "per_second")]
            / measured.joint_acceleration[(kind, "per_step")]
        )
        assert ratio == pytest.approx(C.POLICY_HZ**2)


def test_drs_feasibility_prints_both_readings_and_rejects_bad_input(capsys):
    assert cli.main(["feasibility", "open-loop", "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "| per_second | exp6 |" in out and "| per_step | exp6 |" in out
    assert cli.main(["feasibility", "--episodes", "0"]) == 2
    assert cli.main(["feasibility", "no/such/checkpoint"]) == 2
    assert "not an RLlib checkpoint" in capsys.readouterr().err
