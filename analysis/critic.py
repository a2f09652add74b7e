"""What a checkpoint's critic predicts on the states its own policy visits:

    drs critic CHECKPOINT... [--episodes 5] [--terrain rough]

A critic that has collapsed (a saturated tanh layer, the same value for every state)
shows a standard deviation of 0 and a saturated share near 100 %.
"""

import pathlib

import numpy as np

from analysis.episode import checkpoint_policy
from envs.quadruped_walker import QuadrupedWalker
from tuning.checkpoints import checkpoint_env_config, module_path

SATURATED = 0.99  # |tanh| above this: the unit's gradient is below 2 % of its maximum


def visited_observations(checkpoint: pathlib.Path, episodes: int, terrain: str) -> np.ndarray:
    policy = checkpoint_policy(checkpoint)
    env = QuadrupedWalker(**{**checkpoint_env_config(checkpoint), "terrain": terrain})
    observations = []
    for seed in range(episodes):
        observation, _ = env.reset(seed=seed)
        for step in range(env.max_episode_steps):
            observations.append(observation)
            observation, _, terminated, truncated, _ = env.step(policy(observation, step))
            if terminated or truncated:
                break
    return np.array(observations)


def critic_statistics(
    checkpoint: pathlib.Path, episodes: int = 5, terrain: str = "rough"
) -> dict[str, float]:
    import torch
    from ray.rllib.core.rl_module.rl_module import RLModule

    checkpoint = pathlib.Path(checkpoint).resolve()
    module = RLModule.from_checkpoint(str(module_path(checkpoint)))
    observations = torch.as_tensor(visited_observations(checkpoint, episodes, terrain))
    with torch.no_grad():
        features = module.encoder.critic_encoder.net(observations)  # the last tanh layer
        values = module.vf(features).squeeze(-1)
    head = module.vf.net.mlp[0]
    weights, bias = head.weight.detach(), head.bias.detach()
    return {
        "states": len(observations),
        "value_mean": float(values.mean()),
        "value_std": float(values.std()),
        "value_min": float(values.min()),
        "value_max": float(values.max()),
        "saturated_share": float((features.abs() > SATURATED).float().mean()),
        "head_weight_mean_abs": float(weights.abs().mean()),
        "head_bias": float(bias.item()),
    }
