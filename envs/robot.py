"""The robot of chapter 3 in a pymunk space: its links and joints, the joint reads, and the
100 Hz PD control of algorithm 2. Every direct Chipmunk call of the env is here.

A policy step's PD ticks run as one call into C (envs/pd_loop.c, built and loaded by
envs/compiled.py) where it can be built, else as the Python loop below (env_config
`inner_loops`): the same operations on the same doubles in the same order, so both give the
same trajectories bit for bit. The C loop calls Chipmunk through the function pointers of
pymunk's own cffi library, on the same cpSpace, cpBody and cpConstraint handles.

Joint angles (figure 3.5): the hip angle alpha is the upper leg's angle to the body,
positive when the foot swings forward (+x); the knee angle beta is the bend between the
upper and lower leg, positive when the lower leg folds backward. Both are 0 with the leg
straight down.
"""

import functools

import numpy as np
import pymunk
import pymunk.batch
from pymunk._chipmunk_cffi import ffi as chipmunk_ffi
from pymunk._chipmunk_cffi import lib as chipmunk

from envs import constants as C
from envs.compiled import CompiledLibrary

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

COLLISION_GROUND, COLLISION_BODY, COLLISION_UPPER_LEG, COLLISION_FOOT = 1, 2, 3, 10  # feet: 10 + leg
ROBOT_GROUP = 1  # shapes in one group never collide: no self-collision
NUM_LINKS = 1 + C.NUM_JOINTS
# In the Python loop, one batch read per PD tick gets every link's angle and angular
# velocity: reading the 18 values one property at a time cost twice as much. pymunk lists
# the dynamic bodies in the order they were added (body, then upper and lower leg of legs
# 0..3), the static body last.
LINK_FIELDS = pymunk.batch.BodyFields.ANGLE | pymunk.batch.BodyFields.ANGULAR_VELOCITY
assert pymunk.batch.get_body_layout(LINK_FIELDS).float_stride == 2
# Both loops call Chipmunk (pymunk's C library) directly on the objects' handles, 8
# writes and 2 steps per tick: a pymunk property adds a Python call to each write, and
# Space.step ~1.5 us to each ~16 us step for deferred add/remove and post-step callbacks
# that this env does not use. pymunk is pinned in pyproject.toml.
SET_RATE = chipmunk.cpSimpleMotorSetRate
SET_MAX_FORCE = chipmunk.cpConstraintSetMaxForce
SET_ANGULAR_VELOCITY = chipmunk.cpBodySetAngularVelocity
STEP_SPACE = chipmunk.cpSpaceStep
# The compiled loop's Chipmunk functions, by the field of envs/compiled.h's drs_chipmunk
# that holds each: the Python loop's calls, and each link's angle and angular velocity
# read one at a time where the Python loop reads them in one batch.
COMPILED_LOOP_FUNCTIONS = {
    "space_step": "cpSpaceStep",
    "motor_set_rate": "cpSimpleMotorSetRate",
    "constraint_set_max_force": "cpConstraintSetMaxForce",
    "body_get_angle": "cpBodyGetAngle",
    "body_get_angular_velocity": "cpBodyGetAngularVelocity",
    "body_set_angular_velocity": "cpBodySetAngularVelocity",
}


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


def _address(pointer: object) -> int:
    """A pointer of pymunk's cffi as an integer, which the compiled loop's cffi casts."""
    return int(chipmunk_ffi.cast("uintptr_t", pointer))


def _signature(function_type: object) -> list[str]:
    """A cffi function type's result and arguments: "pointer" for any pointer, else the
    C type (pymunk's cpSpace * and the loop's void * are the same to the call)."""
    return [t.kind if t.kind == "pointer" else t.cname for t in (function_type.result, *function_type.args)]


