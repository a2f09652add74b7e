"""PPO's update on plain tensors, top to bottom as CleanRL's update reads: the value loss,
the clipped surrogate loss with the entropy and KL terms, the minibatches in RLlib's
order, and one Adam step of the whole loss as a pure function. tuning/learner.py runs it
inside RLlib (and tuning/jax_update.py computes the same in JAX, term for term).

**Value clipping.** `vf_clip_param` means two different things in the RLlib the thesis
ran (2021) and in Ray 2.x:

- `ppo2` (RLlib before ray PR #22171, February 2022; OpenAI baselines' PPO2): the value
  may move at most `vf_clip_param` away from the value the sampling weights predicted,
  loss = max((V - R)^2, (V_old + clip(V - V_old, -c, c) - R)^2). A sample far from its
  target still pulls the critic towards it until V has moved c.
- `ray` (Ray 2.x's PPOTorchLearner): the squared error is clamped at c, so a sample with
  |V - R| > sqrt(c) gives the critic no gradient at all.

Selected per experiment with `vf_clip:` (tuning/experiment.py, experiments/thesis.yaml).
"""

import math
from typing import Any

import numpy as np
import torch

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)
# The statistics ppo_loss returns, under the names RLlib's PPO learner logs them
# (tests/test_learner.py holds them to RLlib's constants), and the share of samples whose
# value gradient the clip cut.
POLICY_LOSS_KEY = "policy_loss"
VF_LOSS_KEY = "vf_loss"
VF_LOSS_UNCLIPPED_KEY = "vf_loss_unclipped"
ENTROPY_KEY = "entropy"
KL_KEY = "mean_kl_loss"
VF_CLIPPED_FRACTION_KEY = "vf_clipped_fraction"

Tensors = dict[str, torch.Tensor]


