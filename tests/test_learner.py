"""The lean PPO learner learns what RLlib's PPO learner learns: with a fixed seed the first
iteration samples the same batch, reports the same losses, and ends with the same
weights up to floating-point rounding; NaN gradients are handled as RLlib handles them."""

import numpy as np
import pytest
import torch

from tuning import experiment
from tuning.learner import LeanPPOTorchLearner, _all_finite
from tuning.runner import build_ppo_config, register_env

SMALL = [
    "num_env_runners=0",
    "num_envs_per_env_runner=1",
    "train_batch_size=400",
    "rollout_fragment_length=400",
    "num_epochs=3",  # minibatch 20 as in appendix A: 60 Adam steps
    "_model_config.fcnet_hiddens=[64, 64]",
]
LOSSES = ("policy_loss", "vf_loss", "entropy", "mean_kl_loss", "total_loss")


def _first_iteration(learner: str) -> tuple[dict, dict, dict]:
    import ray

    entry = experiment.apply_overrides(
        experiment.load_file("experiments/thesis.yaml")["exp6"], [*SMALL, f"learner={learner}"]
    )
    register_env()
    algorithm = build_ppo_config(entry).build_algo()
    before = algorithm.get_module().state_dict()
    before = {name: tensor.clone() for name, tensor in before.items()}
    result = algorithm.train()
    after = {name: tensor.clone() for name, tensor in algorithm.get_module().state_dict().items()}
    assert type(algorithm.learner_group._learner).__name__ == (
        "LeanPPOTorchLearner" if learner == "lean" else "PPOTorchLearner"
    )
    algorithm.stop()
    ray.shutdown()
    return result, before, after


@pytest.fixture(scope="module")
def both_learners():
    return _first_iteration("rllib"), _first_iteration("lean")


def test_same_seed_same_initial_weights_and_sampled_batch(both_learners):
    (rllib, rllib_before, _), (lean, lean_before, _) = both_learners
    for name in rllib_before:
        torch.testing.assert_close(lean_before[name], rllib_before[name], rtol=0, atol=0)
    for key in ("episode_return_mean", "num_env_steps_sampled", "distance"):
        assert lean["env_runners"][key] == rllib["env_runners"][key], key


def test_first_iteration_losses_and_updated_weights_agree(both_learners):
    (rllib, rllib_before, rllib_after), (lean, _, lean_after) = both_learners
    rllib_losses, lean_losses = rllib["learners"]["default_policy"], lean["learners"]["default_policy"]
    for key in LOSSES:
        assert lean_losses[key] == pytest.approx(rllib_losses[key], rel=1e-4, abs=1e-6), key
    # The update moved the weights, and both learners moved them to the same place.
    moved = max(float((rllib_after[n] - rllib_before[n]).abs().max()) for n in rllib_after)
    disagreement = max(float((lean_after[n] - rllib_after[n]).abs().max()) for n in rllib_after)
    assert moved > 1e-4
    assert disagreement < 1e-3 * moved


def test_fused_finite_check_finds_nan_and_inf_in_any_tensor():
    tensors = [torch.ones(3, 4), torch.zeros(7)]
    assert _all_finite(tensors)
    for bad in (float("nan"), float("inf"), -float("inf")):
        broken = [tensors[0], tensors[1].clone()]
        broken[1][5] = bad
        assert not _all_finite(broken)


def test_nan_gradients_are_zeroed_as_rllib_does():
    """RLlib's rule (torch_skip_nan_gradients=False): non-finite gradients become zero and
    the step runs; the lean learner hands that case to RLlib's code."""
    import ray

    entry = experiment.apply_overrides(experiment.load_file("experiments/thesis.yaml")["exp6"], SMALL)
    register_env()
    algorithm = build_ppo_config(entry).build_algo()
    learner = algorithm.learner_group._learner
    assert isinstance(learner, LeanPPOTorchLearner)
    gradients = {pid: torch.full_like(param, 0.01) for pid, param in learner._params.items()}
    first = next(iter(gradients))
    gradients[first][0] = float("nan")
    learner.apply_gradients(gradients)
    assert all(bool(torch.isfinite(param).all()) for param in learner._params.values())
    assert not np.isnan(learner._params[first].grad.numpy()).any()
    algorithm.stop()
    ray.shutdown()