@functools.cache
def _compiled_loop_tables(library: CompiledLibrary) -> tuple[object, object]:
    """envs/pd_loop.c's Chipmunk functions (pointers into pymunk's library, their types
    checked against the loop's) and the controller's constants, once per process."""
    ffi = library.ffi
    functions = ffi.new("drs_chipmunk *")
    for field, declared in ffi.typeof("drs_chipmunk").fields:
        pointer = chipmunk_ffi.addressof(chipmunk, COMPILED_LOOP_FUNCTIONS[field])
        if _signature(chipmunk_ffi.typeof(pointer)) != _signature(declared.type):
            raise TypeError(f"pymunk's {COMPILED_LOOP_FUNCTIONS[field]} is not envs/compiled.h's {field}")
        setattr(functions, field, ffi.cast(declared.type, _address(pointer)))
    params = ffi.new(
        "drs_pd_params *",
        {
            "ticks": C.PD_TICKS,
            "substeps": C.PHYSICS_SUBSTEPS,
            "substep_dt": PHYSICS_DT,
            "torque_limit": C.TORQUE_LIMIT,
            "kp": KP.tolist(),
            "kd": KD.tolist(),
            "speed_limit": JOINT_SPEED_LIMIT.tolist(),
            "motor_rate": [MOTOR_RATE[False], MOTOR_RATE[True]],
        },
    )
    return functions, params


