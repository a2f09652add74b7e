"""Which rows of tables 4.1-4.3 can reach the success threshold at all: the return of an
ideal run at constant speed, under each reading of q-double-dot.

    drs feasibility [POLICY ...] [--episodes 5] [--terrain flat]

A run at constant speed v covers the 84 m course in N = 84 / (v * 40 ms) policy steps and
collects, per step, the velocity reward at v (eq. 4.5: 1 - 0.5 (v - v*)^2; the baseline's
progress reward is 130/30 per m whatever the speed) minus the step's penalties. The
penalties depend on the gait, so they are measured on real gaits (the POLICY arguments:
checkpoints or "open-loop"): the mean per-step torque and joint-acceleration penalty of
each penalty kind (static, DRS) and q-double-dot unit (per second, per step), and the
vertical velocity's cost c1 c3 v_y^2, which experiments 1-4 pay (target [v*, 0]) and 5-6
do not. That cost is also split into the steps within 1.5 m of an obstacle (the jumps
and climbs) and the others (the stride's own bounce). Start-up and speed variation only
lower the return further, so a row whose ideal return is below the threshold cannot
succeed with that gait; exp5's row is experiments 2 and 4 with no vertical motion at all.
"""

import pathlib
from dataclasses import dataclass

import numpy as np
import pandas as pd

from analysis.episode import Policy, load_policy
from envs import constants as C
from envs.quadruped_walker import QuadrupedWalker
from envs.rewards import (
    ACCELERATION_UNITS,
    RewardConfig,
    StepMeasurements,
    baseline_torque,
    joint_acceleration_penalty,
    torque_penalty,
    velocity_reward,
)

OBSTACLE_MARGIN = 1.5  # m before and after an obstacle: the steps that jump or climb it
SPEEDS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0)  # m/s
# Each row's reward (experiments/thesis.yaml): kind, target v*, penalty, velocity_dims.
ROWS = {
    "baseline": ("baseline", 2.0, "static", "x"),
    "exp1": ("velocity", 2.0, "static", "xy"),
    "exp2, exp4": ("velocity", 4.0, "static", "xy"),
    "exp3": ("velocity", 5.0, "static", "xy"),
    "exp5": ("velocity", 4.0, "static", "x"),
    "exp6": ("velocity", 4.0, "drs", "x"),
}


@dataclass
class Penalties:
    """Mean per-step penalties (positive numbers) measured on one gait."""

    gait: str
    steps: int
    mean_speed: float
    baseline_torque: float
    torque: dict[str, float]  # penalty kind -> per step
    joint_acceleration: dict[tuple[str, str], float]  # (penalty kind, unit) -> per step
    vertical_velocity: float  # c1 c3 v_y^2 per step: what target [v*, 0] costs this gait
    vertical_velocity_near_obstacles: float  # the same, per step within obstacle_margin of one (NaN: none)
    vertical_velocity_elsewhere: float  # per step everywhere else: the stride's own bounce (NaN: none)
    steps_near_obstacles: int
    obstacle_margin: float = OBSTACLE_MARGIN  # m

    def velocity_row(self, penalty: str, unit: str) -> float:
        return self.torque[penalty] + self.joint_acceleration[(penalty, unit)]


def measure_penalties(
    gait: str,
    policy: Policy,
    env_config: dict,
    seeds: list[int],
    terrain: str,
    obstacle_margin: float = OBSTACLE_MARGIN,
) -> Penalties:
    """Run the policy and price every step under each penalty kind and q-double-dot unit."""
    configs = {kind: RewardConfig(penalty=kind) for kind in ("static", "drs")}
    sums = {"baseline": 0.0, **{kind: 0.0 for kind in configs}}
    acceleration = {(kind, unit): 0.0 for kind in configs for unit in ACCELERATION_UNITS}
    steps, speed_sum = 0, 0.0
    vertical = {True: 0.0, False: 0.0}  # near an obstacle -> sum of c1 c3 v_y^2
    steps_near = 0
    for seed in seeds:
        env = QuadrupedWalker(**{**env_config, "terrain": terrain})
        observation, _ = env.reset(seed=seed)
        previous_qd = env.joint_state[1]
        for step in range(env.max_episode_steps):
            observation, _, terminated, truncated, info = env.step(policy(observation, step))
            if info["fallen"]:  # the fall step pays P_falling instead
                break
            qd = env.joint_state[1]
            m = StepMeasurements(
                x=info["distance"],
                body_angle=0.0,
                velocity=np.array([info["x_velocity"], 0.0]),
                joint_torque=np.abs(info["torques"]).mean(axis=0),
                joint_acceleration=(qd - previous_qd) * C.POLICY_HZ,
                foot_contact=info["foot_contacts"],
            )
            previous_qd = qd
            steps += 1
            speed_sum += info["x_velocity"]
            # What v_y costs eq. 4.5 with target [v*, 0]: c1 c3 v_y^2.
            near = env.terrain.near_obstacle(env.start_x + info["distance"], obstacle_margin)
            steps_near += near
            v_y_cost = velocity_reward(0.0, 0.0) - velocity_reward([0.0, info["y_velocity"]], 0.0, "xy")
            vertical[near] += v_y_cost
            sums["baseline"] -= baseline_torque(m)
            for kind, config in configs.items():
                k1, k2 = config.penalty_coefficients(m.foot_contact)
                sums[kind] -= torque_penalty(m, k1)
                for unit in ACCELERATION_UNITS:
                    acceleration[(kind, unit)] -= joint_acceleration_penalty(m, k2, unit)
            if terminated or truncated:
                break
        env.close()
    n = max(steps, 1)
    return Penalties(
        gait=gait,
        steps=steps,
        mean_speed=speed_sum / n,
        baseline_torque=sums["baseline"] / n,
        torque={kind: sums[kind] / n for kind in configs},
        joint_acceleration={key: value / n for key, value in acceleration.items()},
        vertical_velocity=(vertical[True] + vertical[False]) / n,
        vertical_velocity_near_obstacles=_per_step(vertical[True], steps_near),
        vertical_velocity_elsewhere=_per_step(vertical[False], steps - steps_near),
        steps_near_obstacles=steps_near,
        obstacle_margin=obstacle_margin,
    )


