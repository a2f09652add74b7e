"""The lean PPO learner: with Ray 2.x's value clamp (`vf_clip: ray`) it learns what RLlib's
PPO learner learns (with a fixed seed the first iteration samples the same batch, reports
the same losses, and ends with the same weights up to floating-point rounding); with the
thesis's PPO2 value clip (`vf_clip: ppo2`) the critic keeps a gradient at any error size,
but moves at most vf_clip_param from the sampled value; NaN gradients are handled as
RLlib handles them; `model_init: normc` starts from RLlib 2021's weights."""

import contextlib
from collections.abc import Iterator

import numpy as np
import pytest
import torch

from tuning import experiment, experiment_file
from tuning import learner as learner_module
from tuning.callbacks import COMPILED_PROGRAMS
from tuning.learner import LeanPPOTorchLearner, _all_finite
from tuning.model import normc_
from tuning.ppo_update import value_loss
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


@pytest.fixture(scope="module", autouse=True)
def one_ray_session() -> Iterator[None]:
    """The algorithms built here start Ray at their first use of it (none has a remote
    actor: no env runners, a local learner); one session serves them all, where a
    ray.shutdown after each cost a new start, seconds, at the next."""
    yield
    import ray

    ray.shutdown()


@contextlib.contextmanager
def _minibatch_plans() -> Iterator[list]:
    """The minibatch plans (row indices) the lean learner's updates make meanwhile."""
    plans: list = []
    planned = learner_module.cyclic_minibatch_indices
    learner_module.cyclic_minibatch_indices = lambda *args: plans.append(planned(*args)) or plans[-1]
    try:
        yield plans
    finally:
        learner_module.cyclic_minibatch_indices = planned


def _first_iteration(
    learner: str,
    vf_clip: str = "ray",
    compile_update: bool = False,
    extra: tuple[str, ...] = (),
    jax: bool = True,
) -> tuple[dict, dict, dict]:
    entry = experiment_file.apply_overrides(
        experiment_file.load_file("experiments/thesis.yaml")["exp6"],
        [
            *SMALL,
            f"learner={learner}",
            f"vf_clip={vf_clip}",
            f"learner_config_dict.compile_update={str(compile_update).lower()}",
            f"learner_config_dict.jax_update={str(jax).lower()}",
            *extra,
        ],
    )
    register_env()
    algorithm = build_ppo_config(experiment.Experiment.from_entry("exp6", entry)).build_algo()
    module = algorithm.learner_group._learner.module["default_policy"]  # the critic too, not inference-only
    before = {name: tensor.detach().clone() for name, tensor in module.state_dict().items()}
    with _minibatch_plans() as plans:
        result = algorithm.train()
    result["minibatches"] = sum(len(plan) for plan in plans)
    after = {name: tensor.detach().clone() for name, tensor in module.state_dict().items()}
    assert type(algorithm.learner_group._learner).__name__ == (
        "LeanPPOTorchLearner" if learner == "lean" else "PPOTorchLearner"
    )
    if learner == "lean":  # did the update run the learner's own minibatch steps, and how?
        result["update_program"] = algorithm.learner_group._learner.update_program
        result["own_step"] = result["update_program"] != "rllib"
        result["compiled"] = result["update_program"] in COMPILED_PROGRAMS
        (optimizer,) = algorithm.learner_group._learner._named_optimizers.values()
        result["adam_steps"] = {float(state["step"]) for state in optimizer.state.values()}
    algorithm.stop()
    return result, before, after


NETWORKS = {  # the learner's module: RLlib's default actor-critic, no shared layers
    "actor": ("encoder.actor_encoder.", "pi."),
    "critic": ("encoder.critic_encoder.", "vf."),
}


