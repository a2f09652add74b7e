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

- RLlib checks every gradient tensor for NaN/inf twice per step, one `torch.isfinite`
  call and one Python bool per tensor. Here one fused check covers all tensors; only if it
  finds a non-finite value does RLlib's own per-tensor handling run.
- torch's default Adam on CPU loops over the parameter tensors in Python; the fused
  implementation does the same update in one kernel. Results differ from the loop only by
  floating-point rounding (tests/test_learner.py measures by how much).
- RLlib logs the batch's "off-policyness" on every minibatch with a window of 1; within one
  update it is the same number for every minibatch, so it is logged once per update.

Selected per experiment with `learner: lean` (the default) or `learner: rllib` (RLlib's
PPOTorchLearner unchanged, which only knows `vf_clip: ray`).
"""

from typing import Any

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
from ray.rllib.utils.torch_utils import explained_variance

VF_CLIP_KEY = "vf_clip"  # in config.learner_config_dict
VF_CLIPPED_FRACTION_KEY = "vf_clipped_fraction"  # share of samples whose value gradient is cut
KL_LAST_EPOCH_KEY = "mean_kl_loss_last_epoch"
VF_EXPLAINED_VAR_BATCH_KEY = "vf_explained_var_batch"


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
    clipped_values = old_values + torch.clamp(values - old_values, -clip, clip)
    clipped_error = (clipped_values - targets) ** 2
    return torch.maximum(squared_error, clipped_error), squared_error, clipped_error > squared_error


class LeanPPOTorchLearner(PPOTorchLearner):
    _off_policyness_logged_at: int | None = None

    @property
    def vf_clip_mode(self) -> str:
        return self.config.learner_config_dict.get(VF_CLIP_KEY, "ray")

    def build(self) -> None:
        super().build()
        if self._learner_connector is not None:
            self._learner_connector.remove("GeneralAdvantageEstimation")
            self._learner_connector.append(
                KeepValuePredictions(gamma=self.config.gamma, lambda_=self.config.lambda_)
            )

    def compute_loss_for_module(self, *, module_id: str, config: Any, batch: dict, fwd_out: dict) -> Any:
        """PPOTorchLearner's loss with the value loss of `vf_clip` (same terms, same metrics,
        plus the clipped share and the KL averaged over the last epoch)."""
        module = self.module[module_id].unwrapped()
        if Columns.LOSS_MASK in batch:
            mask = batch[Columns.LOSS_MASK]
            num_valid = torch.sum(mask)

            def mean(data: torch.Tensor) -> torch.Tensor:
                return torch.sum(data[mask]) / num_valid

        else:
            mean = torch.mean

        current = module.get_train_action_dist_cls().from_logits(fwd_out[Columns.ACTION_DIST_INPUTS])
        previous = module.get_exploration_action_dist_cls().from_logits(batch[Columns.ACTION_DIST_INPUTS])
        ratio = torch.exp(current.logp(batch[Columns.ACTIONS]) - batch[Columns.ACTION_LOGP])
        advantages = batch[Postprocessing.ADVANTAGES]
        surrogate = torch.min(
            advantages * ratio, advantages * torch.clamp(ratio, 1 - config.clip_param, 1 + config.clip_param)
        )
        mean_kl = mean(previous.kl(current)) if config.use_kl_loss else torch.tensor(0.0)
        entropy = current.entropy()

        values = module.compute_values(batch, embeddings=fwd_out.get(Columns.EMBEDDINGS))
        targets = batch[Postprocessing.VALUE_TARGETS]
        vf_loss, vf_unclipped, vf_cut = value_loss(
            values, targets, batch.get(Columns.VF_PREDS), config.vf_clip_param, self.vf_clip_mode
        )
        entropy_coeff = self.entropy_coeff_schedulers_per_module[module_id].get_current_value()
        total_loss = mean(-surrogate + config.vf_loss_coeff * vf_loss - entropy_coeff * entropy)
        if config.use_kl_loss:
            total_loss += self.curr_kl_coeffs_per_module[module_id] * mean_kl

        self.metrics.log_dict(
            {
                POLICY_LOSS_KEY: -mean(surrogate),
                VF_LOSS_KEY: mean(vf_loss),
                LEARNER_RESULTS_VF_LOSS_UNCLIPPED_KEY: mean(vf_unclipped),
                LEARNER_RESULTS_VF_EXPLAINED_VAR_KEY: explained_variance(targets, values),
                ENTROPY_KEY: mean(entropy),
                LEARNER_RESULTS_KL_KEY: mean_kl,
            },
            key=module_id,
            window=1,
        )
        minibatches_per_epoch = max(1, config.train_batch_size_per_learner // config.minibatch_size)
        self.metrics.log_dict(
            {VF_CLIPPED_FRACTION_KEY: mean(vf_cut.float()), KL_LAST_EPOCH_KEY: mean_kl.detach()},
            key=module_id,
            window=minibatches_per_epoch,
        )
        return total_loss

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


def _all_finite(tensors: list[torch.Tensor]) -> bool:
    """One check for all tensors: a NaN or inf anywhere makes its tensor's norm non-finite
    (a huge but finite gradient can overflow the norm: then RLlib's exact check runs)."""
    return bool(torch.isfinite(torch.stack(torch._foreach_norm(tensors))).all())
