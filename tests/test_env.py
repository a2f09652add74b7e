"""QuadrupedWalker-v0: API, physics, limits, control, determinism, locomotion."""

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs import constants as C
from envs.open_loop import SinusoidalGait
from envs.quadruped_walker import OBS_FOOT_CONTACTS, QuadrupedWalker
from envs.robot import JOINT_HIGH, JOINT_LOW, JOINT_SPEED_LIMIT, targets_to_action

# pymunk's limit joint acts once a joint is past its limit, so a joint arriving at speed v
# overshoots by about v * dt (6 rad/s * 5 ms = 0.03 rad) before the solver stops it and
# pulls it back. Measured over 10^4 steps: 99th percentile 0.009 rad (random actions),
# 0.026 rad (saturated, alternating); worst 0.05 rad.
JOINT_LIMIT_TOLERANCE = 0.08  # rad, worst case
JOINT_LIMIT_P99_TOLERANCE = 0.04  # rad


def test_registered_under_both_names():
    for env_id in ("QuadrupedWalker-v0", "envs:QuadrupedWalker-v0"):
        env = gym.make(env_id, lidar="old")
        assert isinstance(env.unwrapped, QuadrupedWalker)
        assert env.unwrapped.lidar == "old"
        env.close()


@pytest.mark.smoke
def test_gymnasium_env_checker_passes_without_warnings():
    env = gym.make(envs.ENV_ID, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=False)
    assert [str(w.message) for w in caught] == []


def test_spaces_are_normalised():
    env = QuadrupedWalker()
    assert env.observation_space.shape == (44,)
    assert env.action_space.shape == (8,)
    for space in (env.observation_space, env.action_space):
        assert np.all(space.low == -1.0) and np.all(space.high == 1.0)


def test_masses_match_section_3_2():
    env = QuadrupedWalker()
    env.reset(seed=0)
    masses = env.masses
    assert masses["body"] == pytest.approx(C.BODY_MASS, abs=0.005)
    assert masses["upper_leg"] == pytest.approx(C.UPPER_LEG_MASS, abs=0.005)
    assert masses["lower_leg"] == pytest.approx(C.LOWER_LEG_MASS, abs=0.005)
    # The thesis adds the rounded masses (11.47 + 4 * 0.54 = 13.63); the exact sum of the
    # exact part masses is 13.643 (docs/fidelity.md).
    assert masses["total"] == pytest.approx(C.TOTAL_MASS, abs=0.015)


def _alternating_extreme_actions(step: int) -> np.ndarray:
    """Every joint slammed from one end of its range to the other every 5 steps."""
    sign = 1.0 if (step // 5) % 2 == 0 else -1.0
    return sign * np.array([1, -1, -1, 1, 1, -1, -1, 1], dtype=np.float32)


@pytest.mark.parametrize("policy", ["random", "extreme"])
def test_limits_hold_and_state_stays_finite(policy):
    env = QuadrupedWalker()
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    excess, worst_speed, episodes = [], 0.0, 0
    for step in range(10_000):
        action = rng.uniform(-1, 1, 8) if policy == "random" else _alternating_extreme_actions(step)
        obs, reward, terminated, truncated, _ = env.step(action)
        q, qd = env.joint_state
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd))
        assert np.all(np.abs(obs) <= 1.0)
        excess.append(max(np.max(q - JOINT_HIGH), np.max(JOINT_LOW - q)))
        worst_speed = max(worst_speed, float(np.max(np.abs(qd) / JOINT_SPEED_LIMIT)))
        x, y = env.body.position
        assert y > env.terrain.ground_height(x), f"body centre below the ground at step {step}"
        if terminated or truncated:
            episodes += 1
            env.reset()
    assert episodes > 10  # the check covered many starts, falls included
    assert max(excess) < JOINT_LIMIT_TOLERANCE
    assert np.percentile(excess, 99) < JOINT_LIMIT_P99_TOLERANCE
    assert worst_speed <= 1.0 + 1e-9  # algorithm 2's clip is exact at every PD tick


