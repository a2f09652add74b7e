"""One iteration's whole PPO update, every minibatch step, as two XLA programs (JAX): one
for the policy's network, one for the value function's (`HALVES`), which can run at once
in two processes (tuning/critic_process.py).

tuning/learner.py's own minibatch loop makes each of appendix A's 4000 Adam steps one call
from Python into a compiled torch graph; the calls, not the arithmetic, are most of its
time (BENCHMARKS.md). Here one `jax.lax.fori_loop` runs all the steps of a half inside one
program, which is compiled once per trial (and per padded batch shape) and called once
per iteration. The halves give the same parameters, Adam moments and values, bit for bit,
as the one program over both networks that they replace (session 20).

What it computes is what tuning/ppo_update.py's `minibatch_step` computes, step for step:
- the networks are read off the torch module (`network_layers`: linear layers, tanh or
  relu, the policy head's log-std clip), so the forward pass is the module's;
- `ppo_loss`: RLlib's PPO loss on a diagonal Gaussian over the rows the loss mask keeps,
  with the `ppo2` or `ray` value clip and the optional KL term;
- non-finite gradients made finite as RLlib makes them (`nan_to_num`);
- torch.optim.Adam's step formula (`adam_update`);
- the minibatches are the rows of `plan`, which the learner draws in RLlib's order.

The parameters and Adam's moments go in and come out as numpy arrays keyed by the torch
parameter names, so the module, torch's optimizer and the checkpoints hold them as before.

JAX is optional (`pip install -e '.[jax]'`, which `make` installs): without it, or for a
network this file cannot read, the learner runs its torch path.

Compiled programs are kept on disk (`_compilation_cache`, ~/.cache/drs/xla, or
$JAX_COMPILATION_CACHE_DIR), so a trial that starts again, a PBT member restored from a
donor or the next test compiles in about 1 s instead of 3-6 s.

XLA computes on one thread, as torch does here (one thread per Ray process): XLA_FLAGS
(tuning/cluster.py) keeps Eigen single-threaded, and `_one_thread_backend` sizes XLA's
own thread pools to one (they are sized by the CPUs the process may run on when the CPU
client starts). With a pool per core, the update took 1.7 s of wall time and 2.8 s of CPU
on two cores, and more wall time than on one thread beside a Ray trial (BENCHMARKS.md).
"""

import contextlib
import dataclasses
import functools
import importlib.util
import math
import os
from typing import Any, NamedTuple

import numpy as np

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)

# One layer of a network: ("linear", weight name, bias name), ("tanh",), ("relu",) or
# ("clip_log_std", bound); a network is a tuple of them.
Layer = tuple
Arrays = dict[str, np.ndarray]
# The settings of the loss that are numbers (traced: changing one does not recompile).
HYPERPARAMETERS = ("lr", "clip_param", "vf_clip_param", "vf_loss_coeff", "entropy_coeff", "kl_coeff")


class Half(NamedTuple):
    """One half of the update: its networks (encoder, head), the statistics its loss
    reports per step (RLlib's names), the one of them averaged over the last steps, and
    the batch columns its loss reads."""

    networks: tuple[str, str]
    statistics: tuple[str, ...]
    windowed: str
    columns: tuple[str, ...]


# The policy and the value function share no parameters, and nothing couples their
# gradients (no gradient clip over both, Adam per parameter): the policy's gradients come
# from the policy's terms of the loss alone, the value function's from the value term
# alone. So the update is two independent programs, which can run at once in two
# processes (tuning/critic_process.py).
HALVES = {
    "policy": Half(
        ("actor", "pi"),
        ("policy_loss", "entropy", "mean_kl_loss"),
        "mean_kl_loss",
        ("obs", "dist_inputs", "actions", "logp", "advantages", "mask"),
    ),
    "value": Half(
        ("critic", "vf"),
        ("vf_loss", "vf_loss_unclipped", "vf_clipped_fraction"),
        "vf_clipped_fraction",
        ("obs", "value_targets", "vf_preds", "mask"),
    ),
}
STATISTICS = (*HALVES["policy"].statistics, *HALVES["value"].statistics)
# The batch's rows and the plan's steps are padded to multiples of these: both change
# from iteration to iteration (episode ends add rows, and RLlib's iterator makes as many
# minibatches as the rows need), and every new shape would compile the program again
# (seconds each). The plan never indexes the padded rows, and the loop runs the real steps
# only (padding the plan costs memory, not time).
ROW_BUCKET, STEP_BUCKET = 1024, 2048


