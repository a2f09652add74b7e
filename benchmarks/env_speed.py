"""Steps per second of QuadrupedWalker-v0 and BipedalWalker-v3 under random actions,
measured in the same run, alternating rounds, and their ratio (the issue's target: >= 1.0).
The quadruped runs twice per round, once with each implementation of its inner loops
(env_config inner_loops: the compiled PD loop and LIDAR of envs/pd_loop.c and envs/lidar.c,
and the Python ones of envs/robot.py and envs/terrain.py), where the compiled
loop builds.

    python benchmarks/env_speed.py [--steps 5000] [--rounds 5] [--breakdown]

All envs are made with gymnasium.make (same wrappers), stepped with uniform random
actions, and reset whenever an episode ends, as a rollout worker would. Each round's wall
time and CPU time (time.process_time: what the process itself used, which a machine loaded
by other processes inflates less) are reported per step. --breakdown then times the parts
of a quadruped step with each loop (timers around each call, so slightly inflated).
"""

import argparse
import collections
import os
import pathlib
import platform
import statistics
import time

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers QuadrupedWalker-v0)
from envs import compiled, quadruped_walker, robot

QUADRUPED, BIPEDAL = "QuadrupedWalker-v0", "BipedalWalker-v3"
# What --breakdown times: the parts of a step, and inside the Python loop its own parts
# (of the PD loop's time, not added to the step's; their timers inflate it).
PD_LOOP_PART = {(robot.Robot, "pd_control"): "PD loop (4 ticks, 8 Chipmunk steps)"}
OTHER_PARTS = {
    (quadruped_walker.QuadrupedWalker, "_observe"): "observation incl. LIDAR",
    (quadruped_walker.QuadrupedWalker, "reset"): "resets",
}
PYTHON_LOOP_PARTS = {
    (robot, "STEP_SPACE"): "  of which Chipmunk steps (8)",
    (robot.Robot, "read_joints"): "  of which joint reads + velocity clip (4)",
    (robot.Robot, "apply_torques"): "  of which motor writes (4)",
}


def cpu_model() -> str:
    cpuinfo = pathlib.Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.exists() else []
    models = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return models[0] if models else (platform.processor() or platform.machine())


def one_round(env: gym.Env, actions: np.ndarray) -> tuple[float, float, float]:
    """Wall and CPU seconds per step, and the mean episode length, over one round."""
    env.reset(seed=0)
    episodes = 0
    wall, cpu = time.perf_counter(), time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            episodes += 1
            env.reset()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return wall / len(actions), cpu / len(actions), len(actions) / max(episodes, 1)


def breakdown(steps: int, loop: str) -> dict[str, float]:
    """Microseconds per env step spent in each timed part of QuadrupedWalker with one PD
    loop (the Python loop's own parts too), the rest of step() (ground streaming,
    measurements, reward, info) as the remainder."""
    spent: collections.Counter = collections.Counter()

    def timed(function, part):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            result = function(*args, **kwargs)
            spent[part] += time.perf_counter() - start
            return result

        return wrapper

    parts = {**PD_LOOP_PART, **(PYTHON_LOOP_PARTS if loop == "python" else {}), **OTHER_PARTS}
    originals = {key: getattr(*key) for key in parts}
    try:
        for (owner, name), part in parts.items():
            setattr(owner, name, timed(originals[owner, name], part))
        env = quadruped_walker.QuadrupedWalker(inner_loops=loop)
        env.reset(seed=0)
        actions = np.random.default_rng(0).uniform(-1, 1, (steps, 8))
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        total = time.perf_counter() - start
    finally:
        for (owner, name), original in originals.items():
            setattr(owner, name, original)
    micros = {part: spent[part] / steps * 1e6 for part in parts.values()}
    micros["rest of step"] = (
        (total - sum(spent[part] for part in (*PD_LOOP_PART.values(), *OTHER_PARTS.values()))) / steps * 1e6
    )
    micros["total"] = total / steps * 1e6
    return micros


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=5000, help="steps per round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--breakdown", action="store_true", help="also time the parts of a step")
    args = parser.parse_args()

    loaded = compiled.load()
    loops = ["python"] if isinstance(loaded, str) else ["compiled", "python"]
    rng = np.random.default_rng(0)
    actions_of = {  # the same actions for both implementations
        env_id: rng.uniform(-1, 1, (args.steps, *gym.make(env_id).action_space.shape)).astype(np.float32)
        for env_id in (QUADRUPED, BIPEDAL)
    }
    contenders = {
        f"{QUADRUPED} {loop}": (gym.make(QUADRUPED, inner_loops=loop), actions_of[QUADRUPED])
        for loop in loops
    }
    contenders[BIPEDAL] = (gym.make(BIPEDAL), actions_of[BIPEDAL])
    rounds: dict[str, list[tuple[float, float, float]]] = {name: [] for name in contenders}
    for _ in range(args.rounds):
        for name, (env, actions) in contenders.items():
            rounds[name].append(one_round(env, actions))

    print(f"{platform.node()} {cpu_model()}, python {platform.python_version()}, load {os.getloadavg()}")
    if isinstance(loaded, str):
        print(f"(no compiled loops: {loaded})")
    print(f"{args.rounds} rounds of {args.steps} random-action steps, median (min-max):")
    for name, values in rounds.items():
        rates = [1 / wall for wall, _, _ in values]
        cpu = statistics.median(1e6 * cpu for _, cpu, _ in values)
        print(
            f"  {name:29s} {statistics.median(rates):7.0f} steps/s ({min(rates):.0f}-{max(rates):.0f}),"
            f" CPU {cpu:5.0f} us/step, mean episode {statistics.mean(v[2] for v in values):.0f} steps"
        )

    def ratio(ours: str, theirs: str) -> str:
        """How many times faster `ours` runs than `theirs`, in wall and in CPU time."""
        spans = []
        for column, clock in enumerate(("wall", "CPU")):
            per_round = [b[column] / a[column] for a, b in zip(rounds[ours], rounds[theirs])]
            median, low, high = statistics.median(per_round), min(per_round), max(per_round)
            spans.append(f"{clock} {median:.2f} (rounds {low:.2f}-{high:.2f})")
        return ", ".join(spans)

    for loop in loops:
        print(f"  ratio {QUADRUPED} {loop} / {BIPEDAL}: {ratio(f'{QUADRUPED} {loop}', BIPEDAL)}")
    if len(loops) == 2:
        print(f"  speed-up compiled / python loop: {ratio(f'{QUADRUPED} compiled', f'{QUADRUPED} python')}")
    if args.breakdown:
        bipedal_micros = 1e6 * statistics.median(wall for wall, _, _ in rounds[BIPEDAL])
        for loop in loops:
            print(f"{QUADRUPED} step, {loop} loops, us ({BIPEDAL}'s whole step: {bipedal_micros:.0f} us):")
            for part, micros in breakdown(args.steps, loop).items():
                print(f"  {part:46s} {micros:6.0f}")


if __name__ == "__main__":
    main()