@pytest.mark.parametrize("hold_body", [False, True])
def test_joint_state_matches_the_link_bodies(hold_body):
    """The env reads all links in one pymunk batch call; here each body is read on its own."""
    env = QuadrupedWalker()
    env.reset(seed=3, options={"hold_body": hold_body})
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(rng.uniform(-1, 1, 8))
        body = env.body
        angles, velocities = [], []
        for upper_shape, lower_shape in env.leg_shapes:
            upper, lower = upper_shape.body, lower_shape.body
            angles += [upper.angle - body.angle, upper.angle - lower.angle]
            velocities += [
                upper.angular_velocity - body.angular_velocity,
                upper.angular_velocity - lower.angular_velocity,
            ]
        q, qd = env.joint_state
        np.testing.assert_allclose(q, angles, atol=1e-12)
        np.testing.assert_allclose(qd, np.clip(velocities, -JOINT_SPEED_LIMIT, JOINT_SPEED_LIMIT), atol=1e-9)


def test_pd_tracks_a_sinusoid_with_the_body_held():
    """Section 3.4 / figure 3.8: after 50 steps the joint error is mostly under 0.05 rad.
    Target: a 0.5 Hz, 0.3 rad sinusoid around each joint's mid-range, sampled at 25 Hz;
    error measured at the end of each 40 ms step against that step's target."""
    env = QuadrupedWalker()
    env.reset(seed=0, options={"hold_body": True})
    body_start = tuple(env.body.position)
    mid = (JOINT_LOW + JOINT_HIGH) / 2
    errors = []
    for step in range(300):
        target = mid + 0.3 * np.sin(2 * np.pi * 0.5 * step / C.POLICY_HZ + np.arange(8))
        env.step(targets_to_action(target))
        errors.append(np.abs(env.joint_state[0] - target))
    after_start = np.array(errors[50:])
    assert tuple(env.body.position) == body_start
    assert np.mean(after_start < 0.05) > 0.95
    assert np.median(after_start) < 0.02
    # The start phase is worse (the joints accelerate from rest), as in figure 3.8.
    assert np.max(errors[:50]) > np.max(after_start)


def test_pd_torques_are_exposed_and_clipped():
    env = QuadrupedWalker()
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(8, dtype=np.float32))
    torques = info["torques"]
    assert torques.shape == (C.PD_TICKS, C.NUM_JOINTS)
    assert np.max(np.abs(torques)) == pytest.approx(C.TORQUE_LIMIT)  # a full step saturates
    assert np.all(np.abs(torques) <= C.TORQUE_LIMIT)


def test_pd_errors_are_the_errors_the_controller_acted_on():
    env = QuadrupedWalker()
    env.reset(seed=0)
    start_angles = env.joint_state[0].copy()
    small = np.full(8, 0.05, dtype=np.float32)
    _, _, _, _, info = env.step(small)
    errors, targets = info["pd_errors"], info["joint_targets"]
    assert errors.shape == (C.PD_TICKS, C.NUM_JOINTS)
    np.testing.assert_allclose(errors[0], targets - start_angles)
    _, _, _, _, info = env.step(small)
    # Later ticks see the angles the previous tick left; a held target's error shrinks.
    assert np.abs(info["pd_errors"][-1]).mean() < np.abs(errors[0]).mean()


def _rollout(seed: int, steps: int = 120) -> tuple[np.ndarray, np.ndarray]:
    env = QuadrupedWalker()
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)  # the same actions for every seed
    observations = [obs]
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-0.3, 0.3, 8))
        observations.append(obs)
        if terminated or truncated:
            break
    return env.terrain.surface.copy(), np.array(observations)


@pytest.mark.smoke
def test_same_seed_same_terrain_and_trajectory():
    surface_a, trajectory_a = _rollout(seed=7)
    surface_b, trajectory_b = _rollout(seed=7)
    np.testing.assert_array_equal(surface_a, surface_b)
    np.testing.assert_array_equal(trajectory_a, trajectory_b)


def test_different_seeds_different_terrains():
    surfaces = [_rollout(seed, steps=1)[0] for seed in range(3)]
    for i in range(3):
        for j in range(i + 1, 3):
            assert surfaces[i].shape != surfaces[j].shape or not np.allclose(surfaces[i], surfaces[j])


def test_reset_rebuilds_a_fresh_space():
    env = QuadrupedWalker()
    env.reset(seed=0)
    first_space = env._space
    env.reset(seed=0)
    assert env._space is not first_space


