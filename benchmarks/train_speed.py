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
  fast-2rv-1p ... and the lean sampler (tuning/sampler.py), the whole update in the
            learner's process (experiments/thesis.yaml until session 20)
  fast-2rv  ... with the value function's half of the update in its own process at the
            same time (tuning/critic_process.py): experiments/thesis.yaml today
  fast-1rv-1p the lean sampler in 1 env runner x 10 envs, the whole update in the
            learner's process: one core per trial, for several trials at once
  rllib-2rv RLlib's learner with that sampling
All variants but the fast ones sample with RLlib's env runner (sampler=rllib), all lean
ones but jax-2rv and the fast ones run the learner's torch path (jax_update=false).

Then, unless --no-floor: the JAX update alone (tuning/jax_update.py on appendix-A-sized
random data, the number to compare with ../shared/probes/jax_learner_floor.py) and the
plain-PyTorch floor. --side-by-side also runs each fast variant of --variants in two
processes at once and reports their env steps per second together against one alone and
against the fastest layout alone; --drs-run N times
`drs run` of exp6 itself.
The first five sample one stream (1 env runner, 1 env) as appendix A's layout did;
rollout_fragment_length stays appendix A's 200 (2 x 5 x 200 = 2000 steps per round).

Each variant: one warm-up iteration, then --iterations timed ones (median). Run on an
otherwise idle machine; compare the ratios, which this one run measures together.

    .venv/bin/python benchmarks/train_speed.py [--iterations 3] [--rounds 2] [--variants stock fast-2rv ...]
        [--side-by-side] [--drs-run 6]