class CompiledPdLoop:
    """Robot.pd_control's Python loop as one call into envs/pd_loop.c, on one robot's
    Chipmunk handles (which the Robot keeps alive)."""

    def __init__(
        self, library: CompiledLibrary, space: object, link_handles: list, motor_handles: list
    ) -> None:
        ffi = library.ffi
        self._from_buffer, self._run = ffi.from_buffer, library.lib.drs_pd_control
        self._functions, self._params = _compiled_loop_tables(library)
        self._robot = robot = ffi.new("drs_robot *")
        robot.space = ffi.cast("void *", _address(space))
        robot.links = [ffi.cast("void *", _address(handle)) for handle in link_handles]
        robot.motors = [ffi.cast("void *", _address(handle)) for handle in motor_handles]
        robot.torque_positive = [-1] * C.NUM_JOINTS  # every motor's rate gets set

    def __call__(
        self, targets: np.ndarray, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        inputs = [np.ascontiguousarray(values, dtype=np.float64) for values in (targets, q, qd)]
        if any(values.shape != (C.NUM_JOINTS,) for values in inputs):
            raise ValueError(f"targets, q and qd must be {C.NUM_JOINTS} numbers each")
        q, qd = np.empty(C.NUM_JOINTS), np.empty(C.NUM_JOINTS)
        torques, errors = np.empty((C.PD_TICKS, C.NUM_JOINTS)), np.empty((C.PD_TICKS, C.NUM_JOINTS))
        buffers = [self._from_buffer("double[]", values) for values in (*inputs, q, qd, torques, errors)]
        self._run(self._functions, self._params, self._robot, *buffers)
        return q, qd, torques, errors


class Robot:
    """The body and four two-link legs, built into `space` with the body's centre at
    (x, y); `hold` pins the body (kinematic) so that the legs swing in the air; `library`
    holds the compiled PD loop (envs/compiled.py), None for the Python loop."""

    def __init__(
        self, space: pymunk.Space, x: float, y: float, hold: bool, library: CompiledLibrary | None
    ) -> None:
        self.space = space
        body = pymunk.Body(body_type=pymunk.Body.KINEMATIC if hold else pymunk.Body.DYNAMIC)
        body.position = (x, y)
        hull = pymunk.Poly(body, BODY_POLY)
        hull.density = C.BODY_DENSITY
        hull.collision_type = COLLISION_BODY
        hull.filter = pymunk.ShapeFilter(group=ROBOT_GROUP)
        space.add(body, hull)
        self.body, self.hull = body, hull
        links = [body]
        self.leg_shapes: list[tuple[pymunk.Shape, pymunk.Shape]] = []  # (upper, lower) of legs 0..3
        self._motors: list[pymunk.SimpleMotor] = []  # joint order
        for leg, (hx, hy) in enumerate(HIP_ANCHORS):
            hip = (x + hx, y + hy)
            upper, upper_shape = self._leg_segment(hip, UPPER_SIZE, COLLISION_UPPER_LEG)
            knee = (hip[0], hip[1] - UPPER_SIZE[1])
            lower, lower_shape = self._leg_segment(knee, LOWER_SIZE, COLLISION_FOOT + leg)
            links += [upper, lower]
            self.leg_shapes.append((upper_shape, lower_shape))
            hip_motor = pymunk.SimpleMotor(body, upper, 0.0)
            knee_motor = pymunk.SimpleMotor(upper, lower, 0.0)
            for motor in (hip_motor, knee_motor):
                motor.max_force = 0.0
            self._motors += [hip_motor, knee_motor]
            space.add(
                pymunk.PivotJoint(body, upper, hip),
                pymunk.RotaryLimitJoint(body, upper, *C.HIP_RANGE),
                pymunk.PivotJoint(upper, lower, knee),
                # pymunk limits lower - upper = -beta.
                pymunk.RotaryLimitJoint(upper, lower, -C.KNEE_RANGE[1], -C.KNEE_RANGE[0]),
                hip_motor,
                knee_motor,
            )
        self._links = links
        self._torque_positive: list[bool | None] = [None] * C.NUM_JOINTS  # every motor's rate gets set
        self._bind_chipmunk(library)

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
        self.space.add(segment, shape)
        return segment, shape

    def _bind_chipmunk(self, library: CompiledLibrary | None) -> None:
        """Chipmunk's cpBody and cpConstraint pointers for the PD ticks' direct calls, the
        buffer every batch read fills, and the compiled loop on them (None: the Python loop)."""
        self._link_handles = [link._body for link in self._links]
        self._motor_handles = [motor._constraint for motor in self._motors]
        self._link_buffer = pymunk.batch.Buffer()
        self.compiled_loop = None
        if library is not None:
            self.compiled_loop = CompiledPdLoop(
                library, self.space._space, self._link_handles, self._motor_handles
            )

    def state(self) -> np.ndarray:
        """Every link's position, velocity, angle and angular velocity (NUM_LINKS, 6)."""
        return np.array(
            [(*link.position, *link.velocity, link.angle, link.angular_velocity) for link in self._links]
        )

    @property
    def masses(self) -> dict[str, float]:
        upper, lower = self.leg_shapes[0]
        return {
            "body": self.hull.mass,
            "upper_leg": upper.mass,
            "lower_leg": lower.mass,
            "total": self.hull.mass + sum(u.mass + lo.mass for u, lo in self.leg_shapes),
        }

    # --- Joint state and the PD controller ----------------------------------------------
    def read_joints(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles and velocities, with algorithm 2's velocity clip applied."""
        buffer = self._link_buffer
        buffer.clear()
        pymunk.batch.get_space_bodies(self.space, LINK_FIELDS, buffer)
        links = np.frombuffer(buffer.float_buf(), dtype=np.float64, count=2 * NUM_LINKS)
        q, qd = links.reshape(NUM_LINKS, 2).T @ JOINT_MATRIX_T
        if (np.abs(qd) > JOINT_SPEED_LIMIT).any():
            qd = self._clip_joint_velocities(qd, float(links[1]))
        return q, qd

    def apply_torques(self, torque: np.ndarray) -> None:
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

    def pd_control(
        self, targets: np.ndarray, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One policy step: PD_TICKS ticks of the PD controller (torques clipped to the
        limit), each followed by the physics substeps and a joint read. Returns the joint
        angles and velocities after it, and each tick's torques and errors (PD_TICKS, 8).
        The compiled loop runs it where it is bound; the loop below is what it computes."""
        if self.compiled_loop is not None:
            return self.compiled_loop(targets, q, qd)
        space = self.space._space  # Chipmunk's cpSpace pointer
        torques = np.empty((C.PD_TICKS, C.NUM_JOINTS))
        errors = np.empty((C.PD_TICKS, C.NUM_JOINTS))
        for tick in range(C.PD_TICKS):
            errors[tick] = error = targets - q
            torque = np.minimum(np.maximum(KP * error - KD * qd, -C.TORQUE_LIMIT), C.TORQUE_LIMIT)
            self.apply_torques(torque)
            for _ in range(C.PHYSICS_SUBSTEPS):
                STEP_SPACE(space, PHYSICS_DT)
            torques[tick] = torque
            q, qd = self.read_joints()
        return q, qd, torques, errors
