"""Seconds per PPO training iteration with the appendix-A configuration (4000 steps,
minibatch 20, 20 epochs), split into sampling and learner time, for:

  stock     RLlib's PPO, unchanged, on BipedalWalker-v3 (the issue's reference)
  rllib     this project on QuadrupedWalker-v0 with RLlib's PPO learner
  lean      ... with tuning/learner.py's LeanPPOTorchLearner
  lean-1rv  ... and 5 vectorised envs in its one env runner
  lean-2r   ... and 2 env runners (both cores sample while the learner waits)
  lean-2rv  ... and 2 env runners x 5 vectorised envs each (experiments/thesis.yaml's layout)
  lean-compiled-2rv ... with each minibatch step torch.compile'd (compile_update)
  jax-2rv   ... with the whole update one XLA program (jax_update, the default)
  rllib-2rv RLlib's learner with that sampling
All lean variants but jax-2rv run the learner's torch path (jax_update=false).
The first five sample one stream (1 env runner, 1 env) as appendix A's layout did;
rollout_fragment_length stays appendix A's 200 (2 x 5 x 200 = 2000 steps per round).

Each variant: one warm-up iteration, then --iterations timed ones (median). Run on an
otherwise idle machine; compare the ratios, which this one run measures together.

    .venv/bin/python benchmarks/train_speed.py [--iterations 3] [--variants stock rllib lean ...]
"""

import argparse
import platform
import statistics
import time

from tuning import experiment
from tuning.runner import build_ppo_config, register_env  # pins OMP/MKL threads to 1

# Sampling layouts: appendix A's single stream, and experiments/thesis.yaml's default.
ONE_STREAM = ["num_env_runners=1", "num_envs_per_env_runner=1", "num_cpus_per_env_runner=1"]
TORCH = "learner_config_dict.jax_update=false"  # the learner's torch path
VARIANTS = {
    "stock": {"env": "BipedalWalker-v3", "learner": "rllib", "overrides": ONE_STREAM},
    "rllib": {"learner": "rllib", "overrides": ONE_STREAM},
    "lean": {"learner": "lean", "overrides": [*ONE_STREAM, TORCH]},
    "lean-1rv": {"learner": "lean", "overrides": [*ONE_STREAM, TORCH, "num_envs_per_env_runner=5"]},
    "lean-2r": {"learner": "lean", "overrides": [*ONE_STREAM, TORCH, "num_env_runners=2"]},
    "lean-2rv": {"learner": "lean", "overrides": [TORCH, "learner_config_dict.compile_update=false"]},
    "lean-compiled-2rv": {"learner": "lean", "overrides": [TORCH, "learner_config_dict.compile_update=true"]},
    "jax-2rv": {"learner": "lean", "overrides": ["learner_config_dict.jax_update=true"]},
    "rllib-2rv": {"learner": "rllib", "overrides": []},
}
OBS_SIZE, ACTION_SIZE, HIDDEN, MINIBATCH, UPDATES = 44, 8, 256, 20, 4000


def build(variant: dict):
    entry = experiment.load_file("experiments/thesis.yaml")["exp6"]
    vf_clip = "ppo2" if variant["learner"] == "lean" else "ray"  # RLlib's learner only clamps
    entry = experiment.apply_overrides(
        entry, [f"learner={variant['learner']}", f"vf_clip={vf_clip}", *variant["overrides"]]
    )
    if "env" not in variant:
        return build_ppo_config(experiment.Experiment.from_entry("exp6", entry)).build_algo()
    # stock: a Gymnasium env with its defaults, RLlib's own callbacks
    from ray.rllib.callbacks.callbacks import RLlibCallback

    entry["env"] = variant["env"]
    del entry["config"]["env_config"]
    return (
        build_ppo_config(experiment.Experiment.from_entry("exp6", entry))
        .callbacks(RLlibCallback)
        .build_algo()
    )


