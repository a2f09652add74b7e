"""QuadrupedWalker-v0: the 2-D quadruped of the thesis (chapter 3) on pymunk.

A descendant of Gymnasium's BipedalWalker: a vertical slice of the world, a 93 m terrain
with 4 obstacles, an 8-joint robot whose policy sets joint position targets at 25 Hz that
a PD controller tracks at 100 Hz (envs/robot.py), and a 44-D observation normalised to
[-1, 1].

A step, in phases: the PD ticks (Robot.pd_control), the ground streamed ahead of the body,
the step's measurements, termination, the reward terms (envs/rewards.py, the fall among
them), the observation, and the diagnostics in `info`.
"""

import math
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces

from envs import constants as C
from envs.compiled import compiled_library
from envs.config import EnvConfig
from envs.rewards import StepMeasurements, reward_terms, robot_shaping, term_names
from envs.robot import (
    BODY_HALF_HEIGHT,
    COLLISION_BODY,
    COLLISION_FOOT,
    COLLISION_GROUND,
    JOINT_LOW,
    JOINT_SPAN,
    JOINT_SPEED_LIMIT,
    LEG_LENGTH,
    LIDAR_ORIGINS_LOCAL,
    Robot,
    action_to_targets,
)
from envs.terrain import Terrain, generate_terrain, terrain_lidar

# Observation layout (section 3.2).
OBS_BODY_ANGLE, OBS_BODY_ANGULAR_VELOCITY = 0, 1
OBS_BODY_VELOCITY = slice(2, 4)
OBS_JOINT_ANGLES = slice(4, 12)
OBS_JOINT_VELOCITIES = slice(12, 20)
OBS_FOOT_CONTACTS = slice(20, 24)
OBS_LIDAR = slice(24, 44)
OBS_SIZE = 44

# The attributes of an episode's world, which a copy rebuilds by replay (__getstate__).
WORLD = (
    "terrain",
    "_space",
    "_robot",
    "_lidar",
    "_body",
    "_pending_polygons",
    "_ground_built_until",
    "_foot_contact_count",
    "_body_touched_ground",
    "_steps",
    "_episode_return",
    "_q",
    "_qd",
    "_previous_shaping",
)

SET_FRICTION = pymunk.Shape.friction.fset
SET_COLLISION_TYPE = pymunk.Shape.collision_type.fset
# Ground shapes exist at least this far ahead of the body (m): past the reach of the legs
# and LIDAR, and more than one step of travel.
GROUND_LOOKAHEAD = 12.0


def lidar_angles(preset: str) -> np.ndarray:
    """The 20 ray angles (rad, body frame): 10 front then 10 rear, see constants."""
    if preset not in C.LIDAR_PRESETS:
        raise ValueError(f"lidar must be one of {tuple(C.LIDAR_PRESETS)}, got {preset!r}")
    ranges = C.LIDAR_PRESETS[preset]
    return np.concatenate(
        [np.linspace(*ranges[side], C.LIDAR_RAYS_PER_SENSOR) * C.DEG for side in ("front", "rear")]
    )


class EpisodeStart(NamedTuple):
    """What an episode's world is built from: np_random's state before the terrain is
    drawn, and the reset's options."""

    rng_state: dict[str, Any]
    terrain: str
    obstacles: tuple[str, ...] | None
    hold_body: bool


