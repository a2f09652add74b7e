"""RLlib's PPO learner with the thesis's value clipping and less work per minibatch.

**Value clipping.** `vf_clip_param` means two different things in the RLlib the thesis
ran (2021) and in Ray 2.x:

- `ppo2` (RLlib before ray PR #22171, February 2022; OpenAI baselines' PPO2): the value
  may move at most `vf_clip_param` away from the value the sampling weights predicted,
  loss = max((V - R)^2, (V_old + clip(V - V_old, -c, c) - R)^2). A sample far from its
  target still pulls the critic towards it until V has moved c.
- `ray` (Ray 2.x's PPOTorchLearner): the squared error is clamped at c, so a sample with
  |V - R| > sqrt(c) gives the critic no gradient at all.

`ppo2` needs V_old, which Ray 2.x's GAE connector computes and drops: `KeepValuePredictions`
puts it in the batch. Selected per experiment with `vf_clip:` (tuning/experiment.py, experiments/thesis.yaml).

**KL coefficient.** The thesis's RLlib adapted the KL coefficient once per iteration from the
KL averaged over the last epoch's minibatches; Ray 2.x reads the last minibatch's KL alone
(20 samples with appendix A's minibatch size), so the coefficient follows the noise of one
minibatch. This learner averages over the last epoch, as the thesis's RLlib did.

**Less work per minibatch** (the appendix-A configuration makes 4000 Adam steps per
iteration, so whatever RLlib does per minibatch beyond the arithmetic is paid 4000 times;
benchmarks/train_speed.py, BENCHMARKS.md), without changing what is computed:

- Its own minibatch loop (`_update_all_minibatches`): RLlib slices and concatenates a SampleBatch,
  builds distribution objects and logs metrics for every minibatch. Here the minibatches
  are gathered once per iteration as tensors, in exactly the order RLlib's
  MiniBatchCyclicIterator would draw them (same cycling, same `np.random` shuffles), and
  all the Adam steps run as one XLA program (tuning/jax_update.py,
  `learner_config_dict.jax_update`, default true where JAX is installed). Otherwise each
  Adam step is one function of the parameters and Adam's moments (`minibatch_step`: the
  same loss on the policy and value networks' layers, its gradients by torch.func,
  torch's Adam formula), `torch.compile`d into one graph
  (`learner_config_dict.compile_update`, default true; eager where compiling is
  impossible). Parameters and Adam's state go back into the module and torch's optimizer
  after the update, so checkpoints hold them as RLlib's would. It applies where the
  optimizer is a plain Adam stepped without RLlib's gradient clip, scaler, learning-rate
  schedule or skipping of non-finite steps (appendix A: none of them); elsewhere RLlib's
  own minibatch path runs. Non-finite gradients become finite as RLlib makes them
  (`torch.nan_to_num`). The reported losses are the last minibatch's, as RLlib's window
  of 1 reports them; RLlib's steps-trained counters (`num_module_steps_trained`, ...)
  count the batch once per update instead of once per minibatch.
- Where RLlib's minibatch path runs, one fused NaN/inf check covers all gradient tensors
  (RLlib makes one `torch.isfinite` call and one Python bool per tensor, twice per step);
  only if it finds a non-finite value does RLlib's own per-tensor handling run; and
  torch's Adam is the fused implementation (one kernel instead of a Python loop over the
  parameter tensors), which differs from the loop by floating-point rounding only.
- RLlib logs the batch's "off-policyness" on every minibatch with a window of 1; within one
  update it is the same number for every minibatch, so it is logged once per update.

Selected per experiment with `learner: lean` (the default) or `learner: rllib` (RLlib's
PPOTorchLearner unchanged, which only knows `vf_clip: ray`).
"""

import functools
import logging
import math
from collections import deque
from typing import Any, NamedTuple

