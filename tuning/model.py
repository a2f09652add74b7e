"""The policy and value networks' initial weights as the thesis's RLlib (2021) drew them.

Ray 2.x's default PPO module has the same layout as the 2021 default model (separate
[256, 256] tanh MLPs for policy and value, linear heads, the log std as the second half of
the policy head's output), but draws the weights with torch's default initialiser. RLlib
1.3-1.9 (`rllib/models/torch/fcnet.py`) used `normc_initializer(1.0)` for the hidden layers,
`normc_initializer(0.01)` for the policy and value heads and zero biases, so the first
policy is close to N(0, 1) in every joint and the first value estimates are close to 0.
Selected per experiment with `model_init: normc` (or `torch`, Ray 2.x's default).
"""

from typing import Any

import torch
from ray.rllib.algorithms.ppo.ppo_catalog import PPOCatalog

HIDDEN_STD, HEAD_STD = 1.0, 0.01


def normc_(weight: torch.Tensor, std: float) -> torch.Tensor:
    """RLlib's normc_initializer: Gaussian rows rescaled to L2 norm `std` (one row of a
    torch Linear weight holds one output unit's incoming weights)."""
    with torch.no_grad():
        weight.normal_(0.0, 1.0)
        weight *= std / weight.pow(2).sum(1, keepdim=True).sqrt()
    return weight


def _initialise(model: torch.nn.Module, std: float) -> Any:
    for layer in model.modules():
        if isinstance(layer, torch.nn.Linear):
            normc_(layer.weight, std)
            torch.nn.init.zeros_(layer.bias)
    return model


class NormcPPOCatalog(PPOCatalog):
    """PPOCatalog whose networks start with RLlib 2021's weights."""

    def build_actor_critic_encoder(self, framework: str) -> Any:
        return _initialise(super().build_actor_critic_encoder(framework), HIDDEN_STD)

    def build_pi_head(self, framework: str) -> Any:
        return _initialise(super().build_pi_head(framework), HEAD_STD)

    def build_vf_head(self, framework: str) -> Any:
        return _initialise(super().build_vf_head(framework), HEAD_STD)