def _assert_same_weights(before: dict, after_a: dict, after_b: dict, relative: float) -> dict[str, float]:
    """The two updates left each network at most `relative` of its largest move apart: the
    actor and the critic apart, so that neither hides under the other's larger steps (a
    network that did not move must not have moved in either). Returns each one's move."""
    moves = {}
    for network, prefixes in NETWORKS.items():
        names = [n for n in after_a if n.startswith(prefixes) and "log_std" not in n]
        assert names, f"no {network} weights in the learner's module"
        moves[network] = max(float((after_a[n] - before[n]).abs().max()) for n in names)
        disagreement = max(float((after_b[n] - after_a[n]).abs().max()) for n in names)
        assert disagreement <= relative * moves[network], (network, disagreement, moves[network])
    return moves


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
    # the update as XLA programs, the value function's in its own process, not RLlib's path
    assert lean["update_program"] == "jax+critic-process"
    # Every minibatch of the plan was an Adam step (about 400 samples / 20 x 3 epochs), and
    # torch's Adam state, which checkpoints save, counts them.
    assert lean["adam_steps"] == {float(lean["minibatches"])} and 60 <= lean["minibatches"] <= 70
    rllib_losses, lean_losses = rllib["learners"]["default_policy"], lean["learners"]["default_policy"]
    for key in LOSSES:
        assert lean_losses[key] == pytest.approx(rllib_losses[key], rel=1e-4, abs=1e-6), key
    # The update moved the weights, and both learners moved them to the same place. (Ray's
    # clamp of the value loss at vf_clip_param stops the critic while its error is large.)
    moves = _assert_same_weights(rllib_before, rllib_after, lean_after, relative=1e-3)
    assert moves["actor"] > 1e-4 and moves["critic"] == 0.0


def test_adam_update_is_torchs_adam_up_to_rounding():
    from tuning.ppo_update import adam_update

    generator = torch.Generator().manual_seed(0)
    params = {"w": torch.randn(16, 8, generator=generator), "b": torch.randn(8, generator=generator)}
    reference = {name: torch.nn.Parameter(value.clone()) for name, value in params.items()}
    optimizer = torch.optim.Adam(reference.values(), lr=5e-5, fused=True)
    exp_avg = {name: torch.zeros_like(value) for name, value in params.items()}
    exp_avg_sq = {name: torch.zeros_like(value) for name, value in params.items()}
    beta1, beta2 = optimizer.param_groups[0]["betas"]
    adam = (beta1, beta2, optimizer.param_groups[0]["eps"])
    for step in range(1, 8):
        grads = {name: torch.randn(value.shape, generator=generator) for name, value in params.items()}
        if step == 3:  # RLlib's rule for non-finite gradients, in both
            grads["w"][0, 0], grads["b"][1] = float("nan"), float("inf")
            grads = {name: torch.nan_to_num(grad) for name, grad in grads.items()}
        for name, param in reference.items():
            param.grad = grads[name].clone()
        optimizer.step()
        params, exp_avg, exp_avg_sq = adam_update(
            params, grads, exp_avg, exp_avg_sq, torch.tensor(float(step)), torch.tensor(5e-5), adam
        )
        for name, param in reference.items():
            torch.testing.assert_close(params[name], param.detach(), rtol=1e-6, atol=1e-7)
            torch.testing.assert_close(exp_avg[name], optimizer.state[param]["exp_avg"], rtol=1e-6, atol=0)
    assert all(bool(torch.isfinite(value).all()) for value in params.values())


def test_a_gradient_clip_runs_rllibs_own_minibatch_path():
    """The own step does torch's plain Adam step; with grad_clip (not in appendix A) RLlib's
    path clips and steps instead."""
    result, before, after = _first_iteration("lean", extra=("grad_clip=0.5",))
    assert not result["own_step"]
    assert max(float((after[n] - before[n]).abs().max()) for n in after) > 1e-4  # it trained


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
    entry = experiment_file.apply_overrides(
        experiment_file.load_file("experiments/thesis.yaml")["exp6"], SMALL
    )
    register_env()
    algorithm = build_ppo_config(experiment.Experiment.from_entry("exp6", entry)).build_algo()
    learner = algorithm.learner_group._learner
    assert isinstance(learner, LeanPPOTorchLearner)
    gradients = {pid: torch.full_like(param, 0.01) for pid, param in learner._params.items()}
    first = next(iter(gradients))
    gradients[first][0] = float("nan")
    learner.apply_gradients(gradients)
    assert all(bool(torch.isfinite(param).all()) for param in learner._params.values())
    assert not np.isnan(learner._params[first].grad.numpy()).any()
    algorithm.stop()