class UnsupportedNetwork(ValueError):
    """The torch module has a layer this file does not translate."""


def available() -> bool:
    """Whether JAX is installed (without importing it)."""
    return importlib.util.find_spec("jax") is not None


def network_layers(network: Any) -> dict[str, tuple[Layer, ...]]:
    """The four parts of tuning.learner.ActorCritic (actor and critic encoders, policy and
    value heads) as layer tuples, with the torch parameter names of ActorCritic. Raises
    UnsupportedNetwork for anything but Linear, Tanh, ReLU and RLlib's MLP wrappers."""
    return {part: tuple(_layers(getattr(network, part), part)) for part in ("actor", "critic", "pi", "vf")}


def _layers(module: Any, prefix: str) -> list[Layer]:
    import torch

    name = type(module).__name__
    if isinstance(module, torch.nn.Linear):
        if module.bias is None:
            raise UnsupportedNetwork(f"{prefix}: a linear layer without bias")
        return [("linear", f"{prefix}.weight", f"{prefix}.bias")]
    if isinstance(module, torch.nn.Tanh):
        return [("tanh",)]
    if isinstance(module, torch.nn.ReLU):
        return [("relu",)]
    if isinstance(module, torch.nn.Identity):
        return []
    if isinstance(module, torch.nn.Sequential):
        return [
            layer for key, child in module.named_children() for layer in _layers(child, f"{prefix}.{key}")
        ]
    if name == "TorchMLP":  # RLlib: forward is self.mlp(inputs)
        return _layers(module.mlp, f"{prefix}.mlp")
    if name == "TorchMLPHead":  # RLlib: self.net, then the log stds clamped if clip_log_std
        layers = _layers(module.net, f"{prefix}.net")
        if module.clip_log_std:
            layers.append(("clip_log_std", float(module.log_std_clip_param_const)))
        return layers
    raise UnsupportedNetwork(f"{prefix}: {name}")


@functools.cache
def _torch_tanh() -> Any:
    """tanh as torch computes it where it saturates, with torch's derivative 1 - y^2 of the
    output. XLA's tanh is exactly +-1 from |x| = 7.9 on, torch's only from 9.1 on: XLA gave
    a saturated unit no gradient at all where torch gives it 1e-7 to 5e-7, and a critic
    whose last hidden layer had saturated (tuning/learner.py's normc init phase) never
    came back (docs/fidelity.md). Within 1 ulp of torch's value for |x| >= 4, XLA's own
    (4 ulp) below."""
    import jax
    import jax.numpy as jnp

    @jax.custom_jvp
    def tanh(x: Any) -> Any:
        tail = jnp.sign(x) * (1 - 2 / (jnp.exp(2 * jnp.abs(x)) + 1))
        return jnp.where(jnp.abs(x) < 4.0, jnp.tanh(x), tail)

    @tanh.defjvp
    def _derivative(primals: tuple, tangents: tuple) -> tuple:
        (x,), (tangent,) = primals, tangents
        y = tanh(x)
        return y, (1 - y * y) * tangent

    return tanh


def _forward(jnp: Any, layers: tuple[Layer, ...], params: dict, x: Any) -> Any:
    for layer in layers:
        kind = layer[0]
        if kind == "linear":
            x = x @ params[layer[1]].T + params[layer[2]]
        elif kind == "tanh":
            x = _torch_tanh()(x)
        elif kind == "relu":
            x = jnp.maximum(x, 0.0)
        else:  # clip_log_std
            mean, log_std = jnp.split(x, 2, axis=-1)
            x = jnp.concatenate([mean, jnp.clip(log_std, -layer[1], layer[1])], axis=-1)
    return x


