"""The front door: the `drs` command line. It reads the command line, hands each command to
its handler (COMMANDS) and turns every DrsError into one line and exit status 2. The
training commands are tuning/commands.py's, the reading commands (evaluation, tables,
figures, reports) analysis/commands.py's.

drs run FILE [--only NAME ...] [--set KEY=VALUE ...] [--stop-iters N] [--storage DIR|URI] [--address ADDR]
        [--max-concurrent N] [--seeds S ...] [--restore CHECKPOINT] [--verbose]
drs resume DIR|URI|ARCHIVE [--storage DIR] [--address ADDR] [--verbose]
drs pack RUN_DIR --out ARCHIVE.tar.xz
drs validate FILE [--only NAME ...] [--set KEY=VALUE ...]
drs curve RUN_DIR [--out DIR]
drs pbt-report RUN_DIR [--out DIR]
drs evaluate CHECKPOINT [--episodes 100] [--terrain rough flat] [--seed S] [--workers N]
drs publish RUN_DIR --out results/ROW [--checkpoint-only] [--episodes 100] [--workers N]
drs table EVALUATION_DIR... [--table 4.1|4.2|4.3] [--format markdown|latex|csv] [--paper]
          [--duplicates error|latest|all]
drs seeds EVALUATION_DIR... [--format markdown|csv] [--resamples N]
drs results [--results DIR] [--out RESULTS.md]
drs plot training|test|episode|velocity-reward|pd-response ... [--out DIR]
drs render CHECKPOINT|open-loop [--terrain rough|flat] [--seed S] [--out FILE.mp4|.gif]
drs feasibility [CHECKPOINT|open-loop ...] [--episodes N] [--terrain rough|flat]
drs critic CHECKPOINT... [--episodes N] [--terrain rough|flat]
"""

import argparse
import pathlib
import sys
from collections.abc import Callable
from typing import Any, NoReturn

from analysis import commands as reading
from analysis.protocol import EPISODES_PER_TERRAIN, EVALUATION_SEED
from envs.constants import TARGET_VELOCITY
from envs.terrain import TERRAIN_KINDS
from tuning import commands as training
from tuning.errors import BAD_INPUT, INTERRUPTED, DrsError


def _version() -> str:
    """The package version, and the git commit where the code is a checkout."""
    from importlib import metadata

    from tuning.run_record import git_commit

    try:
        version = metadata.version("drs-quadruped")
    except metadata.PackageNotFoundError:
        version = "unknown"
    commit = git_commit()
    return f"drs {version}" + (f" (git {commit[:12]})" if commit else "")


