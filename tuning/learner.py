"""RLlib's PPO learner with the thesis's value clipping and less work per minibatch: the
adapter between RLlib and the PPO update of tuning/ppo_update.py (its loss, its value
clipping modes and its Adam step), the one file that knows RLlib's learner internals.

**Value clipping.** `vf_clip: ppo2` (tuning/ppo_update.py) needs V_old, which Ray 2.x's
GAE connector computes and drops: `KeepValuePredictions` puts it in the batch.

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
  all the Adam steps run as XLA programs (tuning/jax_update.py,
  `learner_config_dict.jax_update`, default true where JAX is installed), the value
  function's at the same time as the policy's in a second process
  (tuning/critic_process.py, `learner_config_dict.critic_process`, default true). Otherwise each
  Adam step is one function of the parameters and Adam's moments (`minibatch_step`: the
  same loss on the policy and value networks' layers, its gradients by torch.func,
  torch's Adam formula), `torch.compile`d into one graph
  (`learner_config_dict.compile_update`, default true; eager where compiling is
  impossible; tuning/update_steps.py). Parameters and Adam's state go back into the module
  and torch's optimizer after the update, so checkpoints hold them as RLlib's would. It applies where the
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
from typing import Any

import torch
from ray.rllib.algorithms.ppo.ppo import LEARNER_RESULTS_VF_EXPLAINED_VAR_KEY
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.connectors.learner import GeneralAdvantageEstimation
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.minibatch_utils import MiniBatchCyclicIterator
from ray.rllib.utils.torch_utils import explained_variance

from tuning import jax_update, update_steps
from tuning.critic_process import CriticProcess
from tuning.ppo_update import (
    KL_KEY,
    VF_CLIPPED_FRACTION_KEY,
    cyclic_minibatch_indices,
    minibatch_step,
    ppo_loss,
)

VF_CLIP_KEY = "vf_clip"  # in config.learner_config_dict
KL_LAST_EPOCH_KEY = "mean_kl_loss_last_epoch"
VF_EXPLAINED_VAR_BATCH_KEY = "vf_explained_var_batch"
# In config.learner_config_dict: torch.compile the minibatch forward and loss (the default;
# about 20 s of compiling when a trial starts, eager where no compiler works).
COMPILE_KEY = "compile_update"
# In config.learner_config_dict: the whole update as one XLA program (tuning/jax_update.py;
# the default where JAX is installed), else one torch call per minibatch step.
JAX_KEY = "jax_update"
# In config.learner_config_dict: the JAX update's value-function half in a second process,
# at the same time as the policy's half here (tuning/critic_process.py; the default).
CRITIC_PROCESS_KEY = "critic_process"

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


KL_COEFF_STATE = "curr_kl_coeffs"  # in the learner's state: module id -> coefficient


class LeanPPOTorchLearner(PPOTorchLearner):
    _off_policyness_logged_at: int | None = None
    _planned_minibatches: tuple[int, int, bool] | None = None  # size, count, shuffle
    _minibatch_step: Any = None  # minibatch_step for this learner's module, possibly compiled
    _jax_layouts: dict  # module id -> its networks for tuning/jax_update.py, or None: the torch path
    _critic_process: CriticProcess | None = None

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
        kl = stats[KL_KEY] if epoch_kl is None else epoch_kl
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
        state = update_steps.adam_state(network, optimizer)
        lr = float(optimizer.param_groups[0]["lr"])
        window = max(1, min(count, -(-rows // minibatch_size)))  # about one epoch
        update = update_steps.Update(state, lr, columns, plan, window, kl_coeff, entropy_coeff)
        layers = self._jax_layers(module_id)
        if layers is not None:
            done = update_steps.jax_steps(
                layers, self._loss_settings(config), optimizer, update, critic=self._critic()
            )
        else:
            done = update_steps.torch_steps(self._minibatch_step_for(module_id, config, optimizer), update)
        update_steps.store_adam_state(
            network, optimizer, done.params, done.exp_avg, done.exp_avg_sq, done.step
        )
        stats = dict(done.stats)
        stats[VF_CLIPPED_FRACTION_KEY], last_epoch_kl = done.window_means
        self._log_loss_stats(module_id, stats, done.targets, done.values, window=1, epoch_kl=last_epoch_kl)
        return {}, {module_id: done.total_loss}, {}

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

    def _critic(self) -> CriticProcess | None:
        """The process for the value function's half of the JAX update, unless
        `critic_process` is false (started with the first update)."""
        if self._critic_process is None and self.config.learner_config_dict.get(CRITIC_PROCESS_KEY, True):
            self._critic_process = CriticProcess()
        return self._critic_process

    @property
    def update_program(self) -> str:
        """What ran the last update: "jax+critic-process" (the value function's half in its
        own process), "jax", "torch-compiled", "torch-eager", or "rllib" (RLlib's own
        minibatch path)."""
        if any(layers is not None for layers in self._jax_layouts.values()):
            critic = self._critic_process
            return "jax+critic-process" if critic is not None and not critic.failed else "jax"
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
        self._minibatch_step = update_steps.CompiledOrEager(step) if compiled else step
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


def _all_finite(tensors: list[torch.Tensor]) -> bool:
    """One check for all tensors: a NaN or inf anywhere makes its tensor's norm non-finite
    (a huge but finite gradient can overflow the norm: then RLlib's exact check runs)."""
    return bool(torch.isfinite(torch.stack(torch._foreach_norm(tensors))).all())
