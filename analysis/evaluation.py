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
from typing import Any

import numpy as np
import pandas as pd
import yaml

from analysis.episode import (
    Policy,
    checkpoint_env_config,
    checkpoint_policy,
    load_module,
    module_path,
    module_policy,
    run_episode,
    validate_checkpoint,
)
from envs import constants as C
from envs.config import EnvConfig
from envs.constants import LEG_NAMES
from envs.terrain import TERRAIN_KINDS
from tuning import checkpoints, run_record

CRAWLING_SPEED = 0.5  # m/s: figure 4.5b, "the crawling agent (at < 0.5 m/s)"
# Gaits (gait_measures, gait_label). Legs: 0 front-left, 1 front-right, 2 rear-left, 3
# rear-right. Each gait: the pairs that move together, the pairs that move against each other.
LEG_PAIRS = {
    "diagonal_a": (0, 3),
    "diagonal_b": (1, 2),
    "lateral_left": (0, 2),
    "lateral_right": (1, 3),
    "front": (0, 1),
    "rear": (2, 3),
}
GAITS = {
    "trotting": (("diagonal_a", "diagonal_b"), ("front", "rear", "lateral_left", "lateral_right")),
    "pacing": (("lateral_left", "lateral_right"), ("front", "rear", "diagonal_a", "diagonal_b")),
    "bounding": (("front", "rear"), ("lateral_left", "lateral_right", "diagonal_a", "diagonal_b")),
}
GAIT_IN_PHASE = 0.5  # |correlation| of two hips' commanded angles that counts as (anti-)phase
GAIT_SETTLE_STEPS = C.POLICY_HZ  # the first second, the start from rest, is left out
DRAG_DUTY = 0.95  # a foot on the ground this share of the time is dragged
DRAG_SWING = 0.05  # rad: a hip that swings less than this does not step
Z_95 = 1.959963984540054
# Return thresholds of summary.csv's success_at_<T> columns: what the policy does, beside
# the thesis's one threshold (300, the success column).
SUCCESS_THRESHOLDS = (0, 100, 200, 300)
# First terrain seed of the test protocol (seeds 1000-1099), for the library and `drs
# evaluate` alike: training draws its terrains from the trial's seed (0) onwards.
EVALUATION_SEED = 1000


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if trials == 0:
        return (float("nan"), float("nan"))
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return (max(0.0, centre - half), min(1.0, centre + half))


def gait_measures(joint_targets: np.ndarray, foot_contacts: np.ndarray) -> dict[str, float]:
    """The numbers a gait is read from, after the first second (the start from rest):
    the correlation of the commanded hip angles of each pair of legs (+1: in phase, -1:
    in anti-phase), each foot's duty factor (share of steps in contact), each hip's swing
    (standard deviation, rad) and the stride frequency (the hips' dominant frequency, Hz).
    The commanded angles, not the reached ones: the PD controller's lag and velocity clip
    blur the reached angles and the contacts of even the open-loop trot beyond reading."""
    hips = np.asarray(joint_targets, dtype=float)[GAIT_SETTLE_STEPS:, 0::2]
    contacts = np.asarray(foot_contacts, dtype=float)[GAIT_SETTLE_STEPS:]
    measures: dict[str, float] = {}
    swings = hips.std(axis=0) if len(hips) > 1 else np.zeros(C.NUM_LEGS)
    for name, (a, b) in LEG_PAIRS.items():
        moving = len(hips) > 2 and min(swings[a], swings[b]) > 1e-9
        measures[f"sync/{name}"] = (
            float(np.corrcoef(hips[:, a], hips[:, b])[0, 1]) if moving else float("nan")
        )
    for leg in range(C.NUM_LEGS):
        measures[f"duty/{LEG_NAMES[leg]}"] = float(contacts[:, leg].mean()) if len(contacts) else float("nan")
        measures[f"swing/{LEG_NAMES[leg]}"] = float(swings[leg])
    if len(hips) > 2:
        spectrum = np.abs(np.fft.rfft(hips - hips.mean(axis=0), axis=0)).sum(axis=1)
        frequencies = np.fft.rfftfreq(len(hips), 1 / C.POLICY_HZ)
        measures["stride_hz"] = float(frequencies[1 + np.argmax(spectrum[1:])])
    else:
        measures["stride_hz"] = float("nan")
    return measures


def gait_label(measures: dict[str, float], mean_x_velocity: float) -> str:
    """The thesis's gait column: "crawling" below 0.5 m/s (figure 4.5b); "dragging" when a
    foot barely leaves the ground or a hip barely swings; "trotting", "pacing" or
    "bounding" when the pairs of legs that gait moves together correlate by at least
    GAIT_IN_PHASE and the pairs it moves against each other by at most -GAIT_IN_PHASE
    (GAITS); otherwise "skipping", the thesis's word for an irregular gait."""
    if mean_x_velocity < CRAWLING_SPEED:
        return "crawling"
    legs = range(C.NUM_LEGS)
    if any(measures[f"duty/{LEG_NAMES[leg]}"] >= DRAG_DUTY for leg in legs) or any(
        measures[f"swing/{LEG_NAMES[leg]}"] < DRAG_SWING for leg in legs
    ):
        return "dragging"
    for gait, (together, against) in GAITS.items():
        if all(measures[f"sync/{pair}"] >= GAIT_IN_PHASE for pair in together) and all(
            measures[f"sync/{pair}"] <= -GAIT_IN_PHASE for pair in against
        ):
            return gait
    return "skipping"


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
    episodes: int = 100,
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


