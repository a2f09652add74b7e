"""Every number the thesis specifies for the environment, in one place.

Section references are to the thesis (*Learning Versatile Motor Skills for Dynamic
Quadruped Locomotion*). Lengths written in pixels (px) are the thesis's drawing units;
the simulation works in metres, px * SCALE, exactly as Gymnasium's BipedalWalker does.
docs/fidelity.md maps each constant to its source and records the choices made where the
thesis is silent or contradicts itself.
"""

import math

# --- World (section 3.1, inherited from BipedalWalker) ---------------------------------
SCALE = 1 / 30  # metres per px
GRAVITY = -10.0  # m/s^2, along -y
TERRAIN_STEP = 14 * SCALE  # m, one terrain grid step
TERRAIN_LENGTH = 200  # steps: 200 * 14/30 = 93.3 m
TERRAIN_HEIGHT = 400 * SCALE / 4  # m, mean ground level (BipedalWalker's)
TERRAIN_STARTPAD = 20  # flat steps at the start
TERRAIN_FINISH = 10  # steps before the end at which the episode counts as finished
FINISH_X = (TERRAIN_LENGTH - TERRAIN_FINISH) * TERRAIN_STEP  # m
START_X = TERRAIN_STEP * TERRAIN_STARTPAD / 2  # m, where the robot starts: the start pad's middle
COURSE_LENGTH = FINISH_X - START_X  # m, start to finish (84.0)
NUM_OBSTACLES = 4  # section 2.4: exactly 4, evenly spaced
FRICTION = 2.5  # section 3.2, legs against terrain and obstacles
# Obstacle sizes: BipedalWalker-hardcore's ranges (its walker has the same 34 px legs and
# solves them), made continuous. Pits are 4 steps deep like BipedalWalker's.
PIT_WIDTH_RANGE = (2 * TERRAIN_STEP, 3 * TERRAIN_STEP)  # m
PIT_DEPTH = 4 * TERRAIN_STEP  # m
STUMP_SIZE_RANGE = (1 * TERRAIN_STEP, 2 * TERRAIN_STEP)  # m, square stumps
# Rough terrain: BipedalWalker's smooth random walk; flat terrain has none.
ROUGHNESS = 1 / 30  # m/step, amplitude of the random slope change per step

# --- Robot (section 3.2, figure 3.4) ---------------------------------------------------
BODY_LENGTH_PX, BODY_HEIGHT_PX = 108, 20
# The front cutout: a triangle taken off the top front corner (12 px x 16 px), which
# brings the body to 2064 px^2 * SCALE^2 * 5 kg/m^2 = 11.47 kg.
BODY_CUTOUT_PX = (12, 16)
BODY_DENSITY = 5.0  # kg/m^2 -> 11.47 kg
UPPER_LEG_PX = (8, 34)  # width, length; density 1 -> 0.30 kg
LOWER_LEG_PX = (6.4, 34)  # density 1 -> 0.24 kg
LEG_DENSITY = 1.0
HIP_X_PX = (94, 14)  # front, rear hip: distance from the rear edge of the body
BODY_MASS, UPPER_LEG_MASS, LOWER_LEG_MASS, TOTAL_MASS = 11.47, 0.30, 0.24, 13.63
NUM_LEGS = 4  # 0 front-left, 1 front-right, 2 rear-left, 3 rear-right
LEG_NAMES = ("front-left", "front-right", "rear-left", "rear-right")
NUM_JOINTS = 8  # per leg: hip, knee; joint index = 2 * leg + (0 hip, 1 knee)

# Joint limits (figure 3.5): hip alpha, knee beta, in rad.
HIP_RANGE = (-0.8, 1.1)
KNEE_RANGE = (-0.1, 1.6)
# Velocity clip of algorithm 2 (section 3.3), rad/s.
HIP_SPEED_LIMIT = 4.0
KNEE_SPEED_LIMIT = 6.0

# --- Control (sections 3.4, 1.2.1, table B.2) ------------------------------------------
POLICY_HZ = 25  # trajectory sampling frequency
PD_HZ = 100  # joint-level PD controller
PD_TICKS = PD_HZ // POLICY_HZ  # 4 PD ticks per action
PHYSICS_SUBSTEPS = 2  # pymunk steps per PD tick (200 Hz physics) for contact stability
POLICY_DT = 1 / POLICY_HZ
PD_DT = 1 / PD_HZ
KP_HIP = KP_KNEE = 100.0  # N m / rad
KD_HIP, KD_KNEE = 2.0, 1.0  # N m s / rad
TORQUE_LIMIT = 80.0  # N m

# --- LIDAR (sections 3.2, 4.3.4) -------------------------------------------------------
# Angles in degrees, measured in the body frame from the body's downward normal, positive
# towards the front (+x). 0 deg looks straight down; 90 deg would look straight ahead.
LIDAR_PRESETS = {
    "old": {"front": (0.0, 58.0), "rear": (-20.0, 58.0)},
    "new": {"front": (-20.0, 50.0), "rear": (-45.0, 34.0)},
}
LIDAR_RAYS_PER_SENSOR = 10
LIDAR_RANGE = 160 * SCALE  # m, BipedalWalker's
# Sensor mounts (the orange stars of figure 3.4c): near the front and rear of the
# body's underside, in px from the rear edge and from the bottom edge.
LIDAR_MOUNTS_PX = {"front": (104, 2), "rear": (4, 2)}

# --- Observation normalisation (section 3.5.2: every entry in [-1, 1]) -----------------
ANGULAR_VELOCITY_SCALE = 5.0  # rad/s that maps to 1
LINEAR_VELOCITY_SCALE = 8.0  # m/s that maps to 1 (twice the 4 m/s target)

# --- Episode (section 2.4) -------------------------------------------------------------
# 1500 steps = 60 s: a 2 m/s walker covers the ~84 m course in ~42 s.
MAX_EPISODE_STEPS = 1500
SUCCESS_THRESHOLD = 300.0  # not printed by the thesis; BipedalWalker's, see fidelity.md

# --- Rewards (section 4.2.1 eq. 4.1-4.2, section 4.3 eq. 4.5, 4.9-4.10, table B.1) ----
FALL_PENALTY = -300.0  # P_falling
TARGET_VELOCITY = 4.0  # v_x*, m/s
# Baseline, eq. 4.1-4.2, from BipedalWalker's reward: shaping 130 * x / 30 px per m,
# 5 per rad of body angle, 0.00035 per N m of torque. c5 is the project's choice.
BASELINE_C1 = 1.0
BASELINE_C2 = 0.00035  # per N m, per joint, per step
BASELINE_C3 = 130 / 30  # per m travelled
BASELINE_C4 = 5.0  # per rad of body angle
BASELINE_C5 = 0.1  # per m/s of x-velocity error, per step
# New reward, eq. 4.5, table B.1.
VELOCITY_C1, VELOCITY_C2, VELOCITY_C3 = 1.0, 1.0, 0.5
# DRS coefficients (eq. 4.9-4.10) exactly as table B.1 prints them.
DRS_C4, DRS_C5 = 0.00096, 0.00024  # torque: k1 in contact (c4), in the air (c5)
DRS_C6, DRS_C7 = 0.0024, 0.0012  # joint acceleration: k2 in contact (c6), in the air (c7)
# Static penalty: the mean of each DRS pair, so that static and DRS spend the same penalty
# budget at a 50 % duty factor and experiments 5 and 6 differ only in the conditioning.
STATIC_K1 = (DRS_C4 + DRS_C5) / 2
STATIC_K2 = (DRS_C6 + DRS_C7) / 2

DEG = math.pi / 180
