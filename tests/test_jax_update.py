"""tuning/jax_update.py, the whole update as XLA programs, step for step against the
torch path's `minibatch_step` (the same loss, the same Adam, the same minibatches): both
value clips, with and without the KL term, masked rows, non-finite gradients, and the
networks it reads off RLlib's module (or refuses to); the value function's half in its own
process (tuning/critic_process.py): the same numbers bit for bit, the learner's own process
where that one ends, its errors raised in the learner."""

import logging

import numpy as np
import pytest
import torch

from tuning import jax_update
from tuning.critic_process import CriticProcess
from tuning.learner import ActorCritic
from tuning.ppo_update import cyclic_minibatch_indices, minibatch_step

ROWS, STEPS, MINIBATCH, OBS, ACTIONS, HIDDEN = 200, 30, 20, 6, 2, 16
ADAM = (0.9, 0.999, 1e-8)
WINDOW = 10  # steps over which the clipped share and the KL are averaged
VF_CLIP = 0.05  # small, so that values leave the clip range within STEPS steps


class TorchMLPHead(torch.nn.Module):
    """RLlib's head as jax_update reads it (by its class name): `.net`, `clip_log_std`."""

    def __init__(self, outputs: int) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(HIDDEN, outputs))
        self.clip_log_std = False

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class _Module(torch.nn.Module):
    """The layout of RLlib's default PPO module that ActorCritic reads (encoders with a
    `.net`, heads with a `_forward`), small."""

    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)

        def mlp(inputs: int, outputs: int) -> torch.nn.Sequential:
            return torch.nn.Sequential(
                torch.nn.Linear(inputs, HIDDEN),
                torch.nn.Tanh(),
                torch.nn.Linear(HIDDEN, outputs),
                torch.nn.Tanh(),
            )

        self.encoder = torch.nn.Module()
        self.encoder.actor_encoder, self.encoder.critic_encoder = torch.nn.Module(), torch.nn.Module()
        self.encoder.actor_encoder.net, self.encoder.critic_encoder.net = mlp(OBS, HIDDEN), mlp(OBS, HIDDEN)
        self.pi, self.vf = TorchMLPHead(2 * ACTIONS), TorchMLPHead(1)