class Stopwatch:
    """Wraps a function and adds up the seconds spent in it."""

    def __init__(self, function):
        self.function, self.seconds = function, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.function(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def measure(name: str, iterations: int) -> dict:
    """Median seconds per iteration: total, sampling (PPO's synchronous_parallel_sample)
    and learner (learner_group.update). RLlib's own timers are exponential moving
    averages that the warm-up iteration dominates, so they are not used."""
    from ray.rllib.algorithms.ppo import ppo

    algorithm = build(VARIANTS[name])
    algorithm.train()  # warm-up: first sampling, module build, optimizer state
    sampling = Stopwatch(ppo.synchronous_parallel_sample)
    learner = Stopwatch(algorithm.learner_group.update)
    ppo.synchronous_parallel_sample, algorithm.learner_group.update = sampling, learner
    rows = []
    try:
        for _ in range(iterations):
            sampling.seconds = learner.seconds = 0.0
            start = time.perf_counter()
            result = algorithm.train()
            rows.append(
                {
                    "total": time.perf_counter() - start,
                    "sampling": sampling.seconds,
                    "learner": learner.seconds,
                    "steps": result["env_runners"]["num_env_steps_sampled"],
                }
            )
    finally:
        ppo.synchronous_parallel_sample = sampling.function
        algorithm.stop()
    return {key: statistics.median(row[key] for row in rows) for key in rows[0]}


def torch_floor(updates: int = UPDATES) -> float:
    """Seconds for `updates` Adam steps of a PPO-like loss on the appendix networks
    (policy and value MLPs, 2 x 256 tanh, minibatch 20) in plain PyTorch: the arithmetic
    that any learner with these semantics has to do, without RLlib around it."""
    import torch

    def mlp(outputs: int) -> torch.nn.Sequential:
        return torch.nn.Sequential(
            torch.nn.Linear(OBS_SIZE, HIDDEN),
            torch.nn.Tanh(),
            torch.nn.Linear(HIDDEN, HIDDEN),
            torch.nn.Tanh(),
            torch.nn.Linear(HIDDEN, outputs),
        )

    policy, value = mlp(2 * ACTION_SIZE), mlp(1)
    optimizer = torch.optim.Adam([*policy.parameters(), *value.parameters()], lr=5e-5, fused=True)
    obs, actions = torch.randn(4000, OBS_SIZE), torch.randn(4000, ACTION_SIZE)
    advantages, targets, old_logp = torch.randn(4000), torch.randn(4000), torch.randn(4000)
    start = time.perf_counter()
    for update in range(updates):
        rows = slice(update * MINIBATCH % 4000, update * MINIBATCH % 4000 + MINIBATCH)
        mean, log_std = policy(obs[rows]).chunk(2, dim=-1)
        logp = (-((actions[rows] - mean) ** 2) / (2 * torch.exp(2 * log_std)) - log_std).sum(-1)
        ratio = torch.exp(logp - old_logp[rows])
        surrogate = torch.min(ratio * advantages[rows], ratio.clamp(0.7, 1.3) * advantages[rows])
        loss = -surrogate.mean() + 0.62 * ((value(obs[rows]).squeeze(-1) - targets[rows]) ** 2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    args = parser.parse_args()

    import ray

    ray.init(num_cpus=3, include_dashboard=False, log_to_driver=False)
    register_env()
    results = {}
    for name in args.variants:
        results[name] = measure(name, args.iterations)
        row = results[name]
        print(
            f"{name}: {row['total']:.1f} s/iteration (sampling {row['sampling']:.1f} s, "
            f"learner {row['learner']:.1f} s, {row['steps']:.0f} steps)",
            flush=True,
        )
    floor = torch_floor()
    per_update = floor / UPDATES * 1e3
    print(f"floor: {floor:.1f} s for {UPDATES} plain-PyTorch minibatch updates ({per_update:.2f} ms each)")
    reference = results.get("stock") or next(iter(results.values()))
    machine = platform.processor() or platform.machine()
    print(f"\n{time.strftime('%Y-%m-%d')}, {machine}, median of {args.iterations} iterations")
    print("| variant | s / iteration | sampling | learner | vs first |")
    print("| --- | --- | --- | --- | --- |")
    for name, row in results.items():
        print(
            f"| {name} | {row['total']:.1f} | {row['sampling']:.1f} | {row['learner']:.1f} "
            f"| {reference['total'] / row['total']:.2f}x |"
        )
    print(f"| plain-PyTorch learner floor | | | {floor:.1f} | |")


if __name__ == "__main__":
    main()
