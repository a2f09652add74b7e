"""One progress line per training iteration and trial, for a person watching a long run:

    drs: exp6 iter 72/1000  288k steps  return -734.6  success 0.00  falling 1.00
         distance 36.4 m  vx 2.44 m/s  15.4 s/it  3h55m left     (on one line)

Tune's own configuration dump and status tables are off unless `--verbose`."""

import collections
import sys
import time
from typing import Any

from ray.tune import Callback

from tuning.collapse import NOT_COLLAPSED, THRESHOLD, WINDOW

SPEED_WINDOW = 10  # iterations over which seconds per iteration are averaged


def _duration(seconds: float) -> str:
    minutes = int(seconds // 60)
    return f"{minutes // 60}h{minutes % 60:02d}m" if minutes >= 60 else f"{minutes}m{int(seconds % 60):02d}s"


def progress_line(name: str, result: dict, stop_iterations: int | None, seconds_per_iteration: float) -> str:
    runners = result.get("env_runners", {})
    iteration = result.get("training_iteration", 0)
    steps = result.get("num_env_steps_sampled_lifetime", 0)
    parts = [
        f"drs: {name} iter {iteration}" + (f"/{stop_iterations}" if stop_iterations else ""),
        f"{steps / 1000:.0f}k steps",
        f"return {runners.get('episode_return_mean', float('nan')):.1f}",
        f"success {runners.get('success_rate', float('nan')):.2f}",
        f"falling {runners.get('falling_rate', float('nan')):.2f}",
        f"distance {runners.get('distance', float('nan')):.1f} m",
        f"vx {runners.get('mean_x_velocity', float('nan')):.2f} m/s",
        f"{seconds_per_iteration:.1f} s/it",
    ]
    if stop_iterations and iteration < stop_iterations:
        parts.append(f"{_duration((stop_iterations - iteration) * seconds_per_iteration)} left")
    if result.get("drs", {}).get("evaluated_at") == iteration:  # an evaluation ran in this iteration
        evaluation = result["evaluation"]["env_runners"]
        rates = "/".join(f"{evaluation[kind]['success_rate']:.2f}" for kind in ("rough", "flat"))
        parts.append(f"evaluation success {rates} (rough/flat)")
    collapsed_at = result.get("drs", {}).get("critic_collapsed_at", NOT_COLLAPSED)
    if collapsed_at != NOT_COLLAPSED:
        first = collapsed_at - WINDOW + 1
        parts.append(f"CRITIC COLLAPSED (explained variance < {THRESHOLD} since iteration {first})")
    return "  ".join(parts)


class ProgressLines(Callback):
    """Prints progress_line for every result of every trial (with the trial's number when
    a run has several), flushed at once so that a log file follows the run."""

    def __init__(self, name: str, stop_iterations: int | None) -> None:
        self.name, self.stop_iterations = name, stop_iterations
        self._times: dict[str, collections.deque] = {}

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        times = self._times.setdefault(trial.trial_id, collections.deque(maxlen=SPEED_WINDOW))
        times.append(float(result.get("time_this_iter_s") or 0.0))
        name = self.name if len(trials) == 1 else f"{self.name}[{trials.index(trial)}]"
        line = progress_line(name, result, self.stop_iterations, sum(times) / len(times))
        print(line, file=sys.stdout, flush=True)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        print(f"drs: {self.name}: trial {trial.trial_id} failed at {time.strftime('%H:%M:%S')}", flush=True)
