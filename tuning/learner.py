"""RLlib's PPO learner with less work per minibatch, same loss and same updates.

The appendix-A configuration makes 4000 Adam steps per iteration (4000 samples,
minibatches of 20, 20 epochs), so whatever RLlib does per minibatch beyond the arithmetic
is paid 4000 times. Profiling an iteration (benchmarks/train_speed.py, BENCHMARKS.md)
showed two such costs that this class removes without touching what is computed:

- RLlib checks every gradient tensor for NaN/inf twice per step, one `torch.isfinite`
  call and one Python bool per tensor (about 100,000 calls per iteration). Here one fused
  check covers all tensors; only if it finds a non-finite value does RLlib's own
  per-tensor handling run, so that case behaves exactly as before.
- torch's default Adam on CPU loops over the parameter tensors in Python; the fused
  implementation does the same update in one kernel (0.25 ms instead of 0.66 ms per step
  for these networks). Update rule and hyperparameters are Adam's; results differ from
  the loop only by floating-point rounding (tests/test_learner.py measures by how much).
- RLlib logs the batch's "off-policyness" (weight updates since the sampling weights) on
  every minibatch, with a window of 1 so only the last value is reported; within one
  update it is the same number for every minibatch, so it is logged once per update.

Selected per experiment with `learner: lean` (the default in experiments/thesis.yaml) or
`learner: rllib` (RLlib's PPOTorchLearner unchanged).
"""

from typing import Any

import torch
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner


class LeanPPOTorchLearner(PPOTorchLearner):
    _off_policyness_logged_at: int | None = None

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
