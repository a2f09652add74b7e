"""RLlib's env runner with its per-step connector pipelines replaced by batched numpy.

RLlib's SingleAgentEnvRunner runs two connector pipelines on every vector step: env ->
module (observations read back out of the episodes, batched, made tensors) and module ->
env (actions sampled, made numpy, unbatched into per-env items, unsquashed, batched
again), a dozen connector calls with their timers. For the default pipelines of a
feed-forward module on Box spaces that is the same as: stack the observations the env
returned, sample from the module's action distribution, unsquash the batch. LeanEnvRunner
keeps RLlib's sampling loop, episodes, callbacks and metrics as they are and swaps only
the two pipelines' calls (`_lean_env_to_module`, `_LeanModuleToEnv`) for that. With a fixed
seed it samples the same trajectories, bit for bit, as RLlib's env runner
(tests/test_sampler.py).

Two more per-step costs go the same way:
- the module's forward pass: RLlib's `forward_exploration` switches the whole module to
  eval mode and back on every call (a walk over every submodule, twice). The env runner's
  module never trains, so LeanEnvRunner puts it in eval mode once and calls the no-grad
  forward directly (`_forward_without_mode_switch`);
- the infos: gymnasium's SyncVectorEnv merges the envs' info dicts into one dict of
  arrays and RLlib's DictInfoToList splits it back into one dict per env.
  `_ListInfoSyncVectorEnv` steps the same envs with the same autoreset and keeps each
  env's info dict as the env returned it (the values are equal; they are the env's own
  Python floats and bools rather than numpy scalars).

Where the default pipelines are not what runs (user connectors, a stateful module,
non-Box spaces) it is RLlib's env runner unchanged. Selected per experiment with
`sampler: lean` (experiments/thesis.yaml) or `sampler: rllib`.

What differs in the metrics: the pipelines' own timers (`env_to_module_connector/
connector_pipeline_timer`, `module_to_env_connector/...`) time the replacements, and the
per-connector timers (`.../timers/connectors/<name>`) are absent: those connectors do
not run.
"""

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers.vector import DictInfoToList
from ray.rllib.core.columns import Columns
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.utils.metrics import (
    CONNECTOR_PIPELINE_TIMER,
    ENV_TO_MODULE_SUM_EPISODES_LENGTH_IN,
    ENV_TO_MODULE_SUM_EPISODES_LENGTH_OUT,
)
from ray.rllib.utils.spaces.space_utils import clip_action, unsquash_action


class _Pipeline:
    """Stands in for an RLlib connector pipeline: calls go to `call`, everything else
    (state, checkpoints, repr) to the pipeline it replaces."""

    def __init__(self, pipeline: Any, call: Any) -> None:
        self._pipeline, self._call = pipeline, call

    def __call__(self, *, metrics: Any = None, metrics_prefix_key: tuple = (), **kwargs: Any) -> dict:
        if metrics is None:
            return self._call(metrics=None, **kwargs)
        with metrics.log_time((*metrics_prefix_key, CONNECTOR_PIPELINE_TIMER)):
            return self._call(metrics=metrics, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pipeline, name)


def _lean_env_to_module(*, episodes: list, metrics: Any, **data: Any) -> dict:
    """The default env -> module pipeline for a feed-forward module: the observations
    each episode has last (those the env just returned), batched, as a tensor; and the
    episode lengths it logs (it changes no episode: in and out are the same)."""
    if metrics is not None:
        length = sum(map(len, episodes))
        metrics.log_value(ENV_TO_MODULE_SUM_EPISODES_LENGTH_IN, length)
        metrics.log_value(ENV_TO_MODULE_SUM_EPISODES_LENGTH_OUT, length)
    observations = data.get(Columns.OBS)
    if observations is None:  # called without the data: read it from the episodes
        observations = [episode.get_observations(-1) for episode in episodes]
    return {Columns.OBS: torch.from_numpy(np.stack(observations))}


class _LeanModuleToEnv:
    """The default module -> env pipeline on a batch: actions sampled from the module's
    exploration (or, without exploring, deterministic) distribution as GetActions does,
    their log-probabilities, everything as numpy, and the actions for the env unsquashed
    or clipped as NormalizeAndClipActions does."""

    def __init__(self, action_space: gym.Space, normalize_actions: bool, clip_actions: bool) -> None:
        self.action_space = action_space
        self.normalize_actions, self.clip_actions = normalize_actions, clip_actions

    def __call__(
        self, *, rl_module: Any, batch: dict, explore: bool | None = None, metrics: Any = None, **kwargs: Any
    ) -> dict:
        if Columns.ACTIONS not in batch:
            if explore:
                distribution = rl_module.get_exploration_action_dist_cls()
            else:
                distribution = rl_module.get_inference_action_dist_cls()
            distribution = distribution.from_logits(batch[Columns.ACTION_DIST_INPUTS])
            if not explore:
                distribution = distribution.to_deterministic()
            actions = distribution.sample()
            batch[Columns.ACTIONS] = actions
            if Columns.ACTION_LOGP not in batch:
                batch[Columns.ACTION_LOGP] = distribution.logp(actions)
        batch = {key: value.numpy() if torch.is_tensor(value) else value for key, value in batch.items()}
        if self.normalize_actions:
            batch[Columns.ACTIONS_FOR_ENV] = unsquash_action(batch[Columns.ACTIONS], self.action_space)
        elif self.clip_actions:
            batch[Columns.ACTIONS_FOR_ENV] = clip_action(batch[Columns.ACTIONS], self.action_space)
        return batch