# --- Value clipping --------------------------------------------------------------------
def _value_gradient(mode: str, value: float, target: float, old_value: float, clip: float = 10.0) -> float:
    values = torch.tensor([value], requires_grad=True)
    loss, _, _ = value_loss(values, torch.tensor([target]), torch.tensor([old_value]), clip, mode)
    loss.sum().backward()
    return float(values.grad[0])


def test_a_large_value_error_still_trains_the_critic_with_ppo2_not_with_rays_clamp():
    # |target - V| = 100 > sqrt(10): Ray 2.x's clamp gives no gradient, PPO2 pulls V towards R.
    assert _value_gradient("ray", value=0.0, target=-100.0, old_value=0.0) == 0.0
    assert _value_gradient("ppo2", value=0.0, target=-100.0, old_value=0.0) == pytest.approx(200.0)


def test_ppo2_bounds_the_move_from_the_sampled_value():
    # V has moved 12 > vf_clip_param = 10 from V_old towards the target: no further pull.
    assert _value_gradient("ppo2", value=-12.0, target=-100.0, old_value=0.0) == 0.0
    # ... but within the bound, and when moving back, the squared error's gradient.
    assert _value_gradient("ppo2", value=-8.0, target=-100.0, old_value=0.0) == pytest.approx(184.0)
    assert _value_gradient("ppo2", value=12.0, target=-100.0, old_value=0.0) == pytest.approx(224.0)


def test_value_loss_reports_which_samples_the_clip_cut():
    values, targets, old = (
        torch.tensor([0.0, -12.0, 1.0]),
        torch.tensor([-100.0, -100.0, 0.0]),
        torch.zeros(3),
    )
    _, squared, cut = value_loss(values, targets, old, 10.0, "ppo2")
    assert cut.tolist() == [False, True, False]
    torch.testing.assert_close(squared, (values - targets) ** 2)
    _, _, cut = value_loss(values, targets, old, 10.0, "ray")
    assert cut.tolist() == [True, True, False]


def test_ppo2_iteration_reports_clipping_and_batch_explained_variance():
    result, _, _ = _first_iteration("lean", vf_clip="ppo2")
    learner = result["learners"]["default_policy"]
    assert 0.0 <= learner["vf_clipped_fraction"] <= 1.0
    assert -1e6 < learner["vf_explained_var_batch"] <= 1.0
    assert np.isfinite(learner["mean_kl_loss_last_epoch"])
    # Adapted from the last epoch's mean KL, as the thesis's RLlib did (initial coeff 1.0).
    kl, coeff = learner["mean_kl_loss_last_epoch"], learner["curr_kl_coeff"]
    assert coeff == (1.5 if kl > 0.02 else 0.5 if kl < 0.005 else 1.0)


# --- Initial weights -------------------------------------------------------------------
def test_normc_rows_have_the_requested_norm():
    weight = normc_(torch.empty(16, 256), std=0.01)
    torch.testing.assert_close(weight.norm(dim=1), torch.full((16,), 0.01))


@pytest.mark.parametrize("model_init", ["normc", "torch"])
def test_model_init_selects_rllib_2021_or_torch_weights(model_init):
    from envs import QuadrupedWalker

    entry = experiment_file.apply_overrides(
        experiment_file.load_file("experiments/thesis.yaml")["exp6"], [f"model_init={model_init}"]
    )
    module = (
        build_ppo_config(experiment.Experiment.from_entry("exp6", entry))
        .get_multi_rl_module_spec(env=QuadrupedWalker())
        .build()["default_policy"]
    )
    weights = dict(module.named_parameters())
    head_norms = weights["vf.net.mlp.0.weight"].norm(dim=1)
    hidden_norms = weights["encoder.critic_encoder.net.mlp.0.weight"].norm(dim=1)
    if model_init == "normc":
        torch.testing.assert_close(head_norms, torch.full_like(head_norms, 0.01))
        torch.testing.assert_close(hidden_norms, torch.full_like(hidden_norms, 1.0))
        assert all(float(p.abs().max()) == 0.0 for n, p in weights.items() if n.endswith("bias"))
    else:  # torch's default: U(-1/sqrt(fan_in), 1/sqrt(fan_in)), rows of norm ~0.58, biases too
        assert float(hidden_norms.mean()) == pytest.approx(1 / np.sqrt(3), rel=0.1)
        assert float(weights["vf.net.mlp.0.bias"].abs().max()) > 0.0


