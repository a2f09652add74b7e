"""QuadrupedWalker-v0: the 2-D quadruped of the thesis (chapter 3) on pymunk.

A descendant of Gymnasium's BipedalWalker: a vertical slice of the world, a 93 m terrain
with 4 obstacles, an 8-joint robot whose policy sets joint position targets at 25 Hz that
a PD controller tracks at 100 Hz, and a 44-D observation normalised to [-1, 1].

Joint angles (figure 3.5): the hip angle alpha is the upper leg's angle to the body,
positive when the foot swings forward (+x); the knee angle beta is the bend between the
upper and lower leg, positive when the lower leg folds backward. Both are 0 with the leg
straight down.
"""

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pymunk
import pymunk.batch
from gymnasium import spaces
from pymunk._chipmunk_cffi import lib as chipmunk

from envs import constants as C
from envs.rewards import RewardConfig, StepMeasurements, reward_terms, robot_shaping, term_names
from envs.terrain import TERRAIN_KINDS, Terrain, cast_rays, generate_terrain

# Joint tables, joint index = 2 * leg + (0 hip, 1 knee). Bodies: 0 body, 1 + 2 * leg upper
# leg, 2 + 2 * leg lower leg. JOINT_MATRIX @ body angles = joint angles: a hip is upper leg
# minus body, a knee (beta, positive when folded) is upper leg minus lower leg.
JOINT_MATRIX = np.zeros((C.NUM_JOINTS, 1 + C.NUM_JOINTS))
for _leg in range(C.NUM_LEGS):
    _upper, _lower = 1 + 2 * _leg, 2 + 2 * _leg
    JOINT_MATRIX[2 * _leg, [_upper, 0]] = (1.0, -1.0)
    JOINT_MATRIX[2 * _leg + 1, [_upper, _lower]] = (1.0, -1.0)
JOINT_MATRIX_T = np.ascontiguousarray(JOINT_MATRIX.T)  # (angles, velocities) @ this: per joint
# Sign of a joint angle in pymunk's (child - parent) convention: +1 hip, -1 knee.
JOINT_SIGN = np.array([1.0, -1.0] * C.NUM_LEGS)
JOINT_LOW = np.array([C.HIP_RANGE[0], C.KNEE_RANGE[0]] * C.NUM_LEGS)
JOINT_HIGH = np.array([C.HIP_RANGE[1], C.KNEE_RANGE[1]] * C.NUM_LEGS)
JOINT_SPAN = JOINT_HIGH - JOINT_LOW
JOINT_HALF_SPAN = 0.5 * JOINT_SPAN
JOINT_SPEED_LIMIT = np.array([C.HIP_SPEED_LIMIT, C.KNEE_SPEED_LIMIT] * C.NUM_LEGS)
KP = np.array([C.KP_HIP, C.KP_KNEE] * C.NUM_LEGS)
KD = np.array([C.KD_HIP, C.KD_KNEE] * C.NUM_LEGS)
PHYSICS_DT = C.PD_DT / C.PHYSICS_SUBSTEPS
# A joint motor drives towards the speed limit in the torque's direction. pymunk's motor
# rate is minus the (child - parent) angular velocity it drives to. Indexed [torque >= 0].
MOTOR_RATE = {
    positive: (-JOINT_SIGN * (1.0 if positive else -1.0) * JOINT_SPEED_LIMIT).tolist()
    for positive in (False, True)
}

# Observation layout (section 3.2).
OBS_BODY_ANGLE, OBS_BODY_ANGULAR_VELOCITY = 0, 1
OBS_BODY_VELOCITY = slice(2, 4)
OBS_JOINT_ANGLES = slice(4, 12)
OBS_JOINT_VELOCITIES = slice(12, 20)
OBS_FOOT_CONTACTS = slice(20, 24)
OBS_LIDAR = slice(24, 44)
OBS_SIZE = 44