class QuadrupedWalker(gym.Env):
    """See the module docstring and docs/fidelity.md. The keyword parameters select the
    experiment; they are envs/config.py's EnvConfig fields (reward, target_velocity,
    velocity_dims, penalty, drs_coefficients, joint_acceleration_unit, lidar, terrain,
    fall_penalty, reward_scale, success_threshold, max_episode_steps), documented there."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": C.POLICY_HZ}

    def __init__(self, render_mode: str | None = None, **env_config: Any) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config = EnvConfig(**env_config)
        self.render_mode = render_mode
        self.reward_config = config.reward_config
        self.lidar = config.lidar
        self.lidar_angles = lidar_angles(config.lidar)
        # Body-frame direction (sin a, -cos a): a = 0 looks along the body's downward normal.
        self._lidar_directions_local = np.stack(
            [np.sin(self.lidar_angles), -np.cos(self.lidar_angles)], axis=1
        )
        self.terrain_kind = config.terrain
        self._resets = 0  # counts the resets of an episode schedule (config.episode_seeds)
        self.success_threshold = float(config.success_threshold)
        self.max_episode_steps = int(config.max_episode_steps)
        self.reward_term_names = term_names(self.reward_config)

        self.action_space = spaces.Box(-1.0, 1.0, shape=(C.NUM_JOINTS,), dtype=np.float32)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(OBS_SIZE,), dtype=np.float32)
        self.terrain: Terrain | None = None
        self._renderer = None

    # --- World construction ------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Rebuild the world. options: terrain ("rough"/"flat"), obstacles (list of up to
        4 of "pit", "stump", "none", "random"), hold_body (pin the body in the air).
        With an episode schedule (env_config episode_seeds) its seed and terrain are the
        schedule's next, and `seed` is ignored."""
        options = dict(options or {})
        if self.config.episode_seeds:
            seed, terrain = self._scheduled_episode()
            options.setdefault("terrain", terrain)
        super().reset(seed=seed)
        unknown = set(options) - {"terrain", "obstacles", "hold_body"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        terrain_kind = options.get("terrain", self.terrain_kind)
        obstacles, hold = options.get("obstacles"), options.get("hold_body", False)
        if obstacles is not None and not isinstance(obstacles, (list, tuple)):
            raise ValueError(f"obstacles must be a list of obstacle kinds, got {obstacles!r}")
        if not isinstance(hold, (bool, np.bool_)):
            raise ValueError(f"hold_body must be True or False, got {hold!r}")
        # Where a copy's replay starts (see __getstate__): the generator before the terrain.
        start = EpisodeStart(
            self.np_random.bit_generator.state,
            terrain_kind,
            None if obstacles is None else tuple(obstacles),
            bool(hold),
        )
        observation, info = self._build_world(start)
        self._episode_start = start
        return observation, info

    def _build_world(self, start: EpisodeStart) -> tuple[np.ndarray, dict[str, Any]]:
        """The episode's terrain (drawn from np_random), space and robot, at step 0."""
        self.terrain = generate_terrain(self.np_random, start.terrain, start.obstacles)

        # A fresh space every episode: pymunk caches contact impulses between steps.
        self._space = pymunk.Space()
        self._space.gravity = (0.0, C.GRAVITY)
        self._pending_polygons = self.terrain.solid_polygons()[::-1]  # next one last
        self._build_ground_until(self.start_x + GROUND_LOOKAHEAD)
        start_y = self.terrain.ground_height(self.start_x) + LEG_LENGTH + BODY_HALF_HEIGHT + 0.02
        if start.hold_body:
            start_y += LEG_LENGTH  # high enough for the legs to swing freely
        library = compiled_library(self.config.inner_loops)
        self._robot = Robot(self._space, self.start_x, start_y, hold=start.hold_body, library=library)
        self._lidar = terrain_lidar(library, self.terrain, LIDAR_ORIGINS_LOCAL, self._lidar_directions_local)
        self._body = self._robot.body
        self._foot_contact_count = [0] * C.NUM_LEGS
        self._body_touched_ground = False
        for leg in range(C.NUM_LEGS):
            self._space.on_collision(
                COLLISION_FOOT + leg,
                COLLISION_GROUND,
                begin=self._foot_begin,
                separate=self._foot_separate,
                data=leg,
            )
        self._space.on_collision(COLLISION_BODY, COLLISION_GROUND, begin=self._body_begin)

        self._steps = 0
        self._actions: list[np.ndarray] = []  # this episode's, for a copy's replay
        self._episode_return = 0.0
        self._q, self._qd = self._robot.read_joints()
        self._previous_shaping = 0.0
        foot_contact = self.foot_contacts
        return self._observe(foot_contact, np.array(self._body.velocity)), {
            "distance": 0.0,
            "foot_contacts": foot_contact,
        }

    @property
    def start_x(self) -> float:
        return C.START_X

    def _build_ground_until(self, x: float) -> None:
        """Add the terrain's collision shapes whose left edge is before x. The ground is
        built ahead of the robot as it goes (GROUND_LOOKAHEAD), not all at reset: creating
        the ~200 shapes dominated the cost of a reset. Shapes far ahead never touch the
        robot; when they are added changes only the order in which pymunk visits shapes,
        which is fixed for a given seed and actions."""
        polygons = self._pending_polygons
        shapes = []
        while polygons and polygons[-1][0][0] < x:
            shape = pymunk.Poly(self._space.static_body, polygons.pop())
            SET_FRICTION(shape, 1.0)  # pymunk multiplies frictions: 1.0 * the legs' 2.5
            SET_COLLISION_TYPE(shape, COLLISION_GROUND)
            shapes.append(shape)
        if shapes:
            self._space.add(*shapes)
        self._ground_built_until = x

    # --- Contact detector --------------------------------------------------------------
    # A space replaced by a reset that is freed late still calls its separate callbacks:
    # only the current space's events count.
    def _foot_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, leg: int) -> None:
        if space is self._space:
            self._foot_contact_count[leg] += 1

    def _foot_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, leg: int) -> None:
        if space is self._space:
            self._foot_contact_count[leg] -= 1

    def _body_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        if space is self._space:
            self._body_touched_ground = True

    @property
    def foot_contacts(self) -> np.ndarray:
        return np.array([count > 0 for count in self._foot_contact_count])

    # --- Copies (pickle, deepcopy): the episode replayed, bit for bit ------------------
    def __getstate__(self) -> dict[str, Any]:
        """Everything but the world (and the renderer): a pickled pymunk space loses
        Chipmunk's cached contact impulses and diverges at its next step, so a copy
        rebuilds the world from the episode's start and replays its actions instead."""
        state = {key: value for key, value in self.__dict__.items() if key not in WORLD}
        if self.terrain is not None:
            state["_copied_robot"] = self._robot.state()
        return {**state, "_renderer": None}

    def __setstate__(self, state: dict[str, Any]) -> None:
        copied_robot = state.pop("_copied_robot", None)
        self.__dict__.update(state)
        self.terrain = None
        if copied_robot is None:  # copied before its first reset
            return
        generator = self.np_random.bit_generator.state
        self.np_random.bit_generator.state = self._episode_start.rng_state
        self._build_world(self._episode_start)
        for action in state["_actions"]:
            self.step(action)
        self.np_random.bit_generator.state = generator
        if not np.array_equal(self._robot.state(), copied_robot):
            raise TypeError(
                "this QuadrupedWalker cannot be copied mid-episode: its robot was moved outside "
                "step(), so replaying the episode does not rebuild it; copy it after reset()"
            )

    # --- The step, in phases -----------------------------------------------------------
    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = self._checked_action(action)
        self._actions.append(action)
        targets = action_to_targets(action)
        previous_qd = self._qd
        self._q, self._qd, torques, errors = self._robot.pd_control(targets, self._q, self._qd)
        self._steps += 1
        x = self._body.position.x
        self._stream_ground(x)
        velocity = np.array(self._body.velocity)
        foot_contact = self.foot_contacts
        measurements = self._measure(x, velocity, foot_contact, torques, previous_qd)
        fallen, finished = self._check_termination(x)
        terms = self._compute_reward(measurements, fallen)
        unscaled = sum(terms.values())
        self._episode_return += unscaled
        terminated = fallen or finished
        truncated = not terminated and self._steps >= self.max_episode_steps
        info = {
            "success": bool(finished and not fallen and self._episode_return > self.success_threshold),
            "fallen": bool(fallen),
            "finished": bool(finished),
            "distance": float(measurements.x),
            "terrain": self.terrain.kind,
            "x_velocity": float(velocity[0]),
            "y_velocity": float(velocity[1]),  # vertical: eq. 4.5's v_y in experiments 1-4
            "foot_contacts": foot_contact,
            "reward_terms": terms,
            "joint_targets": targets,
            "joint_positions": self._q,
            "torques": torques,  # (PD_TICKS, 8): the 100 Hz torque commands of this step
            "pd_errors": errors,  # (PD_TICKS, 8): target - angle that each PD tick acted on
        }
        observation = self._observe(foot_contact, velocity)
        return observation, unscaled * self.reward_config.scale, terminated, truncated, info

    def _scheduled_episode(self) -> tuple[int, str]:
        """The schedule's next (seed, terrain): every terrain with every seed, in turn."""
        seeds, terrains = self.config.episode_seeds, self.config.episode_terrains or (self.terrain_kind,)
        index, self._resets = self._resets, self._resets + 1
        return seeds[index % len(seeds)], terrains[(index // len(seeds)) % len(terrains)]

    def _checked_action(self, action: np.ndarray) -> np.ndarray:
        """The action as a float64 array of its own (the caller may reuse theirs)."""
        if self.terrain is None:
            raise RuntimeError("call reset() before step()")
        if np.iscomplexobj(action):  # numpy would drop the imaginary part with a warning
            raise ValueError(f"action must be {C.NUM_JOINTS} finite numbers, got {action!r} (complex)")
        action = np.array(action, dtype=np.float64)
        if action.shape != (C.NUM_JOINTS,) or not np.isfinite(action).all():
            # Chipmunk aborts the process on a NaN torque ("maxForce must be positive").
            raise ValueError(f"action must be {C.NUM_JOINTS} finite numbers, got {action!r}")
        return action

    def _stream_ground(self, x: float) -> None:
        if x + GROUND_LOOKAHEAD > self._ground_built_until:
            self._build_ground_until(x + GROUND_LOOKAHEAD + C.TERRAIN_STEP)

    def _measure(
        self,
        x: float,
        velocity: np.ndarray,
        foot_contact: np.ndarray,
        torques: np.ndarray,
        previous_qd: np.ndarray,
    ) -> StepMeasurements:
        return StepMeasurements(
            x=x - self.start_x,
            body_angle=self._body.angle,
            velocity=velocity,
            joint_torque=np.add.reduce(np.abs(torques), axis=0) / C.PD_TICKS,  # mean over ticks
            joint_acceleration=(self._qd - previous_qd) * C.POLICY_HZ,
            foot_contact=foot_contact,
        )

    def _check_termination(self, x: float) -> tuple[bool, bool]:
        """(fallen, finished): the body touched the ground or left the world to the left;
        the body passed the finish line."""
        return self._body_touched_ground or x < 0.0, x >= C.FINISH_X

    def _compute_reward(self, measurements: StepMeasurements, fallen: bool) -> dict[str, float]:
        terms = reward_terms(self.reward_config, measurements, self._previous_shaping, fallen)
        if not fallen:
            self._previous_shaping = robot_shaping(measurements)
        return terms

    # --- Observation -------------------------------------------------------------------
    def lidar_rays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ray origins and unit directions (k, 2), world frame, and the distance (k,) to
        the first hit, or LIDAR_RANGE where nothing is hit."""
        return self._lidar(self._body.angle, self._body.position, C.LIDAR_RANGE)

    def _observe(self, foot_contact: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        lidar = self.lidar_rays()[2] / C.LIDAR_RANGE
        angle = (self._body.angle + math.pi) % (2 * math.pi) - math.pi
        obs = np.empty(OBS_SIZE)
        obs[OBS_BODY_ANGLE] = angle / math.pi
        obs[OBS_BODY_ANGULAR_VELOCITY] = self._body.angular_velocity / C.ANGULAR_VELOCITY_SCALE
        obs[OBS_BODY_VELOCITY] = velocity / C.LINEAR_VELOCITY_SCALE
        obs[OBS_JOINT_ANGLES] = 2.0 * (self._q - JOINT_LOW) / JOINT_SPAN - 1.0
        obs[OBS_JOINT_VELOCITIES] = self._qd / JOINT_SPEED_LIMIT
        obs[OBS_FOOT_CONTACTS] = foot_contact
        obs[OBS_LIDAR] = lidar
        return np.minimum(np.maximum(obs, -1.0), 1.0).astype(np.float32)

    # --- Introspection for tests, analysis and rendering ------------------------------
    @property
    def body(self) -> pymunk.Body:
        return self._body

    @property
    def hull_shape(self) -> pymunk.Poly:
        return self._robot.hull

    @property
    def leg_shapes(self) -> list[tuple[pymunk.Shape, pymunk.Shape]]:
        """(upper, lower) leg shapes of legs 0..3."""
        return self._robot.leg_shapes

    @property
    def masses(self) -> dict[str, float]:
        return self._robot.masses

    @property
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (rad) and velocities (rad/s) after the last step."""
        return self._q.copy(), self._qd.copy()

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode='rgb_array'")
            return None
        if self._renderer is None:
            from envs.rendering import Renderer

            self._renderer = Renderer()
        return self._renderer.draw(self)

    def close(self) -> None:
        self._renderer = None