def test_reset_options_are_validated():
    env = QuadrupedWalker()
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"terain": "flat"})
    with pytest.raises(ValueError, match="terrain"):
        env.reset(seed=0, options={"terrain": "icy"})
    with pytest.raises(ValueError, match="obstacle kinds"):
        env.reset(seed=0, options={"obstacles": ["wall"]})
    with pytest.raises(ValueError, match="obstacles must be a list"):
        env.reset(seed=0, options={"obstacles": "pit"})  # not read character by character
    with pytest.raises(ValueError, match="hold_body must be True or False"):
        env.reset(seed=0, options={"hold_body": "no"})  # a non-empty string is not True


@pytest.mark.parametrize("copy_env", [lambda env: pickle.loads(pickle.dumps(env)), copy.deepcopy])
def test_a_copy_made_mid_episode_continues_bit_for_bit(copy_env):
    env = QuadrupedWalker()
    env.reset(seed=3)
    gait, rng = SinusoidalGait(), np.random.default_rng(0)
    action = np.empty(8, dtype=np.float32)  # one array, refilled: the env keeps its own
    for step in range(60):  # walking: Chipmunk holds contact impulses from step to step
        action[:] = gait.action(step) + rng.normal(0, 0.02, 8)
        *_, info = env.step(action)
    assert env.foot_contacts.any() and not info["fallen"]
    copied = copy_env(env)
    for step in range(60, 100):
        action = gait.action(step) + rng.normal(0, 0.02, 8).astype(np.float32)
        ours, theirs = env.step(action), copied.step(action)
        np.testing.assert_array_equal(ours[0], theirs[0])
        assert ours[1:4] == theirs[1:4]  # reward, terminated, truncated
    assert env._episode_return == copied._episode_return and env._steps == copied._steps == 100
    # Both draw the same next episode.
    np.testing.assert_array_equal(env.reset()[0], copied.reset()[0])
    np.testing.assert_array_equal(env.terrain.surface, copied.terrain.surface)


def test_an_env_changed_outside_step_refuses_a_copy_and_a_fresh_one_copies():
    env = QuadrupedWalker()
    pickle.loads(pickle.dumps(env)).reset(seed=1)  # before its first reset
    env.reset(seed=3)
    env.step(np.zeros(8))
    env.body.velocity = (5.0, 0.0)  # not something a replay of the actions can rebuild
    with pytest.raises(TypeError, match="cannot be copied mid-episode: its robot was moved outside step"):
        copy.deepcopy(env)
    env.reset(seed=3)
    np.testing.assert_array_equal(copy.deepcopy(env).step(np.zeros(8))[0], env.step(np.zeros(8))[0])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"reward": "drs"}, "reward must be one of"),
        ({"penalty": "dynamic"}, "penalty must be one of"),
        ({"lidar": "newest"}, "lidar must be one of"),
        ({"velocity_dims": "y"}, "velocity_dims must be one of"),
        ({"terrain": "icy"}, "terrain must be one of"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_parameters_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        QuadrupedWalker(**kwargs)


def test_info_carries_every_reward_term_and_they_sum_to_the_reward():
    env = QuadrupedWalker(reward_scale=5.0)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(8, dtype=np.float32))
    for key in ("success", "fallen", "distance", "x_velocity", "y_velocity", "foot_contacts", "reward_terms"):
        assert key in info
    assert set(info["reward_terms"]) == {"velocity", "torque", "joint_acceleration", "fall"}
    assert reward == pytest.approx(5.0 * sum(info["reward_terms"].values()))
    assert info["foot_contacts"].shape == (4,)


def test_foot_contacts_in_observation_match_info():
    env = QuadrupedWalker()
    env.reset(seed=0)
    for _ in range(10):
        obs, _, _, _, info = env.step(np.zeros(8, dtype=np.float32))
    assert info["foot_contacts"].all()  # standing on the start pad
    np.testing.assert_array_equal(obs[OBS_FOOT_CONTACTS], info["foot_contacts"].astype(np.float32))


