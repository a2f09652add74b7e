"""tuning/sampler.py's LeanEnvRunner samples what RLlib's SingleAgentEnvRunner samples:
with the same seed the same episodes (observations, actions, rewards, ends, the model's
outputs, infos), cut at the same steps, and the same metrics, RLlib's and drs's; with or
without exploration. It falls back to RLlib's pipelines where they are not the defaults."""

import numpy as np
import pytest
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

from tuning import experiment, experiment_file
from tuning.runner import build_ppo_config, register_env
from tuning.sampler import LeanEnvRunner, _ListInfoSyncVectorEnv

# Short episodes (many ends and resets in a few hundred steps), 3 envs, one runner.
OVERRIDES = ["num_env_runners=0", "num_envs_per_env_runner=3", "env_config.max_episode_steps=60"]
SAMPLES = (250, 170)  # two sample() calls: episodes continue across the cut


def _config(extra: tuple[str, ...] = ()):
    register_env()
    entry = experiment_file.apply_overrides(
        experiment_file.load_file("experiments/thesis.yaml")["exp6"], [*OVERRIDES, *extra]
    )
    return build_ppo_config(experiment.Experiment.from_entry("exp6", entry))


def _sample(
    runner_class: type, explore: bool = True, extra: tuple[str, ...] = ()
) -> tuple[list, dict, object]:
    runner = runner_class(config=_config(extra))
    episodes = [
        episode for steps in SAMPLES for episode in runner.sample(num_timesteps=steps, explore=explore)
    ]
    metrics = runner.get_metrics()
    runner.stop()
    return episodes, metrics, runner


def _same_episodes(lean: list, rllib: list) -> None:
    assert [len(e) for e in lean] == [len(e) for e in rllib]
    assert [(e.is_terminated, e.is_truncated) for e in lean] == [
        (e.is_terminated, e.is_truncated) for e in rllib
    ]
    for mine, theirs in zip(lean, rllib):
        np.testing.assert_array_equal(mine.get_observations(), theirs.get_observations())
        np.testing.assert_array_equal(mine.get_actions(), theirs.get_actions())
        np.testing.assert_array_equal(mine.get_rewards(), theirs.get_rewards())
        for key in theirs.extra_model_outputs:
            np.testing.assert_array_equal(
                mine.get_extra_model_outputs(key), theirs.get_extra_model_outputs(key), err_msg=key
            )
        assert set(mine.extra_model_outputs) == set(theirs.extra_model_outputs)
        for info_mine, info_theirs in zip(mine.get_infos(), theirs.get_infos()):
            assert info_mine.keys() == info_theirs.keys()
            np.testing.assert_equal(info_mine, info_theirs)  # every value, nested ones too


def _flat(metrics: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in metrics.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}/"))
        else:
            out[f"{prefix}{key}"] = value.peek() if hasattr(value, "peek") else value
    return out


TIMERS = ("timer", "time_between_sampling", "sample", "episode_duration_sec_mean", "connector")


@pytest.mark.parametrize("explore", [True, False])
def test_same_seed_same_trajectories_and_metrics_as_rllibs_env_runner(explore):
    lean, lean_metrics, runner = _sample(LeanEnvRunner, explore)
    assert runner.lean  # the lean pipelines ran, with per-env infos and no mode switches
    assert type(runner.env) is _ListInfoSyncVectorEnv and not runner.module.training
    rllib, rllib_metrics, _ = _sample(SingleAgentEnvRunner, explore)
    assert sum(e.is_done for e in rllib) >= 6  # several episode ends, in every env
    _same_episodes(lean, rllib)
    mine, theirs = _flat(lean_metrics), _flat(rllib_metrics)
    values = {key for key in theirs if not any(word in key for word in TIMERS)}
    assert {"episode_return_mean", "success_rate", "falling_rate", "distance", "reward/torque"} <= values
    for key in values:
        assert mine[key] == pytest.approx(theirs[key], rel=1e-12, abs=0), key
    # The pipelines' timers time the replacements; the per-connector timers are gone.
    assert {k for k in mine if "connector" in k} == {
        "env_to_module_connector/connector_pipeline_timer",
        "module_to_env_connector/connector_pipeline_timer",
    }


def test_user_connectors_keep_rllibs_pipelines():
    from ray.rllib.connectors.env_to_module import FlattenObservations

    config = _config().env_runners(
        env_to_module_connector=lambda env, spaces=None, device=None: FlattenObservations()
    )
    runner = LeanEnvRunner(config=config)
    assert not runner.lean
    assert runner.sample(num_timesteps=20, explore=True)
    runner.stop()
