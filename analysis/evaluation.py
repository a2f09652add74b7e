"""The test protocol of section 2.4 / tables 4.1-4.3: a checkpoint's deterministic policy
(the distribution's mean, no exploration) over N episodes per terrain kind, on a fixed,
recorded set of terrain seeds, so that two checkpoints meet the same terrains.

    drs evaluate CHECKPOINT [--episodes 100] [--terrain rough flat] [--seed S] [--workers N] [--out DIR]

Writes episodes.csv (one row per episode) and summary.csv (per terrain: success, failure,
falling and finished-without-falling rates with 95 % Wilson intervals, and the success
rate the episodes would have at other return thresholds).
"""

import datetime
import functools
import math
import os
import pathlib
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar

import numpy as np
import pandas as pd
import yaml

from analysis.episode import Policy, checkpoint_policy, load_module, module_policy, run_episode
from analysis.gait import gait_label, gait_measures
from analysis.protocol import EPISODES_PER_TERRAIN, EVALUATION_SEED
from envs import constants as C
from envs.config import EnvConfig
from envs.terrain import TERRAIN_KINDS
from tuning import checkpoints
from tuning.checkpoints import checkpoint_env_config, module_path, validate_checkpoint
from tuning.errors import ConfigError
from tuning.run_record import RunRecord, record_path_of

Z_95 = 1.959963984540054
# Return thresholds of summary.csv's success_at_<T> columns: what the policy does, beside
# the thesis's one threshold (300, the success column).
SUCCESS_THRESHOLDS = (0, 100, 200, 300)


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if trials == 0:
        return (float("nan"), float("nan"))
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return (max(0.0, centre - half), min(1.0, centre + half))


def episode_seeds(seed: int, episodes: int) -> list[int]:
    return [seed + index for index in range(episodes)]


def run_episodes(policy: Policy, env_config: dict, jobs: list[tuple[str, int]]) -> list[dict]:
    """Run (terrain, seed) episodes with a policy (a checkpoint's mean action); one row each."""
    rows = []
    for terrain, seed in jobs:
        episode = run_episode(policy, env_config, terrain, seed)
        info, contacts = episode.final_info, episode.stacked("foot_contacts")
        mean_vx = float(np.mean(episode.x_velocities))
        gait = gait_measures(episode.stacked("joint_targets"), contacts)
        rows.append(
            {
                "terrain": terrain,
                "seed": seed,
                "return": float(np.sum(episode.rewards)),
                "success": bool(info["success"]),
                "fallen": bool(info["fallen"]),
                "finished": bool(info["finished"] and not info["fallen"]),  # the end, never fell
                "distance": float(info["distance"]),
                "steps": episode.steps,
                "mean_x_velocity": mean_vx,
                "std_x_velocity": float(np.std(episode.x_velocities)),
                "gait": gait_label(gait, mean_vx),
                **{f"gait/{name}": value for name, value in gait.items()},
                **{f"reward/{name}": value for name, value in episode.reward_terms.items()},
            }
        )
    return rows


def module_files(checkpoint: pathlib.Path) -> dict[str, bytes]:
    """The files of a checkpoint's policy network (tens of kB), by their relative path."""
    directory = module_path(checkpoint)
    return {p.relative_to(directory).as_posix(): p.read_bytes() for p in directory.rglob("*") if p.is_file()}


class EpisodeWorker:
    """A Ray actor of `drs evaluate --workers N`: it loads the policy once, from the module
    files the driver put in the object store (no node needs the checkpoint on its disk, and
    a URI's checkpoint is downloaded once, by the driver), then runs the episodes it is given."""

    def __init__(self, files: dict[str, bytes], env_config: dict[str, Any]) -> None:
        with tempfile.TemporaryDirectory(prefix="drs-policy-") as directory:
            for name, data in files.items():
                path = pathlib.Path(directory, name)
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(data)
            self.policy = module_policy(load_module(pathlib.Path(directory)))
        self.env_config = env_config

    def run(self, job: tuple[str, int]) -> list[dict]:
        return run_episodes(self.policy, self.env_config, [job])


def evaluate(checkpoint: pathlib.Path, **options: Any) -> pd.DataFrame:
    """Episodes (`run_evaluation`'s options) of a checkpoint in the env it was trained in."""
    checkpoint = pathlib.Path(checkpoint).resolve()
    validate_checkpoint(checkpoint)
    return run_evaluation(checkpoint, checkpoint_env_config(checkpoint), **options)