COLLISION_GROUND, COLLISION_BODY, COLLISION_UPPER_LEG, COLLISION_FOOT = 1, 2, 3, 10  # feet: 10 + leg
ROBOT_GROUP = 1  # shapes in one group never collide: no self-collision
NUM_LINKS = 1 + C.NUM_JOINTS
# One batch read per PD tick gets every link's angle and angular velocity: reading the 18
# values one property at a time cost twice as much. pymunk lists the dynamic bodies in the
# order they were added (body, then upper and lower leg of legs 0..3), the static body last.
LINK_FIELDS = pymunk.batch.BodyFields.ANGLE | pymunk.batch.BodyFields.ANGULAR_VELOCITY
assert pymunk.batch.get_body_layout(LINK_FIELDS).float_stride == 2
# The PD ticks call Chipmunk (pymunk's C library) directly on the objects' handles, 8
# writes and 2 steps per tick: a pymunk property adds a Python call to each write, and
# Space.step ~1.5 us to each ~16 us step for deferred add/remove and post-step callbacks
# that this env does not use. pymunk is pinned in pyproject.toml.
SET_RATE = chipmunk.cpSimpleMotorSetRate
SET_MAX_FORCE = chipmunk.cpConstraintSetMaxForce
SET_ANGULAR_VELOCITY = chipmunk.cpBodySetAngularVelocity
STEP_SPACE = chipmunk.cpSpaceStep
SET_FRICTION = pymunk.Shape.friction.fset
SET_COLLISION_TYPE = pymunk.Shape.collision_type.fset
# Ground shapes exist at least this far ahead of the body (m): past the reach of the legs
# and LIDAR, and more than one step of travel.
GROUND_LOOKAHEAD = 12.0


def px(x: float, y: float = 0.0) -> tuple[float, float]:
    return (x * C.SCALE, y * C.SCALE)