import numpy as np
import torch
from ray.rllib.algorithms.ppo.ppo import (
    LEARNER_RESULTS_KL_KEY,
    LEARNER_RESULTS_VF_EXPLAINED_VAR_KEY,
    LEARNER_RESULTS_VF_LOSS_UNCLIPPED_KEY,
)
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.connectors.learner import GeneralAdvantageEstimation
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.learner import ENTROPY_KEY, POLICY_LOSS_KEY, VF_LOSS_KEY
from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.minibatch_utils import MiniBatchCyclicIterator
from ray.rllib.utils.torch_utils import explained_variance

from tuning import jax_update

VF_CLIP_KEY = "vf_clip"  # in config.learner_config_dict
VF_CLIPPED_FRACTION_KEY = "vf_clipped_fraction"  # share of samples whose value gradient is cut
KL_LAST_EPOCH_KEY = "mean_kl_loss_last_epoch"
VF_EXPLAINED_VAR_BATCH_KEY = "vf_explained_var_batch"
# In config.learner_config_dict: torch.compile the minibatch forward and loss (the default;
# about 20 s of compiling when a trial starts, eager where no compiler works).
COMPILE_KEY = "compile_update"
# In config.learner_config_dict: the whole update as one XLA program (tuning/jax_update.py;
# the default where JAX is installed), else one torch call per minibatch step.
JAX_KEY = "jax_update"
LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)

logger = logging.getLogger(__name__)


class KeepValuePredictions(GeneralAdvantageEstimation):
    """Ray's GAE connector, which also leaves the sampling weights' value predictions in
    the batch as `vf_preds` (V_old of the PPO2 value clip; the learner's weights are the
    sampling weights while the connector runs) and logs how much of the value targets'
    variance they explain over the whole batch (RLlib's `vf_explained_var` is the last
    minibatch's, 20 samples with appendix A)."""

    def __call__(self, *, rl_module: Any, batch: dict, metrics: Any = None, **kwargs: Any) -> dict:
        batch = super().__call__(rl_module=rl_module, batch=batch, metrics=metrics, **kwargs)
        with torch.no_grad():
            for module_id, module_batch in batch.items():
                module = rl_module[module_id]
                if not isinstance(module, ValueFunctionAPI):
                    continue
                module_batch[Columns.VF_PREDS] = values = module.compute_values(module_batch)
                if metrics is not None:
                    valid = module_batch.get(Columns.LOSS_MASK, torch.ones_like(values, dtype=torch.bool))
                    targets = module_batch[Postprocessing.VALUE_TARGETS]
                    metrics.log_value(
                        (module_id, VF_EXPLAINED_VAR_BATCH_KEY),
                        float(explained_variance(targets[valid], values[valid])),
                        window=1,
                    )
        return batch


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
        LEARNER_RESULTS_VF_LOSS_UNCLIPPED_KEY: mean(vf_unclipped),
        ENTROPY_KEY: mean(entropy),
        LEARNER_RESULTS_KL_KEY: mean_kl,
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


def _loss_inputs(batch: Any) -> dict[str, Any]:
    """ppo_loss's inputs from an RLlib train batch (the sampling-time distribution inputs,
    actions and log-probabilities; GAE's advantages and targets; V_old; the loss mask)."""
    advantages = batch[Postprocessing.ADVANTAGES]
    mask = (
        batch[Columns.LOSS_MASK]
        if Columns.LOSS_MASK in batch
        else torch.ones_like(advantages, dtype=torch.bool)
    )
    return {
        "dist_inputs": batch[Columns.ACTION_DIST_INPUTS],
        "actions": batch[Columns.ACTIONS],
        "logp": batch[Columns.ACTION_LOGP],
        "advantages": advantages,
        "value_targets": batch[Postprocessing.VALUE_TARGETS],
        "vf_preds": batch.get(Columns.VF_PREDS),
        "mask": mask.bool(),
    }


class ActorCritic(torch.nn.Module):
    """The layers of PPO's default module that the loss uses, sharing its parameters:
    obs -> (action distribution inputs, values), as forward_train and compute_values
    compute them."""

    def __init__(self, module: Any) -> None:
        super().__init__()
        self.actor, self.critic = module.encoder.actor_encoder.net, module.encoder.critic_encoder.net
        self.pi, self.vf = module.pi, module.vf

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.pi._forward(self.actor(obs)), self.vf._forward(self.critic(obs)).squeeze(-1)