class _ListInfoSyncVectorEnv(DictInfoToList):
    """DictInfoToList over a SyncVectorEnv in NEXT_STEP autoreset mode, whose step keeps
    each env's info dict instead of merging them and splitting them again. Everything but
    `step` (reset, spaces, close, render) is DictInfoToList's."""

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
        vector: SyncVectorEnv = self.env
        infos = []
        for index, (action, env) in enumerate(zip(actions, vector.envs, strict=True)):
            if vector._autoreset_envs[index]:
                vector._env_obs[index], info = env.reset()
                vector._rewards[index] = 0.0
                vector._terminations[index] = vector._truncations[index] = False
            else:
                (
                    vector._env_obs[index],
                    vector._rewards[index],
                    vector._terminations[index],
                    vector._truncations[index],
                    info,
                ) = env.step(action)
            infos.append(info)
        vector._observations = np.stack(vector._env_obs, out=vector._observations)
        vector._autoreset_envs = np.logical_or(vector._terminations, vector._truncations)
        observations = vector._observations.copy() if vector.copy else vector._observations
        rewards, terminations = vector._rewards.copy(), vector._terminations.copy()
        return observations, rewards, terminations, vector._truncations.copy(), infos

    @staticmethod
    def applies(env: Any) -> bool:
        """Whether `env` is what RLlib builds for a Box-observation env on one process."""
        return (
            type(env) is DictInfoToList
            and type(env.env) is SyncVectorEnv
            and env.env.autoreset_mode == AutoresetMode.NEXT_STEP
            and isinstance(env.env.single_observation_space, gym.spaces.Box)
        )


def _forward_without_mode_switch(module: Any) -> None:
    """Put `module` in eval mode for good and make its exploration and inference forward
    passes the no-grad forward RLlib's calls wrap (with the same eval mode, minus the
    switch to it and back on every call)."""
    module.eval()
    module.forward_exploration = lambda batch, **kwargs: module._forward_exploration(batch, **kwargs)
    module.forward_inference = lambda batch, **kwargs: module._forward_inference(batch, **kwargs)


class LeanEnvRunner(SingleAgentEnvRunner):
    """SingleAgentEnvRunner with `_lean_env_to_module` and `_LeanModuleToEnv` in place of its
    connector pipelines, the module's forward pass without its mode switches, and the env's
    infos kept per env, where the pipelines are RLlib's defaults (`lean_applies`)."""

    def __init__(self, *, config: Any, **kwargs: Any) -> None:
        super().__init__(config=config, **kwargs)
        self.lean = self.lean_applies()
        if self.lean:
            self._env_to_module = _Pipeline(self._env_to_module, _lean_env_to_module)
            self._module_to_env = _Pipeline(
                self._module_to_env,
                _LeanModuleToEnv(
                    self.env.single_action_space, self.config.normalize_actions, self.config.clip_actions
                ),
            )
            _forward_without_mode_switch(self.module)
            self._lean_vector_env()

    def make_env(self) -> None:
        super().make_env()
        if getattr(self, "lean", False):
            self._lean_vector_env()

    def _lean_vector_env(self) -> None:
        if _ListInfoSyncVectorEnv.applies(self.env):
            self.env = _ListInfoSyncVectorEnv(self.env.env)

    def lean_applies(self) -> bool:
        """Whether the pipelines are RLlib's defaults for a feed-forward module on Box
        spaces: nothing but batching, tensor conversion, action sampling and unsquashing."""
        config = self.config
        if self.env is None or self.module is None or self.module.is_stateful():
            return False
        if config._env_to_module_connector is not None or config._module_to_env_connector is not None:
            return False
        if not (
            config.add_default_connectors_to_env_to_module_pipeline
            and config.add_default_connectors_to_module_to_env_pipeline
        ):
            return False
        spaces = (self.env.single_observation_space, self.env.single_action_space)
        return all(isinstance(space, gym.spaces.Box) for space in spaces) and len(spaces[0].shape) == 1
