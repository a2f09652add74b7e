"""RLlib callbacks: per-episode metrics of the thesis, visible in TensorBoard.

Logged by the env runners as `env_runners/<name>`, averaged over the last
METRICS_WINDOW episodes (RLlib's own window for episode_return_mean)."""

from typing import Any

from ray.rllib.callbacks.callbacks import RLlibCallback

METRICS_WINDOW = 100


class ThesisMetrics(RLlibCallback):
    """success_rate, falling_rate, distance, mean_x_velocity and reward/<term> (each reward
    term's sum over the episode, unscaled); and torch_threads, the learner process's torch
    thread count, to show the thread pinning at work."""

    def on_train_result(self, *, result: dict, **kwargs: Any) -> None:
        import torch

        result["torch_threads"] = torch.get_num_threads()

    def on_episode_step(self, *, episode: Any, **kwargs: Any) -> None:
        info = episode.get_infos(-1)
        data = episode.custom_data
        data["steps"] = data.get("steps", 0) + 1
        data["x_velocity_sum"] = data.get("x_velocity_sum", 0.0) + info["x_velocity"]
        sums = data.setdefault("reward_terms", {})
        for name, value in info["reward_terms"].items():
            sums[name] = sums.get(name, 0.0) + value

    def on_episode_end(self, *, episode: Any, metrics_logger: Any = None, **kwargs: Any) -> None:
        if metrics_logger is None:
            return
        info = episode.get_infos(-1)
        data = episode.custom_data
        steps = max(data.get("steps", 0), 1)
        values = {
            "success_rate": float(info["success"]),
            "falling_rate": float(info["fallen"]),
            "distance": float(info["distance"]),
            "mean_x_velocity": data.get("x_velocity_sum", 0.0) / steps,
        }
        values.update({f"reward/{name}": total for name, total in data.get("reward_terms", {}).items()})
        for key, value in values.items():
            metrics_logger.log_value(key, value, reduce="mean", window=METRICS_WINDOW)