def run_evaluation(
    checkpoint: pathlib.Path,
    env_config: dict[str, Any],
    episodes: int = EPISODES_PER_TERRAIN,
    terrains: tuple[str, ...] = TERRAIN_KINDS,
    seed: int = EVALUATION_SEED,
    workers: int = 1,
    address: str | None = None,
) -> pd.DataFrame:
    """Episodes of a validated checkpoint spread over `workers` Ray actors (EpisodeWorker;
    in-process when 1 and no cluster `address` is given), progress on stderr. The rows are
    the same however many workers ran them."""
    jobs = [(terrain, s) for terrain in terrains for s in episode_seeds(seed, episodes)]
    rows: list[dict] = []
    start = time.monotonic()
    if workers == 1 and address is None:
        policy = checkpoint_policy(checkpoint)
        for job in jobs:
            rows += run_episodes(policy, env_config, [job])
            _progress(len(rows), len(jobs), start)
    else:
        import ray
        from ray.util import ActorPool

        from tuning.cluster import init_ray

        init_ray(address, num_cpus=workers)
        files = ray.put(module_files(checkpoint))  # once, for every worker
        actor = ray.remote(num_cpus=1)(EpisodeWorker)
        pool = ActorPool([actor.remote(files, env_config) for _ in range(workers)])
        # One episode per call, so that the progress line moves and the workers stay busy.
        for episode_rows in pool.map_unordered(lambda worker, job: worker.run.remote(job), jobs):
            rows += episode_rows
            _progress(len(rows), len(jobs), start)
    print(file=sys.stderr)
    frame = pd.DataFrame(rows)
    frame["terrain"] = pd.Categorical(frame["terrain"], categories=list(terrains))
    return frame.sort_values(["terrain", "seed"]).reset_index(drop=True)


def _progress(done: int, total: int, start: float) -> None:
    elapsed = time.monotonic() - start
    eta = elapsed / done * (total - done) if done else float("nan")
    print(
        f"\rdrs evaluate: {done}/{total} episodes, {elapsed:.0f} s, ~{eta:.0f} s left",
        end="",
        file=sys.stderr,
    )


def finished_without_falling(episodes: pd.DataFrame) -> pd.Series:
    """The `finished` column; for episodes.csv written before it existed, derived from the
    distance (the finish line is C.FINISH_X, i.e. this far from the start) and `fallen`."""
    if "finished" in episodes:
        return episodes["finished"].astype(bool)
    return (episodes["distance"] >= C.COURSE_LENGTH - 1e-6) & ~episodes["fallen"].astype(bool)


def summarize(episodes: pd.DataFrame, reward_scale: float = 1.0) -> pd.DataFrame:
    """Per terrain: success, failure (= 1 - success), falling (part of failure) and
    finished-without-falling rates with 95 % Wilson intervals, success at the return
    thresholds of SUCCESS_THRESHOLDS (unscaled returns: episodes.csv's are scaled by the
    env's `reward_scale`), and the most common gait."""
    rows = []
    for terrain, group in episodes.groupby("terrain", sort=False, observed=True):
        n, successes, falls = len(group), int(group["success"].sum()), int(group["fallen"].sum())
        finished = finished_without_falling(group)
        row = {"terrain": terrain, "episodes": n}
        counts = (
            ("success", successes),
            ("failure", n - successes),
            ("falling", falls),
            ("finished", int(finished.sum())),
        )
        for name, count in counts:
            low, high = wilson_interval(count, n)
            row.update({f"{name}_rate": count / n, f"{name}_low": low, f"{name}_high": high})
        for threshold in SUCCESS_THRESHOLDS:
            beats = group["return"] > threshold * reward_scale
            row[f"success_at_{threshold}"] = float((finished & beats).mean())
        row.update(
            mean_return=float(group["return"].mean()),
            mean_distance=float(group["distance"].mean()),
            mean_x_velocity=float(group["mean_x_velocity"].mean()),
            gait=str(group["gait"].mode().iloc[0]),
        )
        rows.append(row)
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class EvaluationRecord:
    """An evaluation directory's evaluation.yaml: what was evaluated (the run's experiment
    and training seed, from its run record; the checkpoint and its training iteration),
    in which env, on which episodes, and when. Paths are relative to the directory, so
    that a results directory can move."""

    experiment: str | None  # None: the checkpoint had no run record
    training_seed: int | None
    run_record: str | None
    checkpoint: str
    iteration: int  # the checkpoint's training iteration
    env_config: dict
    terrains: tuple[str, ...]
    episodes_per_terrain: int
    seeds: str
    policy: str
    evaluated: str  # ISO time

    FILE: ClassVar[str] = "evaluation.yaml"
    SUMMARY: ClassVar[str] = "summary.csv"

    @classmethod
    def is_evaluation_dir(cls, directory: pathlib.Path) -> bool:
        """Whether `drs evaluate` wrote the directory (its record and summary are there)."""
        return (directory / cls.FILE).is_file() and (directory / cls.SUMMARY).is_file()

    @classmethod
    def read(cls, directory: pathlib.Path) -> "EvaluationRecord":
        """The record of an evaluation directory; ConfigError for one that is damaged or
        of an older format."""
        path = pathlib.Path(directory) / cls.FILE
        try:
            info = yaml.safe_load(path.read_text())
        except (yaml.YAMLError, UnicodeDecodeError) as error:
            raise ConfigError(f"{directory}: damaged evaluation ({str(error).splitlines()[0]})") from None
        names = [field.name for field in fields(cls)]
        if not isinstance(info, dict) or set(info) != set(names):
            raise ConfigError(
                f"{path}: damaged evaluation, or one of an older drs (it holds {', '.join(names)}): "
                "evaluate the checkpoint again with drs evaluate"
            )
        return cls(**{**info, "terrains": tuple(info["terrains"])})

    def write(self, directory: pathlib.Path) -> pathlib.Path:
        path = pathlib.Path(directory) / self.FILE
        record = {**asdict(self), "terrains": list(self.terrains)}
        path.write_text(yaml.safe_dump(record, sort_keys=False))
        return path

    def run(self, directory: pathlib.Path) -> RunRecord | None:
        """The run record of the evaluated checkpoint's run (None for a checkpoint without one)."""
        if self.run_record is None:
            return None
        return RunRecord.read(str((pathlib.Path(directory) / self.run_record).parent))

    @property
    def env(self) -> EnvConfig:
        return EnvConfig(**self.env_config)

    @property
    def threshold(self) -> float:
        """The success threshold in the units of episodes.csv's returns (of the scaled reward)."""
        return self.env.scaled_success_threshold


