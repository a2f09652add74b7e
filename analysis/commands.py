"""The reading commands of `drs` (analysis/cli.py reads the command line): evaluation,
publishing, tables, reports, figures, videos and diagnostics of runs and checkpoints.
Each handler checks its arguments, calls the module that does the work (imported where it
is needed, so that `drs --help` starts fast) and turns what that module refuses into a
ConfigError line."""

import argparse
import os
import pathlib

from analysis.protocol import EVALUATION_SEED
from tuning.errors import ConfigError

DEFAULT_FIGURES = pathlib.Path("figures")  # drs plot's output for figures without a source directory


def report_files(args: argparse.Namespace) -> int:

    if args.command == "curve":
        from analysis.learning_curve import export as make
    else:
        from analysis.pbt_report import report as make
    from tuning import storage

    run_dir = storage.pull_run(args.run_dir)  # a URI's files into the local mirror
    try:
        paths = make(run_dir, args.out or run_dir)
    except (FileNotFoundError, ValueError) as error:
        raise ConfigError(str(error)) from None
    written = paths if args.out else storage.push(paths, args.run_dir)
    print("drs: wrote " + ", ".join(map(str, written)))
    return 0


def evaluate(args: argparse.Namespace) -> int:
    from analysis import evaluation

    _check_evaluation_options(args.episodes, args.workers, args.address)
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed must be non-negative, got {args.seed}")
    from tuning import run_record, storage
    from tuning.checkpoints import validate_checkpoint

    checkpoint = storage.pull_checkpoint(args.checkpoint)  # a URI's files into the local mirror
    out_location = args.out or storage.beside(args.checkpoint, f"evaluation_{checkpoint.name}")
    storage.check(out_location, "--out")
    out = storage.local_path(out_location)
    try:
        validate_checkpoint(checkpoint)  # before the lock makes --out
        with run_record.exclusive(out_location):  # two evaluations into one --out: the second refused
            paths = evaluation.write(
                checkpoint,
                out,
                episodes=args.episodes,
                terrains=tuple(args.terrain),
                seed=EVALUATION_SEED if args.seed is None else args.seed,
                workers=args.workers,
                address=args.address,
            )
    except (FileNotFoundError, PermissionError) as error:  # before any episode ran
        raise ConfigError(str(error)) from None
    except OSError as error:  # the lock could not make --out (a file in the way)
        raise ConfigError(f"--out {out}: cannot be written ({error.strerror})") from None
    summary = evaluation.pd.read_csv(paths[1])  # summary.csv, as written
    print(summary.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print("drs: wrote " + ", ".join(storage.push(paths, out_location)))
    return 0


def _check_evaluation_options(episodes: int, workers: int, address: str | None = None) -> None:

    if episodes < 1 or workers < 1:
        raise ConfigError("--episodes and --workers must be positive")
    cores = os.cpu_count() or 1
    if address is None and workers > cores:  # each worker holds a policy and a simulator
        raise ConfigError(f"--workers {workers}: this machine has {cores} CPU cores (more: --address)")


def publish(args: argparse.Namespace) -> int:
    from analysis.publish import publish
    from tuning import storage

    if not args.checkpoint_only:
        _check_evaluation_options(args.episodes, args.workers)
    run_dir = storage.pull_run(args.run_dir, with_checkpoints=True)  # a URI's files into the local mirror
    try:
        paths = publish(run_dir, args.out, args.checkpoint_only, args.episodes, args.workers)
    except (FileNotFoundError, PermissionError, ValueError) as error:
        raise ConfigError(str(error)) from None
    print(f"drs: wrote {len(paths)} paths under {args.out}; to commit them: git add {args.out}")
    return 0


def _check_evaluation_dirs(directories: list[pathlib.Path]) -> None:
    """Each a `drs evaluate` directory whose record and summary read (ConfigError else)."""
    import pandas as pd

    from analysis.evaluation import EvaluationRecord

    for directory in directories:
        if not EvaluationRecord.is_evaluation_dir(directory):
            raise ConfigError(f"{directory}: not a drs evaluate directory (summary.csv, evaluation.yaml)")
        EvaluationRecord.read(directory)
        try:
            columns = pd.read_csv(directory / EvaluationRecord.SUMMARY, nrows=0).columns
        except (UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as error:
            raise ConfigError(f"{directory}: damaged evaluation ({str(error).splitlines()[0]})") from None
        if not {"terrain", "success_rate", "falling_rate"} <= set(columns):
            raise ConfigError(
                f"{directory}: damaged evaluation (summary.csv lacks terrain, success_rate or "
                "falling_rate): evaluate the checkpoint again with drs evaluate"
            )


def table(args: argparse.Namespace) -> int:
    from analysis import tables

    _check_evaluation_dirs(args.results)
    try:
        frame = tables.build_table(args.results, args.table, paper=args.paper, duplicates=args.duplicates)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    print(tables.render(frame, args.format, args.table), end="")
    return 0


def seeds(args: argparse.Namespace) -> int:
    from analysis import seeds

    _check_evaluation_dirs(args.results)
    try:
        frame = seeds.per_seed(args.results)
        aggregated = seeds.aggregate(frame, args.resamples)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    print(seeds.render(frame, aggregated, args.format), end="")
    return 0


def results(args: argparse.Namespace) -> int:
    from analysis import results

    if not args.results.is_dir():
        raise ConfigError(f"--results {args.results}: no such directory")
    print(f"drs: wrote {results.write(args.results, args.out, args.force)}")  # FewerRows: a DrsError
    return 0


def plot(args: argparse.Namespace) -> int:
    from analysis import figures
    from analysis.evaluation import EvaluationRecord, evaluation_title
    from analysis.learning_curve import read_training_curves, recorded_threshold
    from tuning.run_record import RunRecord

    out = args.out or DEFAULT_FIGURES
    if args.figure in ("training", "test") and not args.source.exists():
        raise ConfigError(f"{args.source}: no such file or directory")
    try:
        if args.figure == "training":
            curves = read_training_curves(args.source)
            run_dir = args.source.parent if args.source.is_file() else args.source
            threshold = recorded_threshold(RunRecord.read(str(run_dir)))
            figure = figures.training_figure(curves, run_dir.resolve().name, threshold, args.window)
            paths = figures.save(figure, args.out or run_dir, "training")
        elif args.figure == "compare":
            paths = _plot_compare(args, out)
        elif args.figure == "seeds":
            paths = _plot_seeds(args, out)
        elif args.figure == "test":
            directory = args.source if args.source.is_dir() else args.source.parent
            episodes = figures.pd.read_csv(directory / "episodes.csv")
            title = evaluation_title(directory)
            figure = figures.evaluation_figure(episodes, title, EvaluationRecord.read(directory).threshold)
            paths = figures.save(figure, args.out or directory, "test")
        elif args.figure in ("episode", "gait"):
            paths = _plot_episode(args, out)
        elif args.figure == "velocity-reward":
            paths = figures.save(figures.velocity_reward_figure(args.target), out, "velocity_reward")
        else:
            if min(args.frequencies) < 1:
                raise ConfigError("--frequencies must be at least 1 Hz")
            paths = figures.save(figures.pd_response_figure(args.frequencies), out, "pd_response")
    except (FileNotFoundError, ValueError) as error:
        raise ConfigError(str(error)) from None
    print("drs: wrote " + ", ".join(map(str, paths)))
    return 0


def _plot_compare(args: argparse.Namespace, out: pathlib.Path) -> list[pathlib.Path]:
    from analysis import figures
    from analysis.learning_curve import read_training_curves

    labels = args.labels or [_run_label(source) for source in args.sources]
    if len(labels) != len(args.sources):
        raise ConfigError(f"--labels: {len(labels)} names for {len(args.sources)} sources")
    for source in args.sources:
        if not source.exists():
            raise ConfigError(f"{source}: no such file or directory")
    curves: dict[str, list] = {}
    for label, source in zip(labels, args.sources):  # sources with one label: that row's seeds
        curves.setdefault(label, []).append(read_training_curves(source))
    return figures.save(figures.comparison_figure(curves, args.window), out, args.name)


def _plot_seeds(args: argparse.Namespace, out: pathlib.Path) -> list[pathlib.Path]:
    from analysis import figures
    from analysis.learning_curve import read_training_curves

    labels = args.labels or [_run_label(source) for source in args.sources]
    if len(labels) != len(args.sources):
        raise ConfigError(f"--labels: {len(labels)} names for {len(args.sources)} sources")
    if len(set(labels)) != len(labels):
        raise ConfigError(f"two seeds with one name ({labels}): give --labels")
    curves = {}
    for label, source in zip(labels, args.sources):
        curve = source / "learning_curve.csv" if (source / "learning_curve.csv").is_file() else source
        if not curve.exists():
            raise ConfigError(f"{source}: no such file or directory")
        curves[label] = read_training_curves(curve)
    title = args.title or labels[0]
    return figures.save(figures.seeds_figure(curves, title, args.window), out, args.name)


def _run_label(source: pathlib.Path) -> str:
    return (source.parent if source.is_file() else source).resolve().name


def _plot_episode(args: argparse.Namespace, out: pathlib.Path) -> list[pathlib.Path]:
    """`drs plot episode` (joints, torques, PD errors) or `drs plot gait` (frames, footfalls)."""
    from analysis import episode_figures, figures
    from analysis.episode import load_policy, run_episode

    policy, env_config = load_policy(args.source)
    gait = args.figure == "gait"
    episode = run_episode(policy, env_config, args.terrain, args.seed, render=gait, max_steps=args.max_steps)
    name = "open-loop" if args.source == "open-loop" else pathlib.Path(args.source).name
    title = f"{name}, {args.terrain} seed {args.seed} ({episode.steps} steps)"
    if gait:
        return figures.save(episode_figures.gait_figure(episode, title), out, "gait")
    return episode_figures.episode_figures(episode, title, out)


def render(args: argparse.Namespace) -> int:
    from analysis.video import render

    if args.every < 1 or (args.max_steps is not None and args.max_steps < 1):
        raise ConfigError("--every and --max-steps must be positive")
    try:
        episode = render(args.source, args.out, args.terrain, args.seed, args.every, args.max_steps)
    except (FileNotFoundError, ValueError) as error:
        raise ConfigError(str(error)) from None
    info = episode.final_info
    print(
        f"drs: wrote {args.out}: {episode.steps} steps, distance {info['distance']:.1f} m, "
        f"return {sum(episode.rewards):.1f}, fallen {info['fallen']}, success {info['success']}"
    )
    return 0


def feasibility(args: argparse.Namespace) -> int:
    from analysis.feasibility import report

    if args.episodes < 1:
        raise ConfigError("--episodes must be positive")
    try:
        print(report(args.sources, args.episodes, args.terrain), end="")
    except FileNotFoundError as error:
        raise ConfigError(str(error)) from None
    return 0


def critic(args: argparse.Namespace) -> int:
    from analysis.critic import critic_statistics
    from tuning.checkpoints import validate_checkpoint

    if args.episodes < 1:
        raise ConfigError("--episodes must be positive")
    for checkpoint in args.checkpoints:
        try:
            validate_checkpoint(checkpoint.resolve())
        except FileNotFoundError as error:
            raise ConfigError(str(error)) from None
        stats = critic_statistics(checkpoint, args.episodes, args.terrain)
        print(
            f"drs: {checkpoint}: {stats['states']} states, V mean {stats['value_mean']:.2f} "
            f"std {stats['value_std']:.4f} (min {stats['value_min']:.2f}, max {stats['value_max']:.2f}); "
            f"{stats['saturated_share']:.0%} of the last tanh layer saturated; value head |w| "
            f"{stats['head_weight_mean_abs']:.3f}, bias {stats['head_bias']:.2f}"
        )
    return 0


def tensorboard(args: argparse.Namespace) -> int:
    from analysis.dashboard import write_runs

    try:
        write_runs(args.results, args.out)
    except (FileNotFoundError, ValueError) as error:
        raise ConfigError(str(error)) from None
    print(f"drs: open it with: tensorboard --logdir {args.out}")
    return 0