Tensors = dict[str, torch.Tensor]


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
    network: ActorCritic,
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


def _adam_state(
    network: ActorCritic, optimizer: torch.optim.Adam
) -> tuple[Tensors, Tensors, Tensors, torch.Tensor]:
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


def _store_adam_state(
    network: ActorCritic,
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


class _Steps(NamedTuple):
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


KL_COEFF_STATE = "curr_kl_coeffs"  # in the learner's state: module id -> coefficient


class LeanPPOTorchLearner(PPOTorchLearner):
    _off_policyness_logged_at: int | None = None
    _planned_minibatches: tuple[int, int, bool] | None = None  # size, count, shuffle
    _minibatch_step: Any = None  # minibatch_step for this learner's module, possibly compiled
    _jax_layouts: dict  # module id -> its networks for tuning/jax_update.py, or None: the torch path

    @property
    def vf_clip_mode(self) -> str:
        return self.config.learner_config_dict.get(VF_CLIP_KEY, "ray")

    def build(self) -> None:
        super().build()
        self._networks: dict[str, ActorCritic] = {}  # per module: the layers minibatch_step uses
        self._jax_layouts = {}
        if self._learner_connector is not None:
            self._learner_connector.remove("GeneralAdvantageEstimation")
            self._learner_connector.append(
                KeepValuePredictions(gamma=self.config.gamma, lambda_=self.config.lambda_)
            )

    # The adaptive KL coefficient is part of what a checkpoint restores: Ray 2.61's PPO
    # learner leaves it out of its state, so every resume or --restore started again at
    # kl_coeff (1.0) where the run had adapted it (e.g. to 3.4 at exp6's iteration 420).
    def get_state(self, components: Any = None, *, not_components: Any = None, **kwargs: Any) -> dict:
        state = super().get_state(components, not_components=not_components, **kwargs)
        state[KL_COEFF_STATE] = {
            module_id: float(coefficient) for module_id, coefficient in self.curr_kl_coeffs_per_module.items()
        }
        return state

    def set_state(self, state: dict) -> None:
        super().set_state(state)
        for module_id, coefficient in state.get(KL_COEFF_STATE, {}).items():  # absent: older checkpoints
            self.curr_kl_coeffs_per_module[module_id].data.fill_(coefficient)

    def compute_loss_for_module(self, *, module_id: str, config: Any, batch: dict, fwd_out: dict) -> Any:
        """RLlib's path (one call per minibatch; `_update_all_minibatches` is the fast one):
        ppo_loss on RLlib's minibatch, the same metrics, the clipped share and the KL
        averaged over about the last epoch (its window)."""
        module = self.module[module_id].unwrapped()
        values = module.compute_values(batch, embeddings=fwd_out.get(Columns.EMBEDDINGS))
        kl_coeff, entropy_coeff = self._coefficients(module_id, config)
        total_loss, stats = ppo_loss(
            fwd_out[Columns.ACTION_DIST_INPUTS],
            values,
            _loss_inputs(batch),
            kl_coeff=kl_coeff,
            entropy_coeff=entropy_coeff,
            **self._loss_settings(config),
        )
        window = max(1, config.train_batch_size_per_learner // config.minibatch_size)
        self._log_loss_stats(module_id, stats, batch[Postprocessing.VALUE_TARGETS], values, window)
        return total_loss

    def _loss_settings(self, config: Any) -> dict[str, Any]:
        return {
            "clip_param": config.clip_param,
            "vf_clip_param": config.vf_clip_param,
            "vf_clip_mode": self.vf_clip_mode,
            "vf_loss_coeff": config.vf_loss_coeff,
        }

    def _coefficients(self, module_id: str, config: Any) -> tuple[Any, Any]:
        """The KL coefficient (None without the KL term) and the entropy coefficient now."""
        kl_coeff = self.curr_kl_coeffs_per_module[module_id] if config.use_kl_loss else None
        return kl_coeff, self.entropy_coeff_schedulers_per_module[module_id].get_current_value()

    def _log_loss_stats(
        self, module_id: str, stats: dict, targets: Any, values: Any, window: int, epoch_kl: Any = None
    ) -> None:
        """The last minibatch's losses (RLlib's window of 1), and over `window` minibatches
        the clipped share and the KL that adapts the KL coefficient (or that KL averaged
        already, `epoch_kl`)."""
        clipped = stats.pop(VF_CLIPPED_FRACTION_KEY)
        kl = stats[LEARNER_RESULTS_KL_KEY] if epoch_kl is None else epoch_kl
        stats[LEARNER_RESULTS_VF_EXPLAINED_VAR_KEY] = explained_variance(targets, values)
        self.metrics.log_dict(stats, key=module_id, window=1)
        self.metrics.log_dict(
            {VF_CLIPPED_FRACTION_KEY: clipped.detach(), KL_LAST_EPOCH_KEY: kl.detach()},
            key=module_id,
            window=window,
        )

    # --- The own minibatch loop ------------------------------------------------------
    def _create_iterator_if_necessary(self, **kwargs: Any) -> Any:
        """RLlib's minibatch iterator, or, where the own loop applies (one module, not
        recurrent, PPO's default actor-critic module), the whole batch once: `_update`
        then makes every minibatch step itself, in the iterator's order."""
        iterator = super()._create_iterator_if_necessary(**kwargs)
        if not isinstance(iterator, MiniBatchCyclicIterator) or not self._own_loop_applies(iterator._batch):
            return iterator
        self._planned_minibatches = (
            iterator._minibatch_size,
            iterator._num_total_minibatches,
            iterator._shuffle_batch_per_epoch,
        )
        return [iterator._batch]

    def _own_loop_applies(self, batch: Any) -> bool:
        if self.config.num_learners > 1 or len(batch.policy_batches) != 1:
            return False
        module_id = next(iter(batch.policy_batches))
        module = self.module[module_id].unwrapped()
        encoder = getattr(module, "encoder", None)
        if module.is_stateful() or not all(
            hasattr(part, name)
            for part, name in (
                (encoder, "actor_encoder"),
                (encoder, "critic_encoder"),
                (module, "pi"),
                (module, "vf"),
            )
        ):
            return False
        if module_id not in self._networks:
            self._networks[module_id] = ActorCritic(module)
        return self._plain_adam(module_id) is not None

    def _update(self, batch: dict) -> tuple:
        if self._planned_minibatches is None:
            return super()._update(batch)
        plan, self._planned_minibatches = self._planned_minibatches, None
        return self._update_all_minibatches(batch, *plan)

    def _update_all_minibatches(self, batch: dict, minibatch_size: int, count: int, shuffle: bool) -> tuple:
        """Every Adam step of one update in RLlib's minibatch order, as one XLA program
        (tuning/jax_update.py) or one `minibatch_step` call per step; the statistics RLlib
        would report (the last minibatch's; the clipped share and the KL over the last
        epoch)."""
        (module_id,) = batch
        module_batch = batch[module_id]
        config = self.config.get_config_for_module(module_id)
        self._compute_off_policyness(batch)
        rows = len(module_batch)
        plan = cyclic_minibatch_indices(rows, minibatch_size, count, shuffle)
        columns = {"obs": module_batch[Columns.OBS], **_loss_inputs(module_batch)}
        network, optimizer = self._networks[module_id], self._plain_adam(module_id)
        kl_coeff, entropy_coeff = self._coefficients(module_id, config)
        state = _adam_state(network, optimizer)
        lr = float(optimizer.param_groups[0]["lr"])
        window = max(1, min(count, -(-rows // minibatch_size)))  # about one epoch
        steps = self._jax_steps if self._jax_layers(module_id) is not None else self._torch_steps
        done = steps(module_id, config, optimizer, state, lr, columns, plan, window, kl_coeff, entropy_coeff)
        _store_adam_state(network, optimizer, done.params, done.exp_avg, done.exp_avg_sq, done.step)
        stats = dict(done.stats)
        stats[VF_CLIPPED_FRACTION_KEY], last_epoch_kl = done.window_means
        self._log_loss_stats(module_id, stats, done.targets, done.values, window=1, epoch_kl=last_epoch_kl)
        return {}, {module_id: done.total_loss}, {}

    def _torch_steps(
        self, module_id, config, optimizer, state, lr, columns, plan, window, kl_coeff, entropy_coeff
    ) -> _Steps:
        """The update as one `minibatch_step` call per Adam step (compiled or eager)."""
        plan = torch.from_numpy(plan)
        gathered = {name: None if value is None else value[plan] for name, value in columns.items()}
        step = self._minibatch_step_for(module_id, config, optimizer)
        params, exp_avg, exp_avg_sq, step_count = state
        lr = torch.tensor(lr)
        recent: deque[torch.Tensor] = deque(maxlen=window)  # (clipped share, KL) per step
        for index in range(len(plan)):
            minibatch = {name: None if value is None else value[index] for name, value in gathered.items()}
            step_count = step_count + 1
            params, exp_avg, exp_avg_sq, total_loss, stats, values = step(
                params, exp_avg, exp_avg_sq, step_count, lr, minibatch, kl_coeff, entropy_coeff
            )
            recent.append(torch.stack([stats[VF_CLIPPED_FRACTION_KEY], stats[LEARNER_RESULTS_KL_KEY]]))
        return _Steps(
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

    def _jax_steps(
        self, module_id, config, optimizer, state, lr, columns, plan, window, kl_coeff, entropy_coeff
    ) -> _Steps:
        """The update as one XLA program (tuning/jax_update.py), on the same numbers."""
        params, exp_avg, exp_avg_sq, step_count = state
        beta1, beta2 = optimizer.param_groups[0]["betas"]
        settings = self._loss_settings(config)
        hyper = {
            "lr": lr,
            "clip_param": settings["clip_param"],
            "vf_clip_param": settings["vf_clip_param"],
            "vf_loss_coeff": settings["vf_loss_coeff"],
            "entropy_coeff": float(entropy_coeff),
            "kl_coeff": 0.0 if kl_coeff is None else float(kl_coeff),
        }

        def host(tensors: Tensors) -> dict[str, np.ndarray]:
            return {name: tensor.detach().numpy() for name, tensor in tensors.items()}

        out = jax_update.run_update(
            self._jax_layers(module_id),
            host(params),
            host(exp_avg),
            host(exp_avg_sq),
            float(step_count),
            hyper,
            {name: None if value is None else value.numpy() for name, value in columns.items()},
            plan,
            window=window,
            vf_clip_mode=settings["vf_clip_mode"],
            use_kl=kl_coeff is not None,
            adam=(beta1, beta2, optimizer.param_groups[0]["eps"]),
        )

        def tensors(arrays: dict[str, np.ndarray]) -> Tensors:
            return {name: torch.from_numpy(array) for name, array in arrays.items()}

        stats = tensors(out["stats"])
        window_means = [out[f"{key}_window"] for key in (VF_CLIPPED_FRACTION_KEY, LEARNER_RESULTS_KL_KEY)]
        return _Steps(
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

    def _jax_layers(self, module_id: str) -> dict | None:
        """The module's networks as tuning/jax_update.py reads them, if the update runs
        there: `jax_update` true (the default), JAX installed, and only layers it knows."""
        if module_id in self._jax_layouts:
            return self._jax_layouts[module_id]
        layers = None
        if self.config.learner_config_dict.get(JAX_KEY, True):
            if not jax_update.available():
                logger.warning("JAX is not installed: the learner runs its torch update ('.[jax]')")
            else:
                try:
                    layers = jax_update.network_layers(self._networks[module_id])
                except jax_update.UnsupportedNetwork as error:
                    logger.warning("the learner runs its torch update: JAX does not know %s", error)
        self._jax_layouts[module_id] = layers
        return layers

    @property
    def update_program(self) -> str:
        """What ran the last update: "jax", "torch-compiled", "torch-eager", or "rllib"
        (RLlib's own minibatch path)."""
        if any(layers is not None for layers in self._jax_layouts.values()):
            return "jax"
        if self._minibatch_step is None:
            return "rllib"
        compiled = getattr(self._minibatch_step, "compiled", None) is not None
        return "torch-compiled" if compiled else "torch-eager"

    def _plain_adam(self, module_id: str) -> torch.optim.Adam | None:
        """The module's one optimizer, if `minibatch_step` can do its step: a plain Adam
        (as configure_optimizers_for_module makes it) over exactly the loss's layers,
        stepped without RLlib's gradient scaler, learning-rate schedule, gradient clip or
        skipping of non-finite steps."""
        names = self._module_optimizers.get(module_id, [])
        if len(names) != 1 or self._grad_scalers is not None or self._lr_scheduler_classes is not None:
            return None
        if self.config.grad_clip is not None or self.config.torch_skip_nan_gradients:
            return None
        optimizer = self.get_optimizer(module_id, names[0])
        group = optimizer.param_groups[0] if len(optimizer.param_groups) == 1 else {}
        plain = type(optimizer) is torch.optim.Adam and not any(
            group.get(flag, True) for flag in ("amsgrad", "maximize", "weight_decay")
        )
        network_params = {id(param) for param in self._networks[module_id].parameters()}
        return optimizer if plain and network_params == {id(param) for param in group["params"]} else None

    def _minibatch_step_for(self, module_id: str, config: Any, optimizer: torch.optim.Adam) -> Any:
        """minibatch_step for this module's layers, loss settings and Adam's constants;
        torch.compile'd unless `compile_update` is false (eager where compiling fails)."""
        if self._minibatch_step is not None:
            return self._minibatch_step
        beta1, beta2 = optimizer.param_groups[0]["betas"]
        step = functools.partial(
            minibatch_step,
            self._networks[module_id],
            loss_settings=self._loss_settings(config),
            adam=(beta1, beta2, optimizer.param_groups[0]["eps"]),
        )
        compiled = self.config.learner_config_dict.get(COMPILE_KEY, True)
        self._minibatch_step = _CompiledOrEager(step) if compiled else step
        return self._minibatch_step

    def _update_module_kl_coeff(self, *, module_id: str, config: Any, kl_loss: float) -> None:
        if (module_id, KL_LAST_EPOCH_KEY) in self.metrics:
            kl_loss = float(self.metrics.peek((module_id, KL_LAST_EPOCH_KEY)))
        super()._update_module_kl_coeff(module_id=module_id, config=config, kl_loss=kl_loss)

    def _compute_off_policyness(self, batch: dict) -> None:
        if self._off_policyness_logged_at != self._weights_seq_no:
            super()._compute_off_policyness(batch)
            self._off_policyness_logged_at = self._weights_seq_no

    def configure_optimizers_for_module(self, module_id: str, config: Any = None) -> None:
        params = self.get_parameters(self._module[module_id])
        self.register_optimizer(
            module_id=module_id,
            optimizer=torch.optim.Adam(params, fused=True),
            params=params,
            lr_or_lr_schedule=config.lr,
        )

    def apply_gradients(self, gradients_dict: dict) -> None:
        plain_step = self._grad_scalers is None and self._lr_scheduler_classes is None
        gradients = [grad for grad in gradients_dict.values() if grad is not None]
        if not plain_step or not gradients or not _all_finite(gradients):
            super().apply_gradients(gradients_dict)
            return
        for pid, grad in gradients_dict.items():
            self._params[pid].grad = grad
        for module_id, optimizer_names in self._module_optimizers.items():
            for optimizer_name in optimizer_names:
                self.get_optimizer(module_id, optimizer_name).step()


class _CompiledOrEager:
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


def _all_finite(tensors: list[torch.Tensor]) -> bool:
    """One check for all tensors: a NaN or inf anywhere makes its tensor's norm non-finite
    (a huge but finite gradient can overflow the norm: then RLlib's exact check runs)."""
    return bool(torch.isfinite(torch.stack(torch._foreach_norm(tensors))).all())