BODY_HALF_LENGTH, BODY_HALF_HEIGHT = px(C.BODY_LENGTH_PX / 2, C.BODY_HEIGHT_PX / 2)
# Body outline in its own frame (origin at the centre of its bounding box).
_cut_x, _cut_y = C.BODY_CUTOUT_PX
_hl, _hh = C.BODY_LENGTH_PX / 2, C.BODY_HEIGHT_PX / 2
BODY_POLY = [px(-_hl, -_hh), px(_hl, -_hh), px(_hl, _hh - _cut_y), px(_hl - _cut_x, _hh), px(-_hl, _hh)]
HIP_ANCHORS = [px(C.HIP_X_PX[leg // 2] - _hl, -_hh) for leg in range(C.NUM_LEGS)]
UPPER_SIZE, LOWER_SIZE = px(*C.UPPER_LEG_PX), px(*C.LOWER_LEG_PX)
LEG_LENGTH = UPPER_SIZE[1] + LOWER_SIZE[1]
LIDAR_ORIGINS_LOCAL = np.repeat(  # one row per ray: 10 front, then 10 rear
    [px(x - _hl, y - _hh) for x, y in (C.LIDAR_MOUNTS_PX[side] for side in ("front", "rear"))],
    C.LIDAR_RAYS_PER_SENSOR,
    axis=0,
)


def action_to_targets(action: np.ndarray) -> np.ndarray:
    """Actions in [-1, 1] map linearly onto each joint's range (rad)."""
    return JOINT_LOW + (np.minimum(np.maximum(action, -1.0), 1.0) + 1.0) * JOINT_HALF_SPAN


def targets_to_action(targets: np.ndarray) -> np.ndarray:
    """The inverse of action_to_targets: joint targets (rad) to actions in [-1, 1]."""
    return np.clip(2.0 * (np.asarray(targets) - JOINT_LOW) / JOINT_SPAN - 1.0, -1.0, 1.0)


def lidar_angles(preset: str) -> np.ndarray:
    """The 20 ray angles (rad, body frame): 10 front then 10 rear, see constants."""
    if preset not in C.LIDAR_PRESETS:
        raise ValueError(f"lidar must be one of {tuple(C.LIDAR_PRESETS)}, got {preset!r}")
    ranges = C.LIDAR_PRESETS[preset]
    return np.concatenate(
        [np.linspace(*ranges[side], C.LIDAR_RAYS_PER_SENSOR) * C.DEG for side in ("front", "rear")]
    )


class QuadrupedWalker(gym.Env):
    """See the module docstring and docs/fidelity.md. Parameters select the experiment:

    reward: "baseline" (eq. 4.1) or "velocity" (eq. 4.5); target_velocity: v_x* in m/s;
    velocity_dims: "xy" tracks [v_x, v_y] against [v_x*, 0] (experiments 1-4), "x" tracks
    v_x alone (5-6); penalty: "static" or "drs" (algorithm 5); drs_coefficients: "text"
    (contact gets the smaller coefficient) or "table" (table B.1 as printed);
    joint_acceleration_unit: q-double-dot of eq. 4.5 as the change of joint velocity per
    policy step ("per_step", docs/fidelity.md) or in rad/s^2 ("per_second"); lidar: "old"
    or "new" (section 4.3.4); terrain: "rough" or "flat"; reward_scale multiplies the reward.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": C.POLICY_HZ}

    def __init__(
        self,
        render_mode: str | None = None,
        reward: str = "velocity",
        target_velocity: float = C.TARGET_VELOCITY,
        velocity_dims: str = "x",
        penalty: str = "drs",
        drs_coefficients: str = "text",
        joint_acceleration_unit: str = "per_step",
        lidar: str = "new",
        terrain: str = "rough",
        fall_penalty: float = C.FALL_PENALTY,
        reward_scale: float = 1.0,
        success_threshold: float = C.SUCCESS_THRESHOLD,
        max_episode_steps: int = C.MAX_EPISODE_STEPS,
    ) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if terrain not in TERRAIN_KINDS:
            raise ValueError(f"terrain must be one of {TERRAIN_KINDS}, got {terrain!r}")
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be positive, got {max_episode_steps}")
        for name, value in (
            ("target_velocity", target_velocity),
            ("fall_penalty", fall_penalty),
            ("reward_scale", reward_scale),
            ("success_threshold", success_threshold),
        ):
            if isinstance(value, bool) or not math.isfinite(float(value)):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        self.render_mode = render_mode
        self.reward_config = RewardConfig(
            kind=reward,
            target_velocity=float(target_velocity),
            velocity_dims=velocity_dims,
            penalty=penalty,
            drs_coefficients=drs_coefficients,
            acceleration_unit=joint_acceleration_unit,
            fall_penalty=float(fall_penalty),
            scale=float(reward_scale),
        )
        self.lidar = lidar
        self.lidar_angles = lidar_angles(lidar)
        # Body-frame direction (sin a, -cos a): a = 0 looks along the body's downward normal.
        self._lidar_directions_local = np.stack(
            [np.sin(self.lidar_angles), -np.cos(self.lidar_angles)], axis=1
        )
        self.terrain_kind = terrain
        self.success_threshold = float(success_threshold)
        self.max_episode_steps = int(max_episode_steps)
        self.reward_term_names = term_names(self.reward_config)

        self.action_space = spaces.Box(-1.0, 1.0, shape=(C.NUM_JOINTS,), dtype=np.float32)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(OBS_SIZE,), dtype=np.float32)
        self.terrain: Terrain | None = None
        self._link_buffer = pymunk.batch.Buffer()  # reused by every PD tick's batch read
        self._renderer = None

    # --- World construction ------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Rebuild the world. options: terrain ("rough"/"flat"), obstacles (list of up to
        4 of "pit", "stump", "none", "random"), hold_body (pin the body in the air)."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"terrain", "obstacles", "hold_body"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        terrain_kind = options.get("terrain", self.terrain_kind)
        obstacles, hold = options.get("obstacles"), options.get("hold_body", False)
        if obstacles is not None and not isinstance(obstacles, (list, tuple)):
            raise ValueError(f"obstacles must be a list of obstacle kinds, got {obstacles!r}")
        if not isinstance(hold, (bool, np.bool_)):
            raise ValueError(f"hold_body must be True or False, got {hold!r}")
        self.terrain = generate_terrain(self.np_random, terrain_kind, obstacles)

        # A fresh space every episode: pymunk caches contact impulses between steps.
        self._space = pymunk.Space()
        self._space.gravity = (0.0, C.GRAVITY)
        self._pending_polygons = self.terrain.solid_polygons()[::-1]  # next one last
        self._build_ground_until(self.start_x + GROUND_LOOKAHEAD)
        hold = bool(hold)
        start_y = self.terrain.ground_height(self.start_x) + LEG_LENGTH + BODY_HALF_HEIGHT + 0.02
        if hold:
            start_y += LEG_LENGTH  # high enough for the legs to swing freely
        self._build_robot(self.start_x, start_y, hold=hold)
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
        self._episode_return = 0.0
        self._torque_positive = [None] * C.NUM_JOINTS  # every motor's rate gets set
        self._q, self._qd = self._read_joints()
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

    def _build_robot(self, x: float, y: float, hold: bool) -> None:
        body_type = pymunk.Body.KINEMATIC if hold else pymunk.Body.DYNAMIC
        body = pymunk.Body(body_type=body_type)
        body.position = (x, y)
        hull = pymunk.Poly(body, BODY_POLY)
        hull.density = C.BODY_DENSITY
        hull.collision_type = COLLISION_BODY
        hull.filter = pymunk.ShapeFilter(group=ROBOT_GROUP)
        self._space.add(body, hull)
        self._body, self._hull = body, hull
        bodies = [body]
        self._leg_shapes: list[tuple[pymunk.Shape, pymunk.Shape]] = []
        self._motors: list[pymunk.SimpleMotor] = []  # joint order
        for leg, (hx, hy) in enumerate(HIP_ANCHORS):
            hip = (x + hx, y + hy)
            upper, upper_shape = self._leg_segment(hip, UPPER_SIZE, COLLISION_UPPER_LEG)
            knee = (hip[0], hip[1] - UPPER_SIZE[1])
            lower, lower_shape = self._leg_segment(knee, LOWER_SIZE, COLLISION_FOOT + leg)
            bodies += [upper, lower]
            self._leg_shapes.append((upper_shape, lower_shape))
            hip_motor = pymunk.SimpleMotor(body, upper, 0.0)
            knee_motor = pymunk.SimpleMotor(upper, lower, 0.0)
            for motor in (hip_motor, knee_motor):
                motor.max_force = 0.0
            self._motors += [hip_motor, knee_motor]
            self._space.add(
                pymunk.PivotJoint(body, upper, hip),
                pymunk.RotaryLimitJoint(body, upper, *C.HIP_RANGE),
                pymunk.PivotJoint(upper, lower, knee),
                # pymunk limits lower - upper = -beta.
                pymunk.RotaryLimitJoint(upper, lower, -C.KNEE_RANGE[1], -C.KNEE_RANGE[0]),
                hip_motor,
                knee_motor,
            )
        self._links = bodies
        self._bind_chipmunk_handles()

    def _bind_chipmunk_handles(self) -> None:
        """Chipmunk's cpBody and cpConstraint pointers, for the PD ticks' direct calls."""
        self._link_handles = [link._body for link in self._links]
        self._motor_handles = [motor._constraint for motor in self._motors]

    # --- Pickling: the pointers and the read buffer are rebuilt, the world is pickled -----
    UNPICKLABLE = ("_link_buffer", "_link_handles", "_motor_handles", "_renderer")

    def __getstate__(self) -> dict[str, Any]:
        return {key: value for key, value in self.__dict__.items() if key not in self.UNPICKLABLE}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._link_buffer, self._renderer = pymunk.batch.Buffer(), None
        if "_links" in state:  # reset() has built a robot
            self._bind_chipmunk_handles()

    def _leg_segment(
        self, top: tuple[float, float], size: tuple[float, float], collision_type: int
    ) -> tuple[pymunk.Body, pymunk.Shape]:
        width, length = size
        segment = pymunk.Body()
        segment.position = (top[0], top[1] - length / 2)
        shape = pymunk.Poly.create_box(segment, (width, length))
        shape.density = C.LEG_DENSITY
        shape.friction = C.FRICTION
        shape.collision_type = collision_type
        shape.filter = pymunk.ShapeFilter(group=ROBOT_GROUP)
        self._space.add(segment, shape)
        return segment, shape

    # --- Contact detector --------------------------------------------------------------
    # A replaced space (after reset, or an unpickled copy's) that is freed late still calls
    # its separate callbacks: only the current space's events count.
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

    # --- Control -----------------------------------------------------------------------
    def _read_joints(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles and velocities, with algorithm 2's velocity clip applied."""
        buffer = self._link_buffer
        buffer.clear()
        pymunk.batch.get_space_bodies(self._space, LINK_FIELDS, buffer)
        links = np.frombuffer(buffer.float_buf(), dtype=np.float64, count=2 * NUM_LINKS)
        q, qd = links.reshape(NUM_LINKS, 2).T @ JOINT_MATRIX_T
        if (np.abs(qd) > JOINT_SPEED_LIMIT).any():
            qd = self._clip_joint_velocities(qd, float(links[1]))
        return q, qd

    def _apply_torques(self, torque: np.ndarray) -> None:
        """Algorithm 2 with pymunk's solver: each joint motor drives its joint towards the
        velocity limit in the torque's direction with at most |torque|, so the joint gets
        the torque unless that would push it past the limit, which the motor then holds."""
        directions = self._torque_positive
        for joint, (motor, value) in enumerate(zip(self._motor_handles, torque.tolist())):
            positive = value >= 0.0
            if positive is not directions[joint]:
                SET_RATE(motor, MOTOR_RATE[positive][joint])
                directions[joint] = positive
            SET_MAX_FORCE(motor, abs(value))

    def _clip_joint_velocities(self, qd: np.ndarray, body_angular_velocity: float) -> np.ndarray:
        """The clip of algorithm 2 on the simulated joints, after each PD tick: a joint
        faster than its limit (pushed by a collision, or by the joint it hangs from) is
        set back to the limit by changing its child link's angular velocity."""
        clipped = np.minimum(np.maximum(qd, -JOINT_SPEED_LIMIT), JOINT_SPEED_LIMIT)
        upper_w = body_angular_velocity + clipped[0::2]  # hip: upper - body
        lower_w = upper_w - clipped[1::2]  # knee: upper - lower
        legs_clipped = (clipped != qd).reshape(C.NUM_LEGS, 2).any(axis=1).tolist()
        links = self._link_handles
        for leg, (upper, lower) in enumerate(zip(upper_w.tolist(), lower_w.tolist())):
            if legs_clipped[leg]:
                SET_ANGULAR_VELOCITY(links[1 + 2 * leg], upper)
                SET_ANGULAR_VELOCITY(links[2 + 2 * leg], lower)
        return clipped

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.terrain is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (C.NUM_JOINTS,) or not np.isfinite(action).all():
            # Chipmunk aborts the process on a NaN torque ("maxForce must be positive").
            raise ValueError(f"action must be {C.NUM_JOINTS} finite numbers, got {action!r}")
        targets = action_to_targets(action)
        previous_qd = self._qd
        q, qd = self._q, self._qd
        space = self._space._space  # Chipmunk's cpSpace pointer
        torques = np.empty((C.PD_TICKS, C.NUM_JOINTS))
        errors = np.empty((C.PD_TICKS, C.NUM_JOINTS))
        for tick in range(C.PD_TICKS):
            errors[tick] = error = targets - q
            torque = np.minimum(np.maximum(KP * error - KD * qd, -C.TORQUE_LIMIT), C.TORQUE_LIMIT)
            self._apply_torques(torque)
            for _ in range(C.PHYSICS_SUBSTEPS):
                STEP_SPACE(space, PHYSICS_DT)
            torques[tick] = torque
            q, qd = self._read_joints()
        self._q, self._qd = q, qd
        self._steps += 1

        x = self._body.position.x
        if x + GROUND_LOOKAHEAD > self._ground_built_until:
            self._build_ground_until(x + GROUND_LOOKAHEAD + C.TERRAIN_STEP)
        velocity = np.array(self._body.velocity)
        foot_contact = self.foot_contacts
        distance = x - self.start_x
        fallen = self._body_touched_ground or x < 0.0
        finished = x >= C.FINISH_X
        measurements = StepMeasurements(
            x=distance,
            body_angle=self._body.angle,
            velocity=velocity,
            joint_torque=np.add.reduce(np.abs(torques), axis=0) / C.PD_TICKS,  # mean over ticks
            joint_acceleration=(qd - previous_qd) * C.POLICY_HZ,
            foot_contact=foot_contact,
        )
        if fallen:
            terms = dict.fromkeys(self.reward_term_names, 0.0)
            terms["fall"] = self.reward_config.fall_penalty
        else:
            terms = reward_terms(self.reward_config, measurements, self._previous_shaping)
            terms["fall"] = 0.0
            self._previous_shaping = robot_shaping(measurements)
        unscaled = sum(terms.values())
        self._episode_return += unscaled
        terminated = fallen or finished
        truncated = not terminated and self._steps >= self.max_episode_steps
        info = {
            "success": bool(finished and not fallen and self._episode_return > self.success_threshold),
            "fallen": bool(fallen),
            "finished": bool(finished),
            "distance": float(distance),
            "x_velocity": float(velocity[0]),
            "foot_contacts": foot_contact,
            "reward_terms": terms,
            "joint_targets": targets,
            "joint_positions": q,
            "torques": torques,  # (PD_TICKS, 8): the 100 Hz torque commands of this step
            "pd_errors": errors,  # (PD_TICKS, 8): target - angle that each PD tick acted on
        }
        observation = self._observe(foot_contact, velocity)
        return observation, unscaled * self.reward_config.scale, terminated, truncated, info

    # --- Observation -------------------------------------------------------------------
    def lidar_rays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ray origins and unit directions (k, 2), world frame, and the distance (k,) to
        the first hit, or LIDAR_RANGE where nothing is hit."""
        cos, sin = math.cos(self._body.angle), math.sin(self._body.angle)
        rotation = np.array([[cos, sin], [-sin, cos]])  # row vectors: v @ rotation
        origins = LIDAR_ORIGINS_LOCAL @ rotation + self._body.position
        directions = self._lidar_directions_local @ rotation
        return origins, directions, cast_rays(self.terrain, origins, directions, C.LIDAR_RANGE)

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
        return self._hull

    @property
    def leg_shapes(self) -> list[tuple[pymunk.Shape, pymunk.Shape]]:
        """(upper, lower) leg shapes of legs 0..3."""
        return self._leg_shapes

    @property
    def masses(self) -> dict[str, float]:
        upper, lower = self._leg_shapes[0]
        return {
            "body": self._hull.mass,
            "upper_leg": upper.mass,
            "lower_leg": lower.mass,
            "total": self._hull.mass + sum(u.mass + lo.mass for u, lo in self._leg_shapes),
        }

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