def policy_loss(jnp: Any, dist_inputs: Any, batch: dict, hyper: dict, use_kl: bool) -> tuple[Any, dict]:
    """The policy's terms of tuning.ppo_update.ppo_loss in jax.numpy, term for term (see
    there): the clipped surrogate, the entropy bonus and the KL term."""
    mean = _masked_mean(jnp, batch["mask"])
    mean_now, log_std_now = jnp.split(dist_inputs, 2, axis=-1)
    mean_then, log_std_then = jnp.split(batch["dist_inputs"], 2, axis=-1)
    std_now, std_then = jnp.exp(log_std_now), jnp.exp(log_std_then)
    log_std_now = jnp.log(std_now)
    logp = (-((batch["actions"] - mean_now) ** 2) / (2 * std_now**2) - log_std_now - LOG_SQRT_2PI).sum(-1)
    ratio = jnp.exp(logp - batch["logp"])
    advantages = batch["advantages"]
    clip = hyper["clip_param"]
    surrogate = jnp.minimum(advantages * ratio, advantages * jnp.clip(ratio, 1 - clip, 1 + clip))
    entropy = (0.5 + LOG_SQRT_2PI + log_std_now).sum(-1)
    variance_ratio = (std_then / std_now) ** 2
    kl = 0.5 * (variance_ratio + ((mean_then - mean_now) / std_now) ** 2 - 1 - jnp.log(variance_ratio)).sum(
        -1
    )
    mean_kl = mean(kl)
    total = mean(-surrogate - hyper["entropy_coeff"] * entropy)
    if use_kl:
        total = total + hyper["kl_coeff"] * mean_kl
    return total, {"policy_loss": -mean(surrogate), "entropy": mean(entropy), "mean_kl_loss": mean_kl}


def value_loss(jnp: Any, values: Any, batch: dict, hyper: dict, vf_clip_mode: str) -> tuple[Any, dict]:
    """The value function's term of tuning.ppo_update.ppo_loss in jax.numpy (see there),
    with the `ppo2` or `ray` value clip, weighted by vf_loss_coeff."""
    mean = _masked_mean(jnp, batch["mask"])
    targets, vf_clip = batch["value_targets"], hyper["vf_clip_param"]
    squared_error = (values - targets) ** 2
    if vf_clip_mode == "ray":
        vf_loss, vf_cut = jnp.clip(squared_error, 0, vf_clip), squared_error > vf_clip
    else:
        old = batch["vf_preds"]
        moved = values - old
        clipped_error = (old + jnp.clip(moved, -vf_clip, vf_clip) - targets) ** 2
        vf_cut = (jnp.abs(moved) > vf_clip) & (clipped_error > squared_error)
        vf_loss = jnp.maximum(squared_error, clipped_error)
    stats = {
        "vf_loss": mean(vf_loss),
        "vf_loss_unclipped": mean(squared_error),
        "vf_clipped_fraction": mean(vf_cut.astype(jnp.float32)),
    }
    return mean(hyper["vf_loss_coeff"] * vf_loss), stats


def _masked_mean(jnp: Any, mask: Any) -> Any:
    """The mean over the rows the loss mask keeps, as RLlib takes it."""
    valid = mask.sum()
    return lambda data: jnp.where(mask, data, 0.0).sum() / valid


def _one_thread_backend() -> None:
    """Start JAX's CPU client while this thread may run on one CPU only, so that XLA sizes
    its thread pools to one; then let this thread and the pools' threads run on every CPU
    again. Linux only (elsewhere the pools are per core); no effect once JAX has started."""
    import jax
    from jax._src import xla_bridge

    if not hasattr(os, "sched_setaffinity") or xla_bridge.backends_are_initialized():
        return
    cpus = os.sched_getaffinity(0)
    threads_before = set(os.listdir("/proc/self/task"))
    os.sched_setaffinity(0, {min(cpus)})
    try:
        jax.devices("cpu")
    finally:
        os.sched_setaffinity(0, cpus)
        for thread in set(os.listdir("/proc/self/task")) - threads_before:
            with contextlib.suppress(OSError):  # ended meanwhile
                os.sched_setaffinity(int(thread), cpus)


