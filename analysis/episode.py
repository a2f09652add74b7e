"""One episode of a policy, recorded step by step: the loop behind `drs evaluate`,
`drs render` and the episode figures of `drs plot episode`.

A policy is a checkpoint's deterministic policy (the Gaussian's mean) or the open-loop
trot of envs/open_loop.py, which needs no training and is what the thesis's figure 3.7
drives the joints with (a sinusoid sampled at 25 Hz).
"""

import functools
import pathlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from envs.config import EnvConfig
from envs.open_loop import SinusoidalGait
from envs.quadruped_walker import QuadrupedWalker
from tuning.checkpoints import checkpoint_env_config, module_path, validate_checkpoint

OPEN_LOOP = "open-loop"  # the policy name that means "no checkpoint: the open-loop trot"

Policy = Callable[[np.ndarray, int], np.ndarray]  # (observation, step) -> action


def load_module(directory: pathlib.Path):
    """The policy network from a module directory (`module_path` of a checkpoint)."""
    import torch
    from ray.rllib.core.rl_module.rl_module import RLModule

    torch.set_num_threads(1)
    return RLModule.from_checkpoint(str(directory))


@functools.lru_cache(maxsize=4)
def _load_module(checkpoint: str):
    """The policy network, loaded once per process and checkpoint."""
    return load_module(module_path(pathlib.Path(checkpoint)))


def checkpoint_policy(checkpoint: str | pathlib.Path) -> Policy:
    """The checkpoint's deterministic policy: the mean of its action distribution."""
    return module_policy(_load_module(str(pathlib.Path(checkpoint).resolve())))


def module_policy(module: Any) -> Policy:
    """A policy network's deterministic policy: the mean of its action distribution."""
    import torch

    def act(observation: np.ndarray, step: int) -> np.ndarray:
        with torch.no_grad():
            inputs = module.forward_inference({"obs": torch.as_tensor(observation[None])})
        mean = inputs["action_dist_inputs"][0]
        return mean[: len(mean) // 2].numpy()

    return act


def open_loop_policy() -> Policy:
    gait = SinusoidalGait()
    return lambda observation, step: gait.action(step)


def load_policy(source: str | pathlib.Path) -> tuple[Policy, dict[str, Any]]:
    """The policy named by `source` (a checkpoint directory or "open-loop") and the
    env_config it was trained with (empty for the open-loop trot: the defaults)."""
    if str(source) == OPEN_LOOP:
        return open_loop_policy(), {}
    checkpoint = pathlib.Path(source).resolve()
    validate_checkpoint(checkpoint)
    return checkpoint_policy(checkpoint), checkpoint_env_config(checkpoint)


@dataclass
class Episode:
    """Everything one episode measured; per-step arrays have one row per policy step
    (25 Hz), the PD arrays one row per PD tick (100 Hz)."""

    terrain: str
    seed: int
    config: EnvConfig  # the env's, as it ran: v*, threshold
    rewards: list[float] = field(default_factory=list)
    x_velocities: list[float] = field(default_factory=list)
    distances: list[float] = field(default_factory=list)
    foot_contacts: list[np.ndarray] = field(default_factory=list)
    joint_targets: list[np.ndarray] = field(default_factory=list)
    joint_positions: list[np.ndarray] = field(default_factory=list)
    torques: list[np.ndarray] = field(default_factory=list)
    pd_errors: list[np.ndarray] = field(default_factory=list)
    reward_terms: dict[str, float] = field(default_factory=dict)
    frames: list[np.ndarray] = field(default_factory=list)
    final_info: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.rewards)

    def stacked(self, name: str) -> np.ndarray:
        """A per-step list as an array; the PD lists flattened to (4 * steps, 8)."""
        return (
            np.concatenate(getattr(self, name))
            if name in ("torques", "pd_errors")
            else np.array(getattr(self, name))
        )


def run_episode(
    policy: Policy,
    env_config: dict[str, Any],
    terrain: str,
    seed: int,
    render: bool = False,
    max_steps: int | None = None,
) -> Episode:
    """Run one episode on the terrain of `seed`; `render` keeps the first rgb frame and
    one per step."""
    env = QuadrupedWalker(**{**env_config, "terrain": terrain}, render_mode="rgb_array" if render else None)
    observation, _ = env.reset(seed=seed)
    episode = Episode(terrain=terrain, seed=seed, config=env.config)
    if render:
        episode.frames.append(env.render())
    for step in range(max_steps or env.max_episode_steps):
        observation, reward, terminated, truncated, info = env.step(policy(observation, step))
        episode.rewards.append(reward)
        episode.x_velocities.append(info["x_velocity"])
        episode.distances.append(info["distance"])
        for name in ("foot_contacts", "joint_targets", "joint_positions", "torques", "pd_errors"):
            getattr(episode, name).append(info[name])
        for name, value in info["reward_terms"].items():
            episode.reward_terms[name] = episode.reward_terms.get(name, 0.0) + value
        episode.final_info = info
        if render:
            episode.frames.append(env.render())
        if terminated or truncated:
            break
    env.close()
    return episode