# --- Compiled update -------------------------------------------------------------------
def _assert_same_update(first: tuple, second: tuple, relative: float) -> None:
    (result_a, before_a, after_a), (result_b, before_b, after_b) = first, second
    for name in before_a:
        torch.testing.assert_close(before_a[name], before_b[name], rtol=0, atol=0)
    losses_a, losses_b = result_a["learners"]["default_policy"], result_b["learners"]["default_policy"]
    for key in LOSSES:
        assert losses_b[key] == pytest.approx(losses_a[key], rel=1e-4, abs=1e-6), key
    moves = _assert_same_weights(before_a, after_a, after_b, relative)
    assert min(moves.values()) > 1e-4, moves  # with PPO2's clip the critic trains as well


@pytest.fixture(scope="module")
def eager_ppo2():
    eager = _first_iteration("lean", vf_clip="ppo2", compile_update=False, jax=False)
    assert eager[0]["update_program"] == "torch-eager"
    return eager


@pytest.fixture(scope="module")
def jax_ppo2():
    whole = _first_iteration("lean", vf_clip="ppo2")
    assert whole[0]["update_program"] == "jax+critic-process"
    return whole


def test_the_value_half_updates_in_its_own_process_as_in_the_learners_bit_for_bit(jax_ppo2):
    alone = _first_iteration("lean", vf_clip="ppo2", extra=("learner_config_dict.critic_process=false",))
    assert alone[0]["update_program"] == "jax"
    _assert_same_update(alone, jax_ppo2, relative=0.0)
    assert alone[0]["adam_steps"] == jax_ppo2[0]["adam_steps"]


def test_the_jax_update_learns_what_the_torch_update_learns(eager_ppo2, jax_ppo2):
    whole = jax_ppo2
    _assert_same_update(eager_ppo2, whole, relative=1e-3)
    torch_state, jax_state = (
        eager_ppo2[0]["learners"]["default_policy"],
        whole[0]["learners"]["default_policy"],
    )
    for key in ("vf_clipped_fraction", "mean_kl_loss_last_epoch", "curr_kl_coeff", "vf_explained_var"):
        assert jax_state[key] == pytest.approx(torch_state[key], rel=1e-3, abs=1e-6), key
    assert whole[0]["adam_steps"] == eager_ppo2[0]["adam_steps"]


def test_without_jax_the_update_runs_in_torch_with_the_same_results(eager_ppo2, monkeypatch):
    monkeypatch.setattr(learner_module.jax_update, "available", lambda: False)
    fallback = _first_iteration("lean", vf_clip="ppo2", compile_update=False)
    assert fallback[0]["update_program"] == "torch-eager"
    _assert_same_update(eager_ppo2, fallback, relative=0.0)  # the torch code path, bit for bit


def test_the_compiled_update_learns_what_the_eager_one_learns(eager_ppo2):
    compiled = _first_iteration("lean", vf_clip="ppo2", compile_update=True, jax=False)
    assert compiled[0]["compiled"] and not eager_ppo2[0]["compiled"]
    _assert_same_update(eager_ppo2, compiled, relative=1e-3)  # fused kernels round differently