def _batch(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    batch = {
        "obs": rng.standard_normal((ROWS, OBS), np.float32),
        "dist_inputs": (0.3 * rng.standard_normal((ROWS, 2 * ACTIONS))).astype(np.float32),
        "actions": rng.standard_normal((ROWS, ACTIONS), np.float32),
        "logp": (rng.standard_normal(ROWS) - 3).astype(np.float32),
        "advantages": rng.standard_normal(ROWS).astype(np.float32),
        "value_targets": (30 * rng.standard_normal(ROWS)).astype(np.float32),  # far: the clip cuts
        "vf_preds": rng.standard_normal(ROWS).astype(np.float32),
        "mask": rng.random(ROWS) > 0.1,  # RLlib's loss mask drops some rows
    }
    return batch


def _update_inputs(batch: dict, vf_clip_mode: str, kl_coeff: float | None) -> tuple:
    """run_update's arguments for STEPS Adam steps from the test module's weights."""
    network = ActorCritic(_Module())
    params = {name: param.detach().numpy().copy() for name, param in network.named_parameters()}
    zeros = {name: np.zeros_like(value) for name, value in params.items()}
    np.random.seed(1)
    plan = cyclic_minibatch_indices(ROWS, MINIBATCH, STEPS, True)
    hyper = {"lr": 1e-3, "clip_param": 0.3, "vf_clip_param": VF_CLIP, "vf_loss_coeff": 0.62}
    hyper.update(entropy_coeff=0.01, kl_coeff=kl_coeff or 0.0)
    arguments = (jax_update.network_layers(network), params, zeros, zeros, 0.0, hyper, batch, plan)
    settings = {"window": WINDOW, "vf_clip_mode": vf_clip_mode, "use_kl": kl_coeff is not None, "adam": ADAM}
    return network, arguments, settings


def _both(batch: dict, vf_clip_mode: str, kl_coeff: float | None) -> tuple[dict, dict, list]:
    """The same STEPS Adam steps through run_update and through minibatch_step."""
    network, arguments, settings = _update_inputs(batch, vf_clip_mode, kl_coeff)
    params, plan = arguments[1], arguments[-1]
    whole = jax_update.run_update(*arguments, **settings)
    current = {name: torch.from_numpy(value.copy()) for name, value in params.items()}
    first = {name: torch.zeros_like(value) for name, value in current.items()}
    second = {name: torch.zeros_like(value) for name, value in current.items()}
    columns = {name: torch.from_numpy(value) for name, value in batch.items()}
    settings = {
        "clip_param": 0.3,
        "vf_clip_param": VF_CLIP,
        "vf_clip_mode": vf_clip_mode,
        "vf_loss_coeff": 0.62,
    }
    step, per_step = torch.tensor(0.0), []
    for rows in plan:
        minibatch = {name: value[torch.from_numpy(rows)] for name, value in columns.items()}
        step = step + 1
        current, first, second, total, stats, values = minibatch_step(
            network,
            current,
            first,
            second,
            step,
            torch.tensor(1e-3),
            minibatch,
            None if kl_coeff is None else torch.tensor(kl_coeff),
            0.01,
            loss_settings=settings,
            adam=ADAM,
        )
        per_step.append({name: float(value) for name, value in stats.items()} | {"total": float(total)})
    stepped = {"params": current, "exp_avg": first, "exp_avg_sq": second, "values": values}
    return whole, stepped, per_step


@pytest.mark.parametrize(("vf_clip_mode", "kl_coeff"), [("ppo2", 1.0), ("ray", 1.0), ("ppo2", None)])
def test_every_step_matches_the_torch_minibatch_step(vf_clip_mode, kl_coeff):
    batch = _batch()
    whole, stepped, per_step = _both(batch, vf_clip_mode, kl_coeff)
    assert whole["step"] == STEPS
    start = jax_update.network_layers(ActorCritic(_Module()))  # same seed: the starting weights
    assert (
        set(whole["params"])
        == set(stepped["params"])
        == {layer[i] for part in start.values() for layer in part if layer[0] == "linear" for i in (1, 2)}
    )
    moved = max(
        float(np.abs(whole["params"][n] - p.detach().numpy()).max())
        for n, p in ActorCritic(_Module()).named_parameters()
    )
    assert moved > 1e-3  # the steps trained
    for key in ("params", "exp_avg", "exp_avg_sq"):
        for name, value in stepped[key].items():
            np.testing.assert_allclose(
                whole[key][name], value.numpy(), rtol=1e-4, atol=1e-6 * max(moved, 1e-3)
            )
    np.testing.assert_allclose(whole["values"], stepped["values"].numpy(), rtol=1e-4, atol=1e-5)
    last = per_step[-1]
    assert whole["stats"]["total_loss"] == pytest.approx(last["total"], rel=1e-4, abs=1e-5)
    for name in jax_update.STATISTICS:
        assert whole["stats"][name] == pytest.approx(last[name], rel=1e-4, abs=1e-5), name
    for name in ("vf_clipped_fraction", "mean_kl_loss"):
        window_mean = np.mean([step[name] for step in per_step[-WINDOW:]])
        assert whole[f"{name}_window"] == pytest.approx(window_mean, rel=1e-4, abs=1e-6), name
    clipped = [step["vf_clipped_fraction"] for step in per_step]
    assert 0 < np.mean(clipped) < 1  # both branches of the clip ran


def test_a_nan_gradient_is_zeroed_as_the_torch_step_zeroes_it():
    batch = _batch()
    batch["advantages"][np.flatnonzero(batch["mask"])[:3]] = np.nan  # NaN loss -> NaN gradients
    whole, stepped, _ = _both(batch, "ppo2", 1.0)
    for name, value in stepped["params"].items():
        assert np.isfinite(whole["params"][name]).all()
        np.testing.assert_allclose(whole["params"][name], value.numpy(), rtol=1e-5, atol=1e-7)


def _assert_identical(first: dict, second: dict) -> None:
    assert first.keys() == second.keys()
    for key, value in first.items():
        if isinstance(value, dict):
            assert value.keys() == second[key].keys(), key
            for name in value:
                np.testing.assert_array_equal(value[name], second[key][name], err_msg=f"{key}/{name}")
        else:
            np.testing.assert_array_equal(value, second[key], err_msg=key)


@pytest.fixture
def critic():
    process = CriticProcess()
    yield process
    process.close()


@pytest.mark.parametrize("vf_clip_mode", ["ppo2", "ray"])
def test_the_value_half_in_its_own_process_gives_the_same_numbers_bit_for_bit(critic, vf_clip_mode):
    _, arguments, settings = _update_inputs(_batch(), vf_clip_mode, 1.0)
    here = jax_update.run_update(*arguments, **settings)
    for updates in (1, 2):  # the process serves one update after another
        _assert_identical(here, jax_update.run_update(*arguments, **settings, critic=critic))
        assert critic.updates == updates and not critic.failed


def test_a_critic_process_that_ended_is_replaced_by_the_learners_own(critic, caplog):
    _, arguments, settings = _update_inputs(_batch(), "ppo2", 1.0)
    here = jax_update.run_update(*arguments, **settings, critic=critic)
    critic._process.kill()
    critic._process.wait()
    with caplog.at_level(logging.WARNING):
        _assert_identical(here, jax_update.run_update(*arguments, **settings, critic=critic))
    assert critic.failed and critic.updates == 1
    assert "runs in the learner's process" in caplog.text
    _assert_identical(here, jax_update.run_update(*arguments, **settings, critic=critic))  # and stays here


def test_an_error_in_the_critic_process_is_raised_in_the_learner(critic):
    batch = _batch()
    batch["value_targets"] = np.zeros((ROWS, 3), np.float32)  # the value half's loss cannot broadcast it
    _, arguments, settings = _update_inputs(batch, "ppo2", 1.0)
    with pytest.raises(RuntimeError, match="failed in its process"):
        jax_update.run_update(*arguments, **settings, critic=critic)
    assert not critic.failed  # the process lives on: the error was the job's


def test_rllibs_default_module_is_read_with_its_log_std_clip():
    from envs import QuadrupedWalker
    from tuning import experiment, experiment_file
    from tuning.runner import build_ppo_config

    entry = experiment_file.load_file("experiments/thesis.yaml")["exp6"]
    module = (
        build_ppo_config(experiment.Experiment.from_entry("exp6", entry))
        .get_multi_rl_module_spec(env=QuadrupedWalker())
        .build()["default_policy"]
    )
    layers = jax_update.network_layers(ActorCritic(module))
    assert [layer[0] for layer in layers["actor"]] == ["linear", "tanh", "linear", "tanh"]
    assert layers["pi"][-1] == ("clip_log_std", 20.0)  # RLlib clamps the policy's log stds
    assert [layer[0] for layer in layers["vf"]] == ["linear"]


def test_a_layer_it_does_not_know_is_refused():
    module = _Module()
    module.encoder.actor_encoder.net.append(torch.nn.LayerNorm(OBS))
    with pytest.raises(jax_update.UnsupportedNetwork, match="LayerNorm"):
        jax_update.network_layers(ActorCritic(module))


def test_tanh_saturates_where_torchs_does():
    """A saturated unit keeps torch's tiny gradient (XLA's own tanh is exactly 1 from
    |x| = 7.9 on, torch's from 9.1: a saturated critic never recovered with it)."""
    import jax

    from tuning.jax_update import _torch_tanh

    x = np.linspace(-12, 12, 200_001).astype(np.float32)
    tanh = _torch_tanh()
    ours = np.array(jax.jit(tanh)(x))
    gradient = np.array(jax.jit(jax.vmap(jax.grad(tanh)))(x))
    inputs = torch.from_numpy(x).requires_grad_()
    torch.tanh(inputs).sum().backward()
    ulps = np.abs(
        ours.view(np.int32).astype(np.int64) - torch.tanh(torch.from_numpy(x)).numpy().view(np.int32)
    )
    assert ulps.max() <= 4 and ulps[np.abs(x) >= 4].max() <= 1
    saturating = (np.abs(x) > 8.0) & (np.abs(x) < 9.0)
    assert (inputs.grad.numpy()[saturating] > 0).all() and (gradient[saturating] > 0).all()
    np.testing.assert_allclose(gradient, inputs.grad.numpy(), rtol=0, atol=1e-6)


_COMPILE_ONCE = """
import jax.monitoring
import numpy as np
from tuning import jax_update

hits = []
jax.monitoring.register_event_listener(lambda event, **_: hits.append(event))
rng = np.random.default_rng(0)
params, layers = {}, {}
for name, inputs, outputs in (("actor", 3, 2), ("critic", 3, 1)):
    params[f"{name}.weight"] = rng.standard_normal((outputs, inputs), np.float32)
    params[f"{name}.bias"] = np.zeros(outputs, np.float32)
    layers[name] = (("linear", f"{name}.weight", f"{name}.bias"),)
layers |= {"pi": (), "vf": ()}
zeros = {name: np.zeros_like(value) for name, value in params.items()}
batch = {"obs": rng.standard_normal((8, 3), np.float32), "dist_inputs": np.zeros((8, 2), np.float32),
         "actions": np.zeros((8, 1), np.float32), "logp": np.zeros(8, np.float32),
         "advantages": np.ones(8, np.float32), "value_targets": np.ones(8, np.float32),
         "vf_preds": np.zeros(8, np.float32), "mask": np.ones(8, bool)}
plan, hyper, adam = np.arange(8).reshape(2, 4), {"lr": 1e-3, "clip_param": 0.3}, (0.9, 0.999, 1e-8)
jax_update.run_update(
    layers, params, zeros, zeros, 0.0, hyper, batch, plan,
    window=1, vf_clip_mode="ppo2", use_kl=False, adam=adam,
)
print(hits.count("/jax/compilation_cache/cache_hits"))
"""


def test_compiled_programs_are_kept_in_the_users_cache_and_found_by_the_next_process(tmp_path):
    import os
    import pathlib
    import subprocess
    import sys

    environment = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    environment["XDG_CACHE_HOME"] = str(tmp_path)
    root = pathlib.Path(__file__).parent.parent

    def hits() -> int:
        run = subprocess.run(
            [sys.executable, "-c", _COMPILE_ONCE], cwd=root, env=environment, capture_output=True, text=True
        )
        assert run.returncode == 0, run.stderr[-2000:]
        return int(run.stdout.strip().splitlines()[-1])

    assert hits() == 0
    assert any((tmp_path / "drs" / "xla").iterdir())
    assert hits() >= 1  # the update's program, and the small ones around it