def summarize(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per terrain: success, failure (= 1 - success), falling (part of failure) and
    finished-without-falling rates with 95 % Wilson intervals, success at the return
    thresholds of SUCCESS_THRESHOLDS, and the most common gait."""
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
            row[f"success_at_{threshold}"] = float((finished & (group["return"] > threshold)).mean())
        row.update(
            mean_return=float(group["return"].mean()),
            mean_distance=float(group["distance"].mean()),
            mean_x_velocity=float(group["mean_x_velocity"].mean()),
            gait=str(group["gait"].mode().iloc[0]),
        )
        rows.append(row)
    return pd.DataFrame(rows)


def evaluated_run(checkpoint: pathlib.Path) -> dict[str, Any]:
    """What evaluation.yaml says of the run a checkpoint belongs to, from its run record:
    the experiment's name, its training seed, the record's path; empty without a record."""
    path = run_record.record_path_of(checkpoint)
    if path is None:
        return {}
    record = yaml.safe_load(path.read_text())
    return {
        "experiment": run_record.experiment_name(record),
        "training_seed": record.get("seed"),
        "run_record": path,
    }


def evaluated_record(evaluation_dir: pathlib.Path) -> dict[str, Any] | None:
    """The run record of an evaluation directory's checkpoint, else of the results
    directory it lies in (results/<row>/evaluation); None where there is neither."""
    checkpoint = evaluated_checkpoint(evaluation_dir)
    record = run_record.of_checkpoint(checkpoint) if checkpoint else None
    beside = evaluation_dir.parent / run_record.RUN_RECORD_FILE
    if record is None and beside.is_file():
        record = yaml.safe_load(beside.read_text())
    return record


def recorded_run(evaluation_dir: pathlib.Path) -> dict[str, Any]:
    """The experiment, training seed and iteration of an evaluation directory's checkpoint: as its
    evaluation.yaml says, else from the run record (evaluated_record; evaluations written
    before evaluation.yaml named them). A key nothing names is None."""
    info = yaml.safe_load((evaluation_dir / "evaluation.yaml").read_text())
    checkpoint = evaluated_checkpoint(evaluation_dir)
    record = evaluated_record(evaluation_dir)
    return {
        "experiment": info.get("experiment") or (run_record.experiment_name(record) if record else None),
        "training_seed": info["training_seed"]
        if info.get("training_seed") is not None
        else (record or {}).get("seed"),
        "iteration": checkpoints.training_iteration(checkpoint) if checkpoint else None,
    }


def evaluation_title(evaluation_dir: pathlib.Path) -> str:
    """A figure's title for an evaluation: the row, its training seed and iteration (as
    recorded), never a path: "exp6, seed 1, iteration 1000"; a results row named for a
    variant keeps its name in front: "exp6_lean: exp6, seed 0, iteration 250"."""
    run = recorded_run(evaluation_dir)
    row = evaluation_dir.resolve().parent.name
    parts = [run["experiment"] or row]
    if run["training_seed"] is not None:
        parts.append(f"seed {run['training_seed']}")
    if run["iteration"] is not None:
        parts.append(f"iteration {run['iteration']}")
    title = ", ".join(parts)
    plain = (run["experiment"], f"{run['experiment']}_seed{run['training_seed']}")
    return (
        f"{row}: {title}"
        if run["experiment"] and row.startswith(run["experiment"]) and row not in plain
        else title
    )


def evaluated_checkpoint(evaluation_dir: pathlib.Path) -> pathlib.Path | None:
    """The checkpoint evaluation.yaml names: relative to the evaluation directory or, where
    the two were moved, beside it (results/<row>/checkpoint_N); None where it is neither."""
    info = yaml.safe_load((evaluation_dir / "evaluation.yaml").read_text())
    named = pathlib.Path(str(info.get("checkpoint", "")))
    for candidate in (evaluation_dir / named, evaluation_dir.parent / named.name):
        if (candidate / "algorithm_state.pkl").is_file():
            return candidate
    return None


def evaluated_env_config(evaluation_dir: pathlib.Path) -> EnvConfig:
    """The env_config evaluation.yaml names; the default where there is none."""
    info_path = evaluation_dir / "evaluation.yaml"
    info = yaml.safe_load(info_path.read_text()) if info_path.is_file() else {}
    return EnvConfig(**info.get("env_config", {}))


def evaluated_threshold(evaluation_dir: pathlib.Path) -> float:
    """The success threshold in the units of episodes.csv's returns (of the scaled reward)."""
    return evaluated_env_config(evaluation_dir).scaled_success_threshold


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
    writable_directory(out_dir)
    env_config = checkpoint_env_config(checkpoint)
    episodes = run_evaluation(checkpoint, env_config, **options)
    seed = options.get("seed", EVALUATION_SEED)
    paths = [out_dir / "episodes.csv", out_dir / "summary.csv", out_dir / "evaluation.yaml"]
    episodes.to_csv(paths[0], index=False)
    summarize(episodes).to_csv(paths[1], index=False)
    run = evaluated_run(checkpoint)
    relative = functools.partial(os.path.relpath, start=out_dir.resolve())
    info = {
        **{key: relative(value) if key == "run_record" else value for key, value in run.items()},
        "checkpoint": relative(checkpoint),
        "env_config": env_config,
        "terrains": list(options.get("terrains", TERRAIN_KINDS)),
        "episodes_per_terrain": options.get("episodes", 100),
        "seeds": f"{seed}..{seed + options.get('episodes', 100) - 1}",
        "policy": "deterministic (the Gaussian's mean)",
        "evaluated": datetime.datetime.now().isoformat(timespec="seconds"),
    }
    paths[2].write_text(yaml.safe_dump(info, sort_keys=False))
    return paths
