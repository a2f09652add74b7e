"""The Adam steps of one update of tuning/learner.py's own minibatch loop, in RLlib's
minibatch order (`plan`): one `minibatch_step` call per step (tuning/ppo_update.py,
torch.compile'd or eager), or all of them as one XLA program (tuning/jax_update.py), on
the same numbers. Parameters and Adam's moments are read from where torch's optimizer
keeps them and written back there, so that checkpoints hold them as RLlib's would."""

import logging
from collections import deque
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import torch

from tuning import jax_update
from tuning.ppo_update import KL_KEY, VF_CLIPPED_FRACTION_KEY, Tensors

logger = logging.getLogger(__name__)
AdamState = tuple[Tensors, Tensors, Tensors, torch.Tensor]  # parameters, Adam's moments, step count


def adam_state(network: torch.nn.Module, optimizer: torch.optim.Adam) -> AdamState:
    """The parameters (detached) and Adam's moments and step count, where torch's Adam
    keeps them (zeros before the first step, as its own first step starts)."""
    params, exp_avg, exp_avg_sq, steps = {}, {}, {}, set()
    for name, param in network.named_parameters():
        state = optimizer.state[param]
        params[name] = param.detach()
        exp_avg[name] = state["exp_avg"] if state else torch.zeros_like(param)
        exp_avg_sq[name] = state["exp_avg_sq"] if state else torch.zeros_like(param)
        steps.add(float(state["step"]) if state else 0.0)
    if len(steps) != 1:  # all stepped together by this learner, always
        raise RuntimeError(f"Adam's parameters were stepped unequally: {sorted(steps)}")
    return params, exp_avg, exp_avg_sq, torch.tensor(steps.pop())


def store_adam_state(
    network: torch.nn.Module,
    optimizer: torch.optim.Adam,
    params: Tensors,
    exp_avg: Tensors,
    exp_avg_sq: Tensors,
    step: torch.Tensor,
) -> None:
    """Write the update's parameters and Adam's state back where the module, the
    optimizer and the checkpoints have them (torch's own state layout)."""
    with torch.no_grad():
        for name, param in network.named_parameters():
            param.copy_(params[name])
            optimizer.state[param] = {
                "step": torch.tensor(float(step), dtype=torch.float32),
                "exp_avg": exp_avg[name].clone(),
                "exp_avg_sq": exp_avg_sq[name].clone(),
            }


class Steps(NamedTuple):
    """What the Adam steps of one update leave: the parameters, Adam's moments and step
    count, the last minibatch's total loss, statistics, values and value targets, and the
    means of the share of samples the value clip cut and of the KL over the last
    `window` steps (`window_means`, in that order)."""

    params: Tensors
    exp_avg: Tensors
    exp_avg_sq: Tensors
    step: torch.Tensor
    total_loss: torch.Tensor
    stats: dict[str, torch.Tensor]
    window_means: torch.Tensor
    values: torch.Tensor
    targets: torch.Tensor


class Update(NamedTuple):
    """What one update's steps start from: Adam's state, the learning rate, the batch's
    columns, the minibatch plan (row indices, one row per step), how many of the last
    steps the reported means cover, and the KL (None: no KL term) and entropy
    coefficients."""

    state: AdamState
    lr: float
    columns: dict[str, Any]
    plan: np.ndarray
    window: int
    kl_coeff: Any
    entropy_coeff: Any


def torch_steps(step: Callable[..., tuple], update: Update) -> Steps:
    """The update as one `step` call per Adam step (`minibatch_step` with the loss
    settings bound, compiled or eager)."""
    plan = torch.from_numpy(update.plan)
    gathered = {name: None if value is None else value[plan] for name, value in update.columns.items()}
    params, exp_avg, exp_avg_sq, step_count = update.state
    lr, kl_coeff, entropy_coeff = torch.tensor(update.lr), update.kl_coeff, update.entropy_coeff
    recent: deque[torch.Tensor] = deque(maxlen=update.window)  # (clipped share, KL) per step
    for index in range(len(plan)):
        minibatch = {name: None if value is None else value[index] for name, value in gathered.items()}
        step_count = step_count + 1
        params, exp_avg, exp_avg_sq, total_loss, stats, values = step(
            params, exp_avg, exp_avg_sq, step_count, lr, minibatch, kl_coeff, entropy_coeff
        )
        recent.append(torch.stack([stats[VF_CLIPPED_FRACTION_KEY], stats[KL_KEY]]))
    return Steps(
        params,
        exp_avg,
        exp_avg_sq,
        step_count,
        total_loss,
        stats,
        torch.stack(list(recent)).mean(dim=0),
        values,
        minibatch["value_targets"],
    )


def jax_steps(
    layers: dict, settings: dict[str, Any], optimizer: torch.optim.Adam, update: Update, critic: Any = None
) -> Steps:
    """The update as XLA programs (tuning/jax_update.py) of the network `layers`, with the
    loss `settings` and Adam's constants from `optimizer`, on the same numbers; the value
    function's half in `critic` (a tuning.critic_process.CriticProcess) where given."""
    params, exp_avg, exp_avg_sq, step_count = update.state
    kl_coeff, entropy_coeff = update.kl_coeff, update.entropy_coeff
    beta1, beta2 = optimizer.param_groups[0]["betas"]
    hyper = {
        "lr": update.lr,
        "clip_param": settings["clip_param"],
        "vf_clip_param": settings["vf_clip_param"],
        "vf_loss_coeff": settings["vf_loss_coeff"],
        "entropy_coeff": float(entropy_coeff),
        "kl_coeff": 0.0 if kl_coeff is None else float(kl_coeff),
    }

    def host(tensors: Tensors) -> dict[str, np.ndarray]:
        return {name: tensor.detach().numpy() for name, tensor in tensors.items()}

    out = jax_update.run_update(
        layers,
        host(params),
        host(exp_avg),
        host(exp_avg_sq),
        float(step_count),
        hyper,
        {name: None if value is None else value.numpy() for name, value in update.columns.items()},
        update.plan,
        window=update.window,
        vf_clip_mode=settings["vf_clip_mode"],
        use_kl=kl_coeff is not None,
        adam=(beta1, beta2, optimizer.param_groups[0]["eps"]),
        critic=critic,
    )

    def tensors(arrays: dict[str, np.ndarray]) -> Tensors:
        return {name: torch.from_numpy(array) for name, array in arrays.items()}

    stats = tensors(out["stats"])
    window_means = [out[f"{key}_window"] for key in (VF_CLIPPED_FRACTION_KEY, KL_KEY)]
    return Steps(
        tensors(out["params"]),
        tensors(out["exp_avg"]),
        tensors(out["exp_avg_sq"]),
        torch.tensor(out["step"]),
        stats.pop("total_loss"),
        stats,
        torch.from_numpy(np.stack(window_means)),
        torch.from_numpy(out["values"]),
        torch.from_numpy(out["targets"]),
    )


class CompiledOrEager:
    """torch.compile(function), or the function itself if compiling fails on its first
    call (no working C++ compiler, an unsupported platform): same results, eager speed."""

    def __init__(self, function: Any) -> None:
        self.function, self.compiled = function, torch.compile(function, dynamic=False)

    def __call__(self, *args: Any) -> Any:
        if self.compiled is not None:
            try:
                return self.compiled(*args)
            except Exception as error:  # inductor raises many kinds (BackendCompilerFailed, OSError, ...)
                logger.warning("torch.compile of the minibatch update failed, running eagerly: %s", error)
                self.compiled = None
        return self.function(*args)