def value_loss(
    values: torch.Tensor, targets: torch.Tensor, old_values: torch.Tensor | None, clip: float, mode: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-sample value loss, unclipped squared error, and whether the clip cut the
    sample's gradient (see the module docstring for the two modes)."""
    squared_error = (values - targets) ** 2
    if mode == "ray":
        return torch.clamp(squared_error, 0, clip), squared_error, squared_error > clip
    moved = values - old_values
    clipped_error = (old_values + torch.clamp(moved, -clip, clip) - targets) ** 2
    # Cut where the clipped branch is the larger one outside the clip range; inside it
    # both branches are the same number up to rounding, which decides nothing.
    cut = (moved.abs() > clip) & (clipped_error > squared_error)
    return torch.maximum(squared_error, clipped_error), squared_error, cut


def ppo_loss(
    dist_inputs: torch.Tensor,
    values: torch.Tensor,
    batch: dict[str, torch.Tensor],
    *,
    clip_param: float,
    vf_clip_param: float,
    vf_clip_mode: str,
    vf_loss_coeff: float,
    entropy_coeff: torch.Tensor | float,
    kl_coeff: torch.Tensor | float | None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """RLlib's PPO loss (PPOTorchLearner.compute_loss_for_module) on plain tensors, with the
    value loss of `vf_clip_mode`: a diagonal Gaussian whose inputs are [mean, log std]
    (RLlib's TorchDiagGaussian), means over the rows where `batch["mask"]` (bool) is set.
    `kl_coeff` None: no KL term (RLlib's use_kl_loss False). Returns the total loss and the
    per-minibatch statistics RLlib logs, plus the share of samples the value clip cut."""
    mask = batch["mask"]
    valid = mask.sum()

    def mean(data: torch.Tensor) -> torch.Tensor:
        return torch.where(mask, data, 0.0).sum() / valid

    mean_now, log_std_now = dist_inputs.chunk(2, dim=-1)
    mean_then, log_std_then = batch["dist_inputs"].chunk(2, dim=-1)
    std_now, std_then = log_std_now.exp(), log_std_then.exp()
    log_std_now = std_now.log()  # as torch.distributions.Normal computes it from the scale
    logp = (-((batch["actions"] - mean_now) ** 2) / (2 * std_now**2) - log_std_now - LOG_SQRT_2PI).sum(-1)
    ratio = torch.exp(logp - batch["logp"])
    advantages = batch["advantages"]
    surrogate = torch.min(advantages * ratio, advantages * torch.clamp(ratio, 1 - clip_param, 1 + clip_param))
    entropy = (0.5 + LOG_SQRT_2PI + log_std_now).sum(-1)
    variance_ratio = (std_then / std_now) ** 2
    kl = 0.5 * (variance_ratio + ((mean_then - mean_now) / std_now) ** 2 - 1 - variance_ratio.log()).sum(-1)
    mean_kl = mean(kl)
    vf_loss, vf_unclipped, vf_cut = value_loss(
        values, batch["value_targets"], batch.get("vf_preds"), vf_clip_param, vf_clip_mode
    )
    total = mean(-surrogate + vf_loss_coeff * vf_loss - entropy_coeff * entropy)
    if kl_coeff is not None:
        total = total + kl_coeff * mean_kl
    stats = {
        POLICY_LOSS_KEY: -mean(surrogate),
        VF_LOSS_KEY: mean(vf_loss),
        VF_LOSS_UNCLIPPED_KEY: mean(vf_unclipped),
        ENTROPY_KEY: mean(entropy),
        KL_KEY: mean_kl,
        VF_CLIPPED_FRACTION_KEY: mean(vf_cut.float()),
    }
    return total, stats


def cyclic_minibatch_indices(
    rows: int, minibatch_size: int, num_minibatches: int, shuffle: bool
) -> np.ndarray:
    """Row indices (num_minibatches, minibatch_size) into the batch as it arrived, in the
    order RLlib's MiniBatchCyclicIterator draws them: consecutive slices of the current
    order; a slice that reaches the end continues at the start of a fresh
    `np.random.permutation` of the current order (SampleBatch.shuffle). Same draws from
    numpy's global generator, so the same minibatches."""
    if rows < 1 or minibatch_size < 1:
        raise ValueError(f"no minibatches from {rows} rows of size {minibatch_size}")
    order = np.arange(rows)
    start = 0
    plan = np.empty((num_minibatches, minibatch_size), dtype=np.int64)
    for index in range(num_minibatches):
        parts, needed, position = [], minibatch_size, start
        while position + needed >= rows:
            parts.append(order[position:])
            needed -= rows - position
            position = 0
            if shuffle:
                order = order[np.random.permutation(rows)]
        end = position + needed
        if end > position:
            parts.append(order[position:end])
        plan[index] = np.concatenate(parts)
        start = end
    return plan


def adam_update(
    params: Tensors,
    grads: Tensors,
    exp_avg: Tensors,
    exp_avg_sq: Tensors,
    step: torch.Tensor,
    lr: torch.Tensor,
    adam: tuple[float, float, float],
) -> tuple[Tensors, Tensors, Tensors]:
    """torch.optim.Adam's step (no weight decay, amsgrad or maximize) as a function: the
    new parameters and moments; `step` counts this step. Same formula as torch's, so the
    results differ from its fused kernel by rounding only (tests/test_learner.py)."""
    beta1, beta2, eps = adam
    step_size = lr / (1 - beta1**step)
    bias_correction2_sqrt = (1 - beta2**step).sqrt()
    new_params, new_exp_avg, new_exp_avg_sq = {}, {}, {}
    for name, param in params.items():
        grad = grads[name]
        new_exp_avg[name] = first = exp_avg[name].lerp(grad, 1 - beta1)
        new_exp_avg_sq[name] = second = exp_avg_sq[name] * beta2 + (1 - beta2) * grad * grad
        new_params[name] = param - step_size * first / (second.sqrt() / bias_correction2_sqrt + eps)
    return new_params, new_exp_avg, new_exp_avg_sq


def minibatch_step(
    network: torch.nn.Module,
    params: Tensors,
    exp_avg: Tensors,
    exp_avg_sq: Tensors,
    step: torch.Tensor,
    lr: torch.Tensor,
    minibatch: dict[str, Any],
    kl_coeff: Any,
    entropy_coeff: Any,
    *,
    loss_settings: dict[str, Any],
    adam: tuple[float, float, float],
) -> tuple:
    """One Adam step of ppo_loss on one minibatch, as a pure function of the parameters
    and Adam's moments (torch.func), so that torch.compile makes the forward, backward and
    update one graph. Non-finite gradients become finite as RLlib makes them
    (torch.nan_to_num, torch_skip_nan_gradients false). Returns the new parameters and
    moments, the total loss, the statistics and the values."""

    def loss_of(current: Tensors) -> tuple:
        dist_inputs, values = torch.func.functional_call(network, current, (minibatch["obs"],))
        total, stats = ppo_loss(
            dist_inputs, values, minibatch, kl_coeff=kl_coeff, entropy_coeff=entropy_coeff, **loss_settings
        )
        return total, (stats, values)

    grads, (total, (stats, values)) = torch.func.grad_and_value(loss_of, has_aux=True)(params)
    grads = {name: torch.nan_to_num(grad) for name, grad in grads.items()}
    new_params, new_exp_avg, new_exp_avg_sq = adam_update(params, grads, exp_avg, exp_avg_sq, step, lr, adam)
    return new_params, new_exp_avg, new_exp_avg_sq, total, stats, values
