"""The `drs` command line.

drs run FILE [--only NAME ...] [--set KEY=VALUE ...] [--stop-iters N] [--storage DIR]
drs resume DIR
drs validate FILE [--only NAME ...] [--set KEY=VALUE ...]
drs curve RUN_DIR [--out DIR]
"""

import argparse
import pathlib
import sys

DEFAULT_STORAGE = pathlib.Path("runs")


def _add_selection(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=pathlib.Path, help="experiment YAML file")
    parser.add_argument(
        "--only", action="append", metavar="NAME", help="run only this experiment (repeatable)"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a value: a dotted path, relative to `config` unless it starts with an entry key "
        "(e.g. --set lr=1e-4, --set env_config.penalty=static, --set stop.training_iteration=5)",
    )
    parser.add_argument("--stop-iters", type=int, metavar="N", help="stop after N training iterations")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drs", description="DRS quadruped experiments on Ray Tune / RLlib")
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="run experiments of a YAML file through Ray Tune")
    _add_selection(run)
    run.add_argument(
        "--storage", type=pathlib.Path, default=DEFAULT_STORAGE, help="results directory (runs/)"
    )
    resume = commands.add_parser("resume", help="continue an interrupted run from its last checkpoint")
    resume.add_argument("run_dir", type=pathlib.Path, help="the run directory drs run printed")
    validate = commands.add_parser("validate", help="check an experiment file without running it")
    _add_selection(validate)
    curve = commands.add_parser("curve", help="learning curves of a run (TensorBoard data) to CSV and PNG")
    curve.add_argument("run_dir", type=pathlib.Path)
    curve.add_argument("--out", type=pathlib.Path, help="output directory (default: the run directory)")
    pbt = commands.add_parser("pbt-report", help="PBT sweep: returns figure, perturbations, best config")
    pbt.add_argument("run_dir", type=pathlib.Path)
    pbt.add_argument("--out", type=pathlib.Path, help="output directory (default: the run directory)")
    evaluate = commands.add_parser("evaluate", help="deterministic policy over fixed terrain seeds: CSVs")
    evaluate.add_argument("checkpoint", type=pathlib.Path)
    evaluate.add_argument("--episodes", type=int, default=100, help="episodes per terrain kind (100)")
    evaluate.add_argument("--terrain", nargs="+", choices=["rough", "flat"], default=["rough", "flat"])
    evaluate.add_argument("--seed", type=int, default=1000, help="first terrain seed (seeds S .. S+N-1)")
    evaluate.add_argument("--workers", type=int, default=1, help="Ray worker processes")
    evaluate.add_argument("--out", type=pathlib.Path, help="default: evaluation_<checkpoint> beside it")
    table = commands.add_parser("table", help="table 4.1, 4.2 or 4.3 from evaluation directories")
    table.add_argument("results", type=pathlib.Path, nargs="+", help="directories written by drs evaluate")
    table.add_argument("--table", choices=["4.1", "4.2", "4.3"], default="4.3")
    table.add_argument("--format", choices=["markdown", "latex", "csv"], default="markdown")
    table.add_argument("--paper", action="store_true", help="add the thesis's numbers and the differences")
    return parser


def _resolved_entries(args: argparse.Namespace) -> dict[str, dict]:
    from tuning import experiment

    entries = experiment.select(experiment.load_file(args.file), args.only)
    overrides = list(args.set)
    if args.stop_iters is not None:
        if args.stop_iters < 1:
            raise experiment.ConfigError(f"--stop-iters must be positive, got {args.stop_iters}")
        overrides.append(f"stop.training_iteration={args.stop_iters}")
    resolved = {name: experiment.apply_overrides(entry, overrides) for name, entry in entries.items()}
    for name, entry in resolved.items():
        experiment.validate(name, entry)
    return resolved


def _run(args: argparse.Namespace) -> int:
    from tuning import runner

    status = 0
    for name, entry in _resolved_entries(args).items():
        results, run_dir = runner.run_experiment(name, entry, args.storage)
        status |= _report(name, results, run_dir)
    return status


def _report(name: str, results, run_dir: pathlib.Path) -> int:
    errors = results.errors
    for result in results:
        metrics = result.metrics or {}
        runners = metrics.get("env_runners", {})
        print(
            f"drs: {name}: {metrics.get('training_iteration', 0)} iterations, "
            f"return {runners.get('episode_return_mean', float('nan')):.1f}, "
            f"success {runners.get('success_rate', float('nan')):.2f}, "
            f"distance {runners.get('distance', float('nan')):.1f} m, "
            f"checkpoint {result.checkpoint.path if result.checkpoint else None}"
        )
    if errors:
        print(f"drs: {name}: {len(errors)} trial(s) failed; see {run_dir}", file=sys.stderr)
        return 1
    return 0


def _report_files(args: argparse.Namespace) -> int:
    from tuning.experiment import ConfigError

    if args.command == "curve":
        from analysis.learning_curve import export as make
    else:
        from analysis.pbt_report import report as make
    if not args.run_dir.is_dir():
        raise ConfigError(f"{args.run_dir}: no such run directory")
    try:
        paths = make(args.run_dir, args.out or args.run_dir)
    except (FileNotFoundError, ValueError) as error:
        raise ConfigError(str(error)) from None
    print("drs: wrote " + ", ".join(map(str, paths)))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from analysis import evaluation
    from tuning.experiment import ConfigError

    if args.episodes < 1 or args.workers < 1:
        raise ConfigError("--episodes and --workers must be positive")
    checkpoint = args.checkpoint.resolve()
    try:
        evaluation.validate_checkpoint(checkpoint)
    except FileNotFoundError as error:
        raise ConfigError(str(error)) from None
    out = args.out or checkpoint.parent / f"evaluation_{checkpoint.name}"
    paths = evaluation.write(
        checkpoint,
        out,
        episodes=args.episodes,
        terrains=tuple(args.terrain),
        seed=args.seed,
        workers=args.workers,
    )
    summary = evaluation.summarize(evaluation.pd.read_csv(paths[0]))
    print(summary.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print("drs: wrote " + ", ".join(map(str, paths)))
    return 0


def _table(args: argparse.Namespace) -> int:
    from analysis import tables
    from tuning.experiment import ConfigError

    for directory in args.results:
        if not (directory / "summary.csv").is_file() or not (directory / "evaluation.yaml").is_file():
            raise ConfigError(f"{directory}: not a drs evaluate directory (summary.csv, evaluation.yaml)")
    try:
        frame = tables.build_table(args.results, args.table, paper=args.paper)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    print(tables.render(frame, args.format), end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from tuning.experiment import ConfigError

    try:
        if args.command == "validate":
            for name in _resolved_entries(args):
                print(f"drs: {args.file}: {name}: ok")
            return 0
        if args.command == "run":
            return _run(args)
        if args.command in ("curve", "pbt-report"):
            return _report_files(args)
        if args.command == "evaluate":
            return _evaluate(args)
        if args.command == "table":
            return _table(args)
        from tuning import runner

        results = runner.resume(args.run_dir)
        return _report(args.run_dir.name, results, args.run_dir)
    except ConfigError as error:
        print(f"drs: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("drs: interrupted; resume with: drs resume <run directory>", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