def test_without_a_working_compiler_the_update_runs_eagerly_with_the_same_results(eager_ppo2, monkeypatch):
    def broken(function, **kwargs):
        def fails(*args):
            raise RuntimeError("no C++ compiler")

        return fails

    monkeypatch.setattr(torch, "compile", broken)
    fallback = _first_iteration("lean", vf_clip="ppo2", compile_update=True, jax=False)
    assert not fallback[0]["compiled"]
    _assert_same_update(eager_ppo2, fallback, relative=0.0)  # the eager code path, bit for bit


def test_a_checkpoint_restores_the_adapted_kl_coefficient(tmp_path):
    entry = experiment_file.apply_overrides(
        experiment_file.load_file("experiments/thesis.yaml")["exp6"], SMALL
    )
    register_env()
    algorithm = build_ppo_config(experiment.Experiment.from_entry("exp6", entry)).build_algo()
    algorithm.learner_group._learner.curr_kl_coeffs_per_module["default_policy"].data.fill_(3.375)
    algorithm.save_to_path(str(tmp_path / "checkpoint"))
    algorithm.stop()
    restored = build_ppo_config(experiment.Experiment.from_entry("exp6", entry)).build_algo()
    assert float(restored.learner_group._learner.curr_kl_coeffs_per_module["default_policy"]) == 1.0
    restored.restore_from_path(str(tmp_path / "checkpoint"))
    assert float(restored.learner_group._learner.curr_kl_coeffs_per_module["default_policy"]) == 3.375
    restored.stop()


def test_a_committed_checkpoint_continues_with_its_adam_state(committed_checkpoint):
    """A checkpoint saved by the earlier learner (torch's Adam stepping in place) goes on
    with its moments and step count: the own step reads and writes torch's Adam state."""
    entry = experiment_file.apply_overrides(
        experiment_file.load_file("experiments/thesis.yaml")["exp6"],
        [*SMALL[:-1], "learner_config_dict.compile_update=false"],  # appendix A's network
    )
    register_env()
    algorithm = build_ppo_config(experiment.Experiment.from_entry("exp6", entry)).build_algo()
    algorithm.restore_from_path(str(committed_checkpoint))
    (optimizer,) = algorithm.learner_group._learner._named_optimizers.values()
    saved_steps = {float(state["step"]) for state in optimizer.state.values()}
    saved_moment = next(iter(optimizer.state.values()))["exp_avg_sq"].clone()
    assert len(saved_steps) == 1 and saved_steps.pop() > 100_000  # 1000 iterations x ~4000 steps
    steps_before = float(next(iter(optimizer.state.values()))["step"])
    with _minibatch_plans() as plans:
        algorithm.train()
    steps_after = {float(state["step"]) for state in optimizer.state.values()}
    assert steps_after == {steps_before + sum(len(plan) for plan in plans)}
    # Adam's second moment went on from the saved one (from zeros, ~60 steps would give
    # about 1 - 0.999**60 = 6 % of a moment this size).
    moment = next(iter(optimizer.state.values()))["exp_avg_sq"]
    assert float(moment.sum()) > 0.5 * float(saved_moment.sum())
    algorithm.stop()


def test_the_update_reports_its_statistics_under_rllibs_names():
    """tuning/ppo_update.py names its statistics without importing RLlib; RLlib's learner
    logs and the KL coefficient's adaptation read them by RLlib's constants."""
    from ray.rllib.algorithms.ppo.ppo import LEARNER_RESULTS_KL_KEY, LEARNER_RESULTS_VF_LOSS_UNCLIPPED_KEY
    from ray.rllib.core.learner.learner import ENTROPY_KEY, POLICY_LOSS_KEY, VF_LOSS_KEY

    from tuning import ppo_update

    assert (
        ppo_update.POLICY_LOSS_KEY,
        ppo_update.VF_LOSS_KEY,
        ppo_update.VF_LOSS_UNCLIPPED_KEY,
        ppo_update.ENTROPY_KEY,
        ppo_update.KL_KEY,
    ) == (
        POLICY_LOSS_KEY,
        VF_LOSS_KEY,
        LEARNER_RESULTS_VF_LOSS_UNCLIPPED_KEY,
        ENTROPY_KEY,
        LEARNER_RESULTS_KL_KEY,
    )