def evaluation_title(evaluation_dir: pathlib.Path) -> str:
    """A figure's title for an evaluation: the row, its training seed and iteration (as
    recorded), never a path: "exp6, seed 1, iteration 1000"; a results row named for a
    variant keeps its name in front: "exp6_lean: exp6, seed 0, iteration 250"."""
    record = EvaluationRecord.read(evaluation_dir)
    row = evaluation_dir.resolve().parent.name
    parts = [record.experiment or row]
    if record.training_seed is not None:
        parts.append(f"seed {record.training_seed}")
    parts.append(f"iteration {record.iteration}")
    title = ", ".join(parts)
    plain = (record.experiment, f"{record.experiment}_seed{record.training_seed}")
    named_for_a_variant = record.experiment and row.startswith(record.experiment) and row not in plain
    return f"{row}: {title}" if named_for_a_variant else title


def writable_directory(out_dir: pathlib.Path) -> None:
    """Create `out_dir` or say in one line why it cannot be written, before any episode."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise PermissionError(f"--out {out_dir}: {error.strerror}") from None
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise PermissionError(f"--out {out_dir}: not writable")


def write(checkpoint: pathlib.Path, out_dir: pathlib.Path, **options: Any) -> list[pathlib.Path]:
    """episodes.csv, summary.csv and evaluation.yaml (the experiment and its training
    seed from the run record, the checkpoint, env_config, terrain seeds); paths in
    evaluation.yaml are relative to it, so that a results directory can move."""
    checkpoint, out_dir = pathlib.Path(checkpoint).resolve(), pathlib.Path(out_dir)
    validate_checkpoint(checkpoint)
    """episodes.csv, summary.csv and evaluation.yaml (EvaluationRecord: the experiment and
    its training seed from the run record, the checkpoint and its iteration, env_config,
    terrain seeds)."""
    checkpoint, out_dir = pathlib.Path(checkpoint).resolve(), pathlib.Path(out_dir)
    validate_checkpoint(checkpoint)
    writable_directory(out_dir)
    env_config = checkpoint_env_config(checkpoint)
    episodes = run_evaluation(checkpoint, env_config, **options)
    seed = options.get("seed", EVALUATION_SEED)
    count = options.get("episodes", EPISODES_PER_TERRAIN)
    paths = [out_dir / "episodes.csv", out_dir / EvaluationRecord.SUMMARY]
    episodes.to_csv(paths[0], index=False)
    summarize(episodes, EnvConfig(**env_config).reward_scale).to_csv(paths[1], index=False)
    run_record_path = record_path_of(checkpoint)
    run = RunRecord.read(str(run_record_path.parent)) if run_record_path else None
    relative = functools.partial(os.path.relpath, start=out_dir.resolve())
    record = EvaluationRecord(
        experiment=run.experiment_name if run else None,
        training_seed=run.seed if run else None,
        iteration=checkpoints.training_iteration(checkpoint),
        checkpoint=relative(checkpoint),
        run_record=relative(run_record_path) if run_record_path else None,
        env_config=env_config,
        terrains=tuple(options.get("terrains", TERRAIN_KINDS)),
        episodes_per_terrain=count,
        seeds=f"{seed}..{seed + count - 1}",
        policy="deterministic (the Gaussian's mean)",
        evaluated=datetime.datetime.now().isoformat(timespec="seconds"),
    )
    return [*paths, record.write(out_dir)]