def _per_step(total: float, steps: int) -> float:
    return total / steps if steps else float("nan")


def ideal_return(row: str, speed: float, penalties: Penalties, unit: str) -> float:
    """Return of a run at constant `speed` over the course; NaN if it cannot finish within
    the time limit."""
    kind, target, penalty, dims = ROWS[row]
    steps = int(np.ceil(C.COURSE_LENGTH / (speed * C.POLICY_DT)))
    if steps > C.MAX_EPISODE_STEPS:
        return float("nan")
    if kind == "baseline":
        progress = C.BASELINE_C1 * C.BASELINE_C3 * C.COURSE_LENGTH
        return progress - steps * (penalties.baseline_torque + C.BASELINE_C5 * abs(speed - target))
    vertical = penalties.vertical_velocity if dims == "xy" else 0.0
    return steps * (velocity_reward(speed, target) - vertical - penalties.velocity_row(penalty, unit))


def feasibility_table(penalties: Penalties, speeds: tuple[float, ...] = SPEEDS) -> pd.DataFrame:
    """Rows x (unit, speed): the ideal return with this gait's penalties."""
    records = []
    for unit in ACCELERATION_UNITS:
        for row in ROWS:
            records.append(
                {
                    "q_ddot": unit,
                    "row": row,
                    **{f"{v:g} m/s": ideal_return(row, v, penalties, unit) for v in speeds},
                }
            )
    return pd.DataFrame(records)


def penalties_table(measured: list[Penalties]) -> pd.DataFrame:
    rows = []
    for p in measured:
        row = {
            "gait": p.gait,
            "steps": p.steps,
            "mean speed (m/s)": p.mean_speed,
            "baseline torque": p.baseline_torque,
        }
        for kind in ("static", "drs"):
            row[f"{kind} torque"] = p.torque[kind]
            for unit in ACCELERATION_UNITS:
                row[f"{kind} q_ddot {unit}"] = p.joint_acceleration[(kind, unit)]
        row["v_y (exp1-4)"] = p.vertical_velocity
        row[f"v_y within {p.obstacle_margin:g} m of an obstacle"] = p.vertical_velocity_near_obstacles
        row["v_y elsewhere"] = p.vertical_velocity_elsewhere
        row["steps near obstacles"] = p.steps_near_obstacles
        rows.append(row)
    return pd.DataFrame(rows)


def report(sources: list[str], episodes: int, terrain: str, threshold: float = C.SUCCESS_THRESHOLD) -> str:
    """Markdown: the measured penalties per gait, then per gait the ideal-return table
    (values above the threshold in bold)."""
    measured = []
    for source in sources:
        policy, env_config = load_policy(source)
        path = pathlib.Path(source)
        name = source if source == "open-loop" else f"{path.parent.name}/{path.name}"  # results/<row>/...
        measured.append(measure_penalties(name, policy, env_config, list(range(episodes)), terrain))
    lines = ["Mean penalty per step (positive = cost):", "", _markdown(penalties_table(measured), "{:.3f}")]
    for p in measured:
        table = feasibility_table(p)
        lines += ["", f"Ideal return at constant speed, penalties of {p.gait} (threshold {threshold:g}):", ""]
        lines.append(_markdown(table, "{:.0f}", bold_above=threshold))
    return "\n".join(lines) + "\n"


def _markdown(frame: pd.DataFrame, number: str, bold_above: float | None = None) -> str:
    def cell(value) -> str:
        if isinstance(value, float):
            if np.isnan(value):
                return "—"
            text = number.format(value)
            return f"**{text}**" if bold_above is not None and value > bold_above else text
        return str(value)

    header = "| " + " | ".join(frame.columns) + " |"
    lines = [header, "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)