class _PrintVersion(argparse.Action):
    """--version, worked out only when asked for (it runs git)."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *args: Any) -> None:
        print(_version())
        parser.exit()


class HelpFormat(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default the same way: "(default: X)" after its help, added here where
    the default is a value, written in the help in the same form where it is worked out at
    run time; nothing for flags and unset options."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "(default:" in text or action.default in (None, False, [], argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


HELP_FORMAT = HelpFormat


class _Parser(argparse.ArgumentParser):
    """argparse with bad input as one line, as drs's own checks give it: the problem and
    where the usage is, exit status 2 (argparse prints the whole usage first)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Commands:
    """argparse's subparsers, each made with HELP_FORMAT."""

    def __init__(self, subparsers: Any) -> None:
        self.subparsers = subparsers

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        return self.subparsers.add_parser(name, formatter_class=HELP_FORMAT, **kwargs)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="drs", description="DRS quadruped experiments on Ray Tune / RLlib", formatter_class=HELP_FORMAT
    )
    parser.add_argument("--version", action=_PrintVersion, help="print the version and git commit")
    commands = _Commands(parser.add_subparsers(dest="command", required=True))
    training.add_commands(commands)
    curve = commands.add_parser("curve", help="learning curves of a run (TensorBoard data) to CSV and PNG")
    curve.add_argument("run_dir", help="a run directory (runs/NAME or a URI) or one trial's directory in it")
    curve.add_argument("--out", type=pathlib.Path, help="output directory (default: the run directory)")
    board = commands.add_parser(
        "tensorboard", help="committed learning curves as TensorBoard runs (rows and seeds overlaid)"
    )
    board.add_argument(
        "results", type=pathlib.Path, nargs="+", help="results/ or row directories with a learning_curve.csv"
    )
    board.add_argument("--out", type=pathlib.Path, required=True, help="directory for tensorboard --logdir")
    pbt = commands.add_parser("pbt-report", help="PBT sweep: returns figure, perturbations, best config")
    pbt.add_argument("run_dir", help="the PBT run directory (runs/pbt or a URI)")
    pbt.add_argument("--out", type=pathlib.Path, help="output directory (default: the run directory)")
    evaluate = commands.add_parser("evaluate", help="deterministic policy over fixed terrain seeds: CSVs")
    evaluate.add_argument(
        "checkpoint",
        help="a checkpoint directory (runs/NAME/TRIAL/checkpoint_*, results/ROW/checkpoint_*) or its URI",
    )
    evaluate.add_argument(
        "--episodes", type=int, default=EPISODES_PER_TERRAIN, help="episodes per terrain kind"
    )
    evaluate.add_argument(
        "--terrain",
        nargs="+",
        choices=TERRAIN_KINDS,
        default=list(TERRAIN_KINDS),
        help="terrain kinds to evaluate on",
    )
    evaluate.add_argument(
        "--seed",
        type=int,
        help=f"first terrain seed: seeds S .. S+N-1 (default: {EVALUATION_SEED}, the test protocol's)",
    )
    evaluate.add_argument("--workers", type=int, default=1, help="Ray worker processes")
    training.add_address(evaluate)
    evaluate.add_argument(
        "--out", help="output directory or URI (default: evaluation_<checkpoint> beside it)"
    )
    publish = commands.add_parser(
        "publish", help="a run's checkpoint, record, curve, evaluation, figures and video for results/"
    )
    publish.add_argument("run_dir", help="the run directory drs run wrote (runs/NAME or a URI)")
    publish.add_argument(
        "--out", type=pathlib.Path, required=True, help="the row's directory, e.g. results/exp6"
    )
    publish.add_argument(
        "--checkpoint-only",
        action="store_true",
        help="only the newest checkpoint, the record and the curve (a run still training)",
    )
    publish.add_argument(
        "--episodes", type=int, default=EPISODES_PER_TERRAIN, help="episodes per terrain kind"
    )
    publish.add_argument("--workers", type=int, default=1, help="Ray worker processes for the evaluation")
    table = commands.add_parser("table", help="table 4.1, 4.2 or 4.3 from evaluation directories")
    table.add_argument("results", type=pathlib.Path, nargs="+", help="directories written by drs evaluate")
    table.add_argument(
        "--table", choices=["4.1", "4.2", "4.3"], default="4.3", help="which of the thesis's tables"
    )
    table.add_argument(
        "--format", choices=["markdown", "latex", "csv"], default="markdown", help="output format"
    )
    table.add_argument("--paper", action="store_true", help="add the thesis's numbers and the differences")
    table.add_argument(
        "--duplicates",
        choices=["error", "latest", "all"],
        default="error",
        help="two evaluations of one experiment: refuse (error), keep the latest, or show all",
    )
    seeds = commands.add_parser(
        "seeds", help="several training seeds: each seed's rates, mean and IQM with bootstrap intervals"
    )
    seeds.add_argument("results", type=pathlib.Path, nargs="+", help="directories written by drs evaluate")
    seeds.add_argument("--format", choices=["markdown", "csv"], default="markdown", help="output format")
    seeds.add_argument("--resamples", type=int, default=10_000, help="bootstrap resamples")
    results = commands.add_parser(
        "results", help="RESULTS.md: tables 4.1-4.3 and the conclusions, from results/"
    )
    results.add_argument(
        "--results", type=pathlib.Path, default=pathlib.Path("results"), help="the rows' directory"
    )
    results.add_argument(
        "--out", type=pathlib.Path, default=pathlib.Path("RESULTS.md"), help="the report to write"
    )
    results.add_argument(
        "--force", action="store_true", help="replace a report that has more evaluated rows than this one"
    )
    _add_plot(commands)
    render = commands.add_parser("render", help="record one episode to MP4 or GIF with an overlay")
    _add_episode_source(render)
    render.add_argument("--out", type=pathlib.Path, default=pathlib.Path("episode.mp4"), help="FILE.mp4|.gif")
    render.add_argument("--every", type=int, default=1, help="keep one frame in N (smaller GIFs)")
    feasibility = commands.add_parser(
        "feasibility",
        help="ideal return at constant speed per row and q-double-dot unit (measured penalties)",
    )
    feasibility.add_argument(
        "sources", nargs="*", default=["open-loop"], help='gaits to measure: checkpoints or "open-loop"'
    )
    feasibility.add_argument("--episodes", type=int, default=5, help="episodes per gait (seeds 0..N-1)")
    feasibility.add_argument(
        "--terrain", choices=TERRAIN_KINDS, default="flat", help="terrain of the episodes"
    )
    critic = commands.add_parser("critic", help="a checkpoint's value predictions on its own episodes")
    critic.add_argument("checkpoints", type=pathlib.Path, nargs="+", help="checkpoint directories")
    critic.add_argument("--episodes", type=int, default=5, help="episodes per checkpoint (seeds 0..N-1)")
    critic.add_argument("--terrain", choices=TERRAIN_KINDS, default="rough", help="terrain of the episodes")
    return parser


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be non-negative, got {value}")
    return value


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def _add_episode_source(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", help='a checkpoint directory, or "open-loop" for the untrained trot')
    parser.add_argument("--terrain", choices=TERRAIN_KINDS, default="rough", help="terrain of the episode")
    parser.add_argument("--seed", type=_non_negative, default=0, help="terrain seed")
    parser.add_argument("--max-steps", type=_positive, help="cut the episode after N policy steps")


def _add_plot(commands) -> None:
    plot = commands.add_parser("plot", help="the thesis's figures, PNG and PDF")
    kinds = _Commands(plot.add_subparsers(dest="figure", required=True))
    curves = kinds.add_parser("training", help="figures 4.1 / 4.16a-b: return and entropy")
    curves.add_argument("source", type=pathlib.Path, help="run directory or learning_curve.csv")
    curves.add_argument("--window", type=int, default=20, help="smoothing window, iterations")
    compare = kinds.add_parser("compare", help="several runs' learning curves, to the iteration all reached")
    compare.add_argument("sources", type=pathlib.Path, nargs="+", help="run directories, learning_curve.csv")
    compare.add_argument(
        "--labels",
        nargs="+",
        help="one name per source (default: the directory names); sources with the same name are one "
        "row's seeds: one colour, each seed thin, their mean thick",
    )
    compare.add_argument("--window", type=int, default=10, help="smoothing window, iterations")
    compare.add_argument("--name", default="comparison", help="file name without extension")
    over_seeds = kinds.add_parser("seeds", help="one row's learning curves over training seeds, with a band")
    over_seeds.add_argument(
        "sources",
        type=pathlib.Path,
        nargs="+",
        help="a run directory, results/ROW or learning_curve.csv per seed",
    )
    over_seeds.add_argument("--labels", nargs="+", help="one name per seed (default: the directory names)")
    over_seeds.add_argument("--title", help="the row's name (default: the first source's experiment)")
    over_seeds.add_argument("--window", type=int, default=20, help="smoothing window, iterations")
    over_seeds.add_argument("--name", default="seeds", help="file name without extension")
    test = kinds.add_parser("test", help="figures 4.2 / 4.16: test outcomes of a drs evaluate directory")
    test.add_argument("source", type=pathlib.Path, help="directory with episodes.csv")
    episode = kinds.add_parser("episode", help="figures 4.7-4.8, 3.7-3.8: joints, torques, PD errors")
    _add_episode_source(episode)
    gait = kinds.add_parser("gait", help="the gait column: frames over a stride, footfalls, hip angles")
    _add_episode_source(gait)
    reward = kinds.add_parser("velocity-reward", help="figure 4.9: the velocity reward and its zeros")
    reward.add_argument(
        "--target",
        type=float,
        default=TARGET_VELOCITY,
        help="target x-velocity, m/s",
    )
    response = kinds.add_parser("pd-response", help="figure 3.6: PD response per control frequency")
    response.add_argument(
        "--frequencies",
        type=float,
        nargs="+",
        default=[25, 50, 100, 200],
        metavar="HZ",
        help="PD control frequencies",
    )
    for parser in (curves, compare, over_seeds, test, episode, gait, reward, response):
        default = "the source directory" if parser in (curves, test) else reading.DEFAULT_FIGURES
        parser.add_argument("--out", type=pathlib.Path, help=f"output directory (default: {default})")


# Each command's handler: the parsed arguments -> the exit status.
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "run": training.run,
    "resume": training.resume,
    "pack": training.pack,
    "validate": training.validate,
    "curve": reading.report_files,
    "pbt-report": reading.report_files,
    "tensorboard": reading.tensorboard,
    "evaluate": reading.evaluate,
    "publish": reading.publish,
    "table": reading.table,
    "seeds": reading.seeds,
    "results": reading.results,
    "plot": reading.plot,
    "render": reading.render,
    "feasibility": reading.feasibility,
    "critic": reading.critic,
}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except DrsError as error:
        print(f"drs: error: {error}", file=sys.stderr)
        return BAD_INPUT
    except KeyboardInterrupt:  # the training commands handle their own (tuning/commands.py)
        print("drs: interrupted", file=sys.stderr)
        return INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