def test_a_fall_terminates_with_the_fall_penalty():
    env = QuadrupedWalker(fall_penalty=-300.0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(500):
        _, reward, terminated, _, info = env.step(rng.uniform(-1, 1, 8))
        if terminated:
            break
    assert terminated and info["fallen"] and not info["success"]
    assert reward == -300.0
    assert info["reward_terms"]["fall"] == -300.0


def test_time_limit_truncates():
    env = QuadrupedWalker(max_episode_steps=5)
    env.reset(seed=0, options={"hold_body": True})
    flags = [env.step(np.zeros(8, dtype=np.float32))[2:4] for _ in range(5)]
    assert flags[-1] == (False, True)
    assert all(f == (False, False) for f in flags[:-1])


def test_default_time_limit_lets_a_2_m_per_s_walker_finish():
    course = C.FINISH_X - C.TERRAIN_STEP * C.TERRAIN_STARTPAD / 2
    assert course / 2.0 < C.MAX_EPISODE_STEPS / C.POLICY_HZ


def test_open_loop_trot_walks_20_m_on_flat_terrain():
    env = QuadrupedWalker()
    env.reset(seed=0, options={"terrain": "flat", "obstacles": []})
    gait = SinusoidalGait()
    for step in range(750):  # 30 s
        _, _, _, truncated, info = env.step(gait.action(step))
        assert not info["fallen"], f"fell at step {step}, {info['distance']:.1f} m"
        assert not truncated
    assert info["distance"] >= 20.0


def test_open_loop_trot_survives_small_action_noise():
    """Locomotion is not a knife-edge of one exact trajectory."""
    env = QuadrupedWalker()
    gait, rng = SinusoidalGait(), np.random.default_rng(5)
    env.reset(seed=0, options={"terrain": "flat", "obstacles": []})
    for step in range(750):
        _, _, _, _, info = env.step(gait.action(step) + rng.normal(0.0, 0.02, 8))
        assert not info["fallen"]
    assert info["distance"] >= 20.0


def test_success_needs_the_finish_no_fall_and_the_threshold():
    """The trot covers the flat course without obstacles; with a threshold it cannot
    reach, the same run is not a success."""
    outcomes = {}
    for threshold in (-1e9, 1e9):
        env = QuadrupedWalker(reward="baseline", success_threshold=threshold, max_episode_steps=3000)
        env.reset(seed=0, options={"terrain": "flat", "obstacles": []})
        gait = SinusoidalGait()
        for step in range(3000):
            _, _, terminated, truncated, info = env.step(gait.action(step))
            if terminated or truncated:
                break
        outcomes[threshold] = info
    assert outcomes[-1e9]["finished"] and not outcomes[-1e9]["fallen"]
    assert outcomes[-1e9]["success"]
    assert outcomes[1e9]["finished"] and not outcomes[1e9]["success"]


@pytest.mark.parametrize(
    "action",
    [
        np.full(8, np.nan),
        np.array([0.0] * 7 + [np.inf]),
        np.zeros(7),
        np.zeros((2, 8)),
        0.5,
        None,
        np.full(8, 0.1 + 0.2j),  # numpy would cast it to real with only a warning
    ],
)
def test_a_non_finite_or_misshaped_action_is_a_python_error_not_an_abort(action):
    env = QuadrupedWalker()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be 8 finite numbers"):
        env.step(action)
    env.step(np.zeros(8))  # the env is still usable


def test_the_env_config_is_the_one_place_of_the_env_defaults():
    from envs.config import EnvConfig
    from envs.rewards import RewardConfig

    assert QuadrupedWalker().config == EnvConfig()
    assert EnvConfig().reward_config == RewardConfig()  # the reward's defaults are the env's
    made = gym.make("QuadrupedWalker-v0", penalty="static", lidar="old").unwrapped
    assert made.config == EnvConfig(penalty="static", lidar="old") and made.reward_config.penalty == "static"
    with pytest.raises(TypeError, match="hold_body"):
        QuadrupedWalker(hold_body=True)  # a reset option, not a parameter


def test_an_episode_schedule_cycles_every_terrain_with_every_seed_whatever_seed_is_passed():
    scheduled = QuadrupedWalker(episode_seeds=[5000, 5001], episode_terrains=["rough", "flat"])
    plain = QuadrupedWalker()
    worlds = []
    for _ in range(5):
        scheduled.reset(seed=123)  # RLlib seeds the first reset: the schedule wins
        worlds.append((scheduled.terrain.kind, scheduled.terrain.surface.copy()))
    expected = [(5000, "rough"), (5001, "rough"), (5000, "flat"), (5001, "flat"), (5000, "rough")]
    for (kind, surface), (seed, terrain) in zip(worlds, expected):
        plain.reset(seed=seed, options={"terrain": terrain})  # the protocol's way to the same world
        assert kind == terrain
        np.testing.assert_array_equal(surface, plain.terrain.surface)
    _, _, _, _, info = scheduled.step(np.zeros(8, np.float32))
    assert info["terrain"] == "rough"