"""

import argparse
import pathlib
import platform
import statistics
import time

from tuning import experiment, experiment_file
from tuning.runner import build_ppo_config, register_env  # pins OMP/MKL threads to 1

# Sampling layouts: appendix A's single stream, and experiments/thesis.yaml's default.
ONE_STREAM = ["num_env_runners=1", "num_envs_per_env_runner=1", "num_cpus_per_env_runner=1"]
TORCH = "learner_config_dict.jax_update=false"  # the learner's torch path
RLLIB_SAMPLER = "sampler=rllib"
VARIANTS = {
    "stock": {"env": "BipedalWalker-v3", "learner": "rllib", "overrides": [*ONE_STREAM, RLLIB_SAMPLER]},
    "rllib": {"learner": "rllib", "overrides": [*ONE_STREAM, RLLIB_SAMPLER]},
    "lean": {"learner": "lean", "overrides": [*ONE_STREAM, TORCH, RLLIB_SAMPLER]},
    "lean-1rv": {
        "learner": "lean",
        "overrides": [*ONE_STREAM, TORCH, RLLIB_SAMPLER, "num_envs_per_env_runner=5"],
    },
    "lean-2r": {"learner": "lean", "overrides": [*ONE_STREAM, TORCH, RLLIB_SAMPLER, "num_env_runners=2"]},
    "lean-2rv": {
        "learner": "lean",
        "overrides": [TORCH, RLLIB_SAMPLER, "learner_config_dict.compile_update=false"],
    },
    "lean-compiled-2rv": {
        "learner": "lean",
        "overrides": [TORCH, RLLIB_SAMPLER, "learner_config_dict.compile_update=true"],
    },
    "jax-2rv": {"learner": "lean", "overrides": [RLLIB_SAMPLER, "learner_config_dict.jax_update=true"]},
    "fast-2rv-1p": {
        "learner": "lean",
        "overrides": [
            "sampler=lean",
            "learner_config_dict.jax_update=true",
            "learner_config_dict.critic_process=false",
        ],
    },
    "fast-2rv": {"learner": "lean", "overrides": ["sampler=lean", "learner_config_dict.jax_update=true"]},
    # one core per trial: one runner with all 10 envs, the whole update in the learner's process
    "fast-1rv-1p": {
        "learner": "lean",
        "overrides": [
            "sampler=lean",
            "learner_config_dict.jax_update=true",
            "learner_config_dict.critic_process=false",
            "num_env_runners=1",
            "num_envs_per_env_runner=10",
        ],
    },
    "rllib-2rv": {"learner": "rllib", "overrides": [RLLIB_SAMPLER]},
}
OBS_SIZE, ACTION_SIZE, HIDDEN, MINIBATCH, UPDATES = 44, 8, 256, 20, 4000


def build(variant: dict):
    entry = experiment_file.load_file("experiments/thesis.yaml")["exp6"]
    vf_clip = "ppo2" if variant["learner"] == "lean" else "ray"  # RLlib's learner only clamps
    entry = experiment_file.apply_overrides(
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
    lean = algorithm.env_runner_group.foreach_env_runner(lambda runner: getattr(runner, "lean", False))
    print(f"{name}: lean sampler in {sum(lean)} of {len(lean)} env runners", flush=True)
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
    return {key: float(statistics.median(row[key] for row in rows)) for key in rows[0]}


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


def jax_update_alone(updates: int = UPDATES, repeats: int = 3, critic_process: bool = False) -> float:
    """Seconds for one appendix-A update (`updates` minibatch steps of MINIBATCH rows from a
    4000-row batch) through tuning/jax_update.py alone, on random data: the least that
    the learner's update can take here (fastest of `repeats`, after compiling); with
    `critic_process`, the value function's half in its own process at the same time."""
    import numpy as np

    from tuning import jax_update
    from tuning.critic_process import CriticProcess

    def linear(name: str, inputs: int, outputs: int) -> dict:
        return {
            f"{name}.weight": 0.05 * rng.standard_normal((outputs, inputs), np.float32),
            f"{name}.bias": np.zeros(outputs, np.float32),
        }

    rng = np.random.default_rng(0)
    params, layers = {}, {}
    for part, inputs, outputs in (("actor", OBS_SIZE, 2 * ACTION_SIZE), ("critic", OBS_SIZE, 1)):
        params |= linear(f"{part}.0", inputs, HIDDEN) | linear(f"{part}.2", HIDDEN, HIDDEN)
        layers[part] = (
            ("linear", f"{part}.0.weight", f"{part}.0.bias"),
            ("tanh",),
            ("linear", f"{part}.2.weight", f"{part}.2.bias"),
            ("tanh",),
        )
        head = "pi" if part == "actor" else "vf"
        params |= linear(head, HIDDEN, outputs)
        layers[head] = (("linear", f"{head}.weight", f"{head}.bias"),)
    zeros = {name: np.zeros_like(value) for name, value in params.items()}
    rows = 4000
    batch = {
        "obs": rng.standard_normal((rows, OBS_SIZE), np.float32),
        "dist_inputs": 0.1 * rng.standard_normal((rows, 2 * ACTION_SIZE), np.float32),
        "actions": rng.standard_normal((rows, ACTION_SIZE), np.float32),
        "logp": rng.standard_normal(rows).astype(np.float32) - 10,
        "advantages": rng.standard_normal(rows).astype(np.float32),
        "value_targets": 50 * rng.standard_normal(rows).astype(np.float32),
        "vf_preds": rng.standard_normal(rows).astype(np.float32),
        "mask": np.ones(rows, bool),
    }
    plan = rng.integers(0, rows, (updates, MINIBATCH))
    hyper = {
        "lr": 5e-5,
        "clip_param": 0.3,
        "vf_clip_param": 10.0,
        "vf_loss_coeff": 0.62,
        "entropy_coeff": 0.00045,
        "kl_coeff": 1.0,
    }
    settings = {"window": 200, "vf_clip_mode": "ppo2", "use_kl": True, "adam": (0.9, 0.999, 1e-8)}
    critic = CriticProcess() if critic_process else None
    times = []
    for _ in range(repeats + 1):  # the first compiles
        start = time.perf_counter()
        jax_update.run_update(
            layers, params, zeros, zeros, 0.0, hyper, batch, plan, **settings, critic=critic
        )
        times.append(time.perf_counter() - start)
    if critic is not None:
        critic.close()
    return min(times[1:])


