"""Render an episode of the open-loop trot (or random actions) to a GIF or MP4.

python -m envs.demo --out demo/trot.gif [--terrain flat|rough] [--steps 250] [--seed 0]
"""

import argparse
import pathlib
import sys

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np

import envs  # noqa: F401  (registers QuadrupedWalker-v0)
from envs.open_loop import SinusoidalGait


def record(out: pathlib.Path, terrain: str, steps: int, seed: int, policy: str, every: int) -> dict:
    env = gym.make("QuadrupedWalker-v0", render_mode="rgb_array", terrain=terrain)
    env.reset(seed=seed)
    gait, rng = SinusoidalGait(), np.random.default_rng(seed)
    frames, info, episode_return = [env.render()], {}, 0.0
    for step in range(steps):
        action = gait.action(step) if policy == "trot" else rng.uniform(-1, 1, 8).astype(np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        episode_return += reward
        if step % every == 0:
            frames.append(env.render())
        if terminated or truncated:
            break
    env.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    fps = env.metadata["render_fps"] / every
    if out.suffix == ".gif":
        imageio.mimsave(out, frames, duration=1000 / fps, loop=0)
    else:
        imageio.mimsave(out, frames, fps=fps)
    return {"steps": step + 1, "return": episode_return, **{k: info.get(k) for k in ("distance", "fallen")}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("demo/trot.gif"))
    parser.add_argument("--terrain", choices=["flat", "rough"], default="flat")
    parser.add_argument("--policy", choices=["trot", "random"], default="trot")
    parser.add_argument("--steps", type=int, default=250, help="policy steps (25 per second)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every", type=int, default=2, help="keep one frame in N")
    args = parser.parse_args(argv)
    if args.out.suffix not in (".gif", ".mp4"):
        parser.error(f"--out must end in .gif or .mp4, got {args.out}")
    if args.steps < 1 or args.every < 1:
        parser.error("--steps and --every must be positive")
    summary = record(args.out, args.terrain, args.steps, args.seed, args.policy, args.every)
    print(
        f"wrote {args.out}: {summary['steps']} steps, distance {summary['distance']:.1f} m, "
        f"return {summary['return']:.1f}, fallen {summary['fallen']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