def _compilation_cache() -> None:
    """Keep compiled programs in $JAX_COMPILATION_CACHE_DIR, by default in the user's cache
    directory (a cache keyed by program, JAX version and CPU, so never stale)."""
    import jax

    from tuning.storage import cache_dir

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return  # JAX reads it itself
    jax.config.update("jax_compilation_cache_dir", str(cache_dir() / "xla"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)


@functools.cache
def _compiled_half(
    half: str, layers: tuple, vf_clip_mode: str, use_kl: bool, adam: tuple[float, float, float]
) -> Any:
    """The jitted update of one half for its networks' layout and the loss's static settings."""
    import jax
    import jax.numpy as jnp

    _one_thread_backend()
    _compilation_cache()
    parts = dict(layers)
    encoder, head = HALVES[half].networks
    windowed = HALVES[half].windowed
    beta1, beta2, eps = adam

    def loss_of(params: dict, minibatch: dict, hyper: dict) -> tuple:
        outputs = _forward(jnp, parts[head], params, _forward(jnp, parts[encoder], params, minibatch["obs"]))
        if half == "policy":
            total, stats = policy_loss(jnp, outputs, minibatch, hyper, use_kl)
            return total, (stats, None)
        total, stats = value_loss(jnp, outputs[..., 0], minibatch, hyper, vf_clip_mode)
        return total, (stats, outputs[..., 0])

    def adam_step(params: dict, grads: dict, exp_avg: dict, exp_avg_sq: dict, step: Any, lr: Any) -> tuple:
        step_size = lr / (1 - beta1**step)
        bias_correction2_sqrt = jnp.sqrt(1 - beta2**step)
        first = {n: exp_avg[n] + (1 - beta1) * (grads[n] - exp_avg[n]) for n in params}  # torch's lerp
        second = {n: exp_avg_sq[n] * beta2 + (1 - beta2) * grads[n] * grads[n] for n in params}
        new = {
            n: params[n] - step_size * first[n] / (jnp.sqrt(second[n]) / bias_correction2_sqrt + eps)
            for n in params
        }
        return new, first, second

    def update(
        params: dict,
        exp_avg: dict,
        exp_avg_sq: dict,
        step: Any,
        hyper: dict,
        batch: dict,
        plan: Any,
        steps: Any,
        window: Any,
    ) -> dict:
        def one_step(index: Any, carry: dict) -> dict:
            minibatch = {name: column[plan[index]] for name, column in batch.items()}
            (total, (stats, values)), grads = jax.value_and_grad(loss_of, has_aux=True)(
                carry["params"], minibatch, hyper
            )
            grads = {name: jnp.nan_to_num(grad) for name, grad in grads.items()}
            step = carry["step"] + 1
            params, exp_avg, exp_avg_sq = adam_step(
                carry["params"], grads, carry["exp_avg"], carry["exp_avg_sq"], step, hyper["lr"]
            )
            in_window = index >= steps - window
            out = {
                "params": params,
                "exp_avg": exp_avg,
                "exp_avg_sq": exp_avg_sq,
                "step": step,
                "stats": {**stats, "total_loss": total},
                "window_sum": carry["window_sum"] + jnp.where(in_window, stats[windowed], 0.0),
            }
            if half == "value":  # the last minibatch's, for the explained variance
                out["values"], out["targets"] = values, minibatch["value_targets"]
            return out

        # What the last step leaves (the loss's statistics, values, targets) and the sum
        # over the window ride in the loop's state: per-step outputs stacked by a scan
        # cost about as much as the update itself on XLA's CPU backend.
        start = {
            "params": params,
            "exp_avg": exp_avg,
            "exp_avg_sq": exp_avg_sq,
            "step": step,
            "stats": dict.fromkeys((*HALVES[half].statistics, "total_loss"), jnp.float32(0)),
            "window_sum": jnp.float32(0),
        }
        if half == "value":
            start["values"] = start["targets"] = jnp.zeros(plan.shape[1], jnp.float32)
        final = jax.lax.fori_loop(0, steps, one_step, start)
        final[f"{windowed}_window"] = final.pop("window_sum") / window
        return final

    return jax.jit(update)


@dataclasses.dataclass(frozen=True)
class UpdateJob:
    """One iteration's update as plain data (what tuning/critic_process.py receives): the
    networks, their parameters and Adam moments keyed by torch's names, the batch columns,
    the minibatch plan and the loss's settings. `half` is None for the whole update, or
    the half (`HALVES`) that `for_half` cut it down to."""

    layers: dict[str, tuple[Layer, ...]]
    params: Arrays
    exp_avg: Arrays
    exp_avg_sq: Arrays
    step: float
    hyper: dict[str, float]
    batch: Arrays
    plan: np.ndarray
    window: int
    vf_clip_mode: str
    use_kl: bool
    adam: tuple[float, float, float]
    half: str | None = None

    def for_half(self, half: str) -> "UpdateJob":
        """This job cut down to one half: its networks, their parameters and Adam moments,
        and the batch columns its loss reads (less to send to a process)."""
        layers = {part: self.layers[part] for part in HALVES[half].networks}
        names = [
            name for part in layers.values() for layer in part if layer[0] == "linear" for name in layer[1:]
        ]
        columns = [name for name in HALVES[half].columns if self.batch.get(name) is not None]
        if self.vf_clip_mode == "ray":  # the clip needs no old values
            columns = [name for name in columns if name != "vf_preds"]
        return dataclasses.replace(
            self,
            half=half,
            layers=layers,
            params={name: self.params[name] for name in names},
            exp_avg={name: self.exp_avg[name] for name in names},
            exp_avg_sq={name: self.exp_avg_sq[name] for name in names},
            batch={name: self.batch[name] for name in columns},
        )


def run_update(
    layers: dict[str, tuple[Layer, ...]],
    params: Arrays,
    exp_avg: Arrays,
    exp_avg_sq: Arrays,
    step: float,
    hyper: dict[str, float],
    batch: Arrays,
    plan: np.ndarray,
    *,
    window: int,
    vf_clip_mode: str,
    use_kl: bool,
    adam: tuple[float, float, float],
    critic: Any = None,
) -> dict[str, Any]:
    """Every minibatch step of `plan` (row indices, one row per Adam step) on `batch`: the
    policy's half here, the value function's in `critic` (a CriticProcess, at the same
    time) or here after it. Returns the new parameters, Adam moments and step count; the
    last step's total loss and statistics (`stats`), values and value targets; and the
    means of the share the value clip cut and of the KL over the last `window` steps."""
    window = max(1, min(window, len(plan)))
    whole = UpdateJob(
        layers,
        params,
        exp_avg,
        exp_avg_sq,
        step,
        hyper,
        batch,
        plan,
        window,
        vf_clip_mode,
        use_kl,
        tuple(adam),
    )
    jobs = {half: whole.for_half(half) for half in HALVES}
    started = critic is not None and critic.start(jobs["value"])
    policy = run_half(jobs["policy"])
    value = critic.finish() if started else run_half(jobs["value"])
    merged = {key: {**policy[key], **value[key]} for key in ("params", "exp_avg", "exp_avg_sq", "stats")}
    merged["stats"]["total_loss"] = np.array(policy["stats"]["total_loss"] + value["stats"]["total_loss"])
    return {**value, **policy, **merged}


def run_half(job: UpdateJob) -> dict[str, Any]:
    """Every minibatch step of one half (`UpdateJob.for_half`) as one program; its outputs
    as numpy arrays."""
    import jax.numpy as jnp

    update = _compiled_half(
        job.half, tuple(sorted(job.layers.items())), job.vf_clip_mode, job.use_kl, job.adam
    )
    numbers = {name: jnp.float32(job.hyper.get(name, 0.0)) for name in HYPERPARAMETERS}
    final = update(
        job.params,
        job.exp_avg,
        job.exp_avg_sq,
        jnp.float32(job.step),
        numbers,
        {name: jnp.asarray(_padded(array, ROW_BUCKET)) for name, array in job.batch.items()},
        jnp.asarray(_padded(job.plan, STEP_BUCKET), dtype=jnp.int32),
        jnp.int32(len(job.plan)),
        jnp.int32(job.window),
    )
    return {
        name: {key: np.array(array) for key, array in value.items()}
        if isinstance(value, dict)
        else np.array(value)
        for name, value in final.items()
    }


def _padded(array: np.ndarray, multiple: int) -> np.ndarray:
    """`array` with zero rows appended up to a multiple of `multiple` rows."""
    padding = -len(array) % multiple
    return np.pad(array, [(0, padding)] + [(0, 0)] * (array.ndim - 1)) if padding else array