def side_by_side(variant: str, iterations: int) -> tuple[float, float]:
    """Env steps per second of `variant` alone, and of two processes of it at once
    (summed), each from its own run of this script."""
    import json
    import subprocess
    import sys

    command = [
        sys.executable,
        __file__,
        "--variants",
        variant,
        "--iterations",
        str(iterations),
        "--no-floor",
        "--json",
    ]

    def rate(output: str) -> float:
        row = json.loads(output.strip().splitlines()[-1])[variant]
        return row["steps"] / row["total"]

    alone = rate(subprocess.run(command, capture_output=True, text=True, check=True).stdout)
    pair = [subprocess.Popen(command, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    together = sum(rate(process.communicate()[0]) for process in pair)
    return alone, together


def drs_run(iterations: int) -> float:
    """Median seconds per iteration (time_this_iter_s, iterations 2 to `iterations`) of
    `drs run experiments/thesis.yaml --only exp6` itself: Tune, callbacks, loggers and
    checkpoints included."""
    import json
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as storage:
        drs = pathlib.Path(sys.executable).with_name("drs")
        subprocess.run(
            [
                str(drs),
                "run",
                "experiments/thesis.yaml",
                "--only",
                "exp6",
                "--stop-iters",
                str(iterations),
                "--storage",
                storage,
            ],
            check=True,
            capture_output=True,
        )
        (results,) = pathlib.Path(storage).glob("exp6/*/result.json")
        rows = [json.loads(line) for line in results.read_text().splitlines() if line.strip()]
    return statistics.median(row["time_this_iter_s"] for row in rows[1:])


def cpu_model() -> str:
    """The CPU's model name as Linux reports it (platform.processor() says only x86_64)."""
    cpuinfo = pathlib.Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--iterations", type=int, default=3, help="timed iterations per variant and round")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument(
        "--rounds", type=int, default=1, help="repeat the variants this many times (the machine drifts)"
    )
    parser.add_argument("--no-floor", action="store_true", help="skip the update-alone and PyTorch floors")
    parser.add_argument(
        "--side-by-side", action="store_true", help="also each fast variant of --variants twice at once"
    )
    parser.add_argument("--json", action="store_true", help="end with the results as one JSON line")
    parser.add_argument(
        "--drs-run", type=int, metavar="N", help="also time `drs run` of exp6 itself over N iterations"
    )
    args = parser.parse_args()

    import ray

    ray.init(num_cpus=3, include_dashboard=False, log_to_driver=False)
    register_env()
    rounds: list[dict[str, dict]] = []
    for _ in range(args.rounds):
        rounds.append({})
        for name in args.variants:
            rounds[-1][name] = row = measure(name, args.iterations)
            print(
                f"{name}: {row['total']:.1f} s/iteration (sampling {row['sampling']:.1f} s, "
                f"learner {row['learner']:.1f} s, {row['steps']:.0f} steps)",
                flush=True,
            )
    ray.shutdown()
    if args.json:
        import json

        print(json.dumps(rounds[-1]))
        return
    floors = {}
    if not args.no_floor:
        floors["JAX update alone (tuning/jax_update.py), in one process"] = jax_update_alone()
        floors["JAX update alone, the value half in its own process"] = jax_update_alone(critic_process=True)
        floors["plain-PyTorch learner floor"] = torch_floor()
    pairs = {
        name: side_by_side(name, args.iterations)
        for name in args.variants
        if args.side_by_side and name.startswith("fast")
    }
    through_drs = drs_run(args.drs_run) if args.drs_run else None
    first = args.variants[0]
    machine = cpu_model()
    when = time.strftime("%Y-%m-%d")
    print(f"\n{when}, {machine}, median of {args.iterations} iterations, {args.rounds} rounds")
    print(f"| variant | s / iteration | sampling | learner | {first} / variant, per round |")
    print("| --- | --- | --- | --- | --- |")
    for name in args.variants:
        rows = [measured[name] for measured in rounds]
        median = {
            key: statistics.median(row[key] for row in rows) for key in ("total", "sampling", "learner")
        }
        ratios = ", ".join(
            f"{measured[first]['total'] / measured[name]['total']:.2f}x" for measured in rounds
        )
        seconds = " | ".join(f"{median[key]:.1f}" for key in ("total", "sampling", "learner"))
        print(f"| {name} | {seconds} | {ratios} |")
    for name, seconds in floors.items():
        print(f"| {name} | | | {seconds:.2f} | |")
    if through_drs is not None:
        reference = statistics.median(measured[first]["total"] for measured in rounds)
        print(
            f"| drs run exp6 (median of iterations 2-{args.drs_run}) | {through_drs:.1f} | | "
            f"| {reference / through_drs:.2f}x (against the {first} median) |"
        )
    if pairs:
        fastest = max(pairs, key=lambda name: pairs[name][0])
        print(f"\n| layout | alone, env steps/s | two at once | two / one | two / {fastest} alone |")
        print("| --- | --- | --- | --- | --- |")
        for name, (alone, together) in pairs.items():
            print(
                f"| {name} | {alone:.0f} | {together:.0f} | {together / alone:.2f}x "
                f"| {together / pairs[fastest][0]:.2f}x |"
            )


if __name__ == "__main__":
    main()
