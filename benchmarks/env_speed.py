"""Steps per second of QuadrupedWalker-v0 and BipedalWalker-v3 under random actions,
measured in the same run, alternating rounds, and their ratio (the issue's target: >= 1.0).

    python benchmarks/env_speed.py [--steps 5000] [--rounds 5] [--breakdown]

Both envs are made with gymnasium.make (same wrappers), stepped with uniform random
actions, and reset whenever an episode ends, as a rollout worker would. --breakdown then
times the parts of a quadruped step (timers around each call, so slightly inflated).
"""

import argparse
import collections
import platform
import statistics
import time

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers QuadrupedWalker-v0)
from envs import quadruped_walker, robot


def steps_per_second(env: gym.Env, actions: np.ndarray) -> tuple[float, float]:
    """Steps per second and mean episode length over one round."""
    env.reset(seed=0)
    episodes = 0
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            episodes += 1
            env.reset()
    elapsed = time.perf_counter() - start
    return len(actions) / elapsed, len(actions) / max(episodes, 1)


def breakdown(steps: int) -> dict[str, float]:
    """Microseconds per env step spent in each timed part of QuadrupedWalker, the rest of
    step() (PD arithmetic, reward, info) as the remainder."""
    spent: collections.Counter = collections.Counter()

    def timed(function, part):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            result = function(*args, **kwargs)
            spent[part] += time.perf_counter() - start
            return result

        return wrapper

    walker = quadruped_walker.QuadrupedWalker
    parts = {
        (robot, "STEP_SPACE"): "Chipmunk steps (8)",
        (robot.Robot, "read_joints"): "joint reads + velocity clip (4)",
        (robot.Robot, "apply_torques"): "motor writes (4)",
        (walker, "_observe"): "observation incl. LIDAR",
        (walker, "reset"): "resets",
    }
    originals = {key: getattr(*key) for key in parts}
    try:
        for (owner, name), part in parts.items():
            setattr(owner, name, timed(originals[owner, name], part))
        env = walker()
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
    micros["rest of step: PD arithmetic, reward, info"] = total / steps * 1e6 - sum(micros.values())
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

    rng = np.random.default_rng(0)
    contenders = {}
    for env_id in ("QuadrupedWalker-v0", "BipedalWalker-v3"):
        env = gym.make(env_id)
        actions = rng.uniform(-1, 1, (args.steps, *env.action_space.shape)).astype(np.float32)
        contenders[env_id] = (env, actions)
    rates: dict[str, list[float]] = {env_id: [] for env_id in contenders}
    lengths: dict[str, list[float]] = {env_id: [] for env_id in contenders}
    for _ in range(args.rounds):
        for env_id, (env, actions) in contenders.items():
            rate, length = steps_per_second(env, actions)
            rates[env_id].append(rate)
            lengths[env_id].append(length)

    print(
        f"{platform.node()} {platform.processor() or platform.machine()}, python {platform.python_version()}"
    )
    print(f"{args.rounds} rounds of {args.steps} random-action steps, median (min-max):")
    for env_id, values in rates.items():
        print(
            f"  {env_id:20s} {statistics.median(values):7.0f} steps/s ({min(values):.0f}-{max(values):.0f}),"
            f" mean episode {statistics.mean(lengths[env_id]):.0f} steps"
        )
    ratios = [q / b for q, b in zip(rates["QuadrupedWalker-v0"], rates["BipedalWalker-v3"])]
    spread = f"per round {min(ratios):.2f}-{max(ratios):.2f}"
    print(f"  ratio QuadrupedWalker / BipedalWalker: {statistics.median(ratios):.2f} ({spread})")
    if args.breakdown:
        bipedal_micros = 1e6 / statistics.median(rates["BipedalWalker-v3"])
        print(f"QuadrupedWalker-v0 step, us (BipedalWalker-v3's whole step: {bipedal_micros:.0f} us):")
        for part, micros in breakdown(args.steps).items():
            print(f"  {part:42s} {micros:6.0f}")


if __name__ == "__main__":
    main()
