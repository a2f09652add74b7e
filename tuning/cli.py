"""The `drs` command line.

drs run FILE [--only NAME ...] [--set KEY=VALUE ...] [--stop-iters N] [--storage DIR|URI] [--address ADDR]
        [--max-concurrent N] [--seeds S ...] [--restore CHECKPOINT] [--verbose]
drs resume DIR|URI [--address ADDR] [--verbose]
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
import contextlib
import os
import pathlib
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any, NoReturn

from envs.constants import TARGET_VELOCITY
from envs.terrain import TERRAIN_KINDS

if TYPE_CHECKING:
    from tuning.experiment import Experiment

DEFAULT_STORAGE = "runs"
DEFAULT_FIGURES = pathlib.Path("figures")  # drs plot's output for figures without a source directory


def _add_selection(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=pathlib.Path, help="experiment YAML file")
    parser.add_argument("--only", action="append", metavar="NAME", help="only this experiment (repeatable)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a value: a dotted path, relative to `config` unless it starts with an entry key "
        "(e.g. --set lr=1e-4, --set env_config.penalty=static, --set stop.training_iteration=5)",
    )
    parser.add_argument("--stop-iters", type=int, metavar="N", help="stop after N training iterations")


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
    run = commands.add_parser("run", help="run experiments of a YAML file through Ray Tune")
    _add_selection(run)
    run.add_argument(
        "--storage",
        default=DEFAULT_STORAGE,
        help="results directory; on a cluster a shared directory or a URI Tune accepts (s3://...)",
    )
    _add_address(run)
    run.add_argument(
        "--max-concurrent",
        type=int,
        metavar="N",
        help="experiments run side by side, each in its own process (default: one per CPU core)",
    )
    run.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        metavar="S",
        help="train each experiment once per seed, side by side as --max-concurrent allows; "
        "seed S's run goes to STORAGE/seedS/NAME",
    )
    run.add_argument(
        "--restore",
        metavar="CHECKPOINT",
        help="continue from a checkpoint of another run (e.g. committed under results/, or its "
        "s3://... URI) in a new run",
    )
    run.add_argument(
        "--verbose", action="store_true", help="Tune's own configuration dump and status tables too"
    )
    run.add_argument(
        "--dry-run",
        action="store_true",
        help="check the file, the overrides, --seeds, --restore and --storage, print each run's "
        "directory, and start nothing (no Ray)",
    )
    resume = commands.add_parser("resume", help="continue an interrupted run from its last checkpoint")
    resume.add_argument("run_dir", help="the run directory (or URI) drs run printed")
    _add_address(resume)
    resume.add_argument("--verbose", action="store_true", help="Tune's own output too")
    validate = commands.add_parser("validate", help="check an experiment file without running it")
    _add_selection(validate)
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
    evaluate.add_argument("--episodes", type=int, default=100, help="episodes per terrain kind")
    evaluate.add_argument(
        "--terrain",
        nargs="+",
        choices=TERRAIN_KINDS,
        default=list(TERRAIN_KINDS),
        help="terrain kinds to evaluate on",
    )
    evaluate.add_argument(
        "--seed", type=int, help="first terrain seed: seeds S .. S+N-1 (default: 1000, the test protocol's)"
    )
    evaluate.add_argument("--workers", type=int, default=1, help="Ray worker processes")
    _add_address(evaluate)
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
    publish.add_argument("--episodes", type=int, default=100, help="episodes per terrain kind")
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


def _add_address(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--address",
        help="an existing Ray cluster (host:port or auto; for a remote cluster submit drs as a Ray Job "
        "instead, docker/README.md: Tune advises against ray://) (default: $RAY_ADDRESS, else a local Ray)",
    )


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
    training = kinds.add_parser("training", help="figures 4.1 / 4.16a-b: return and entropy")
    training.add_argument("source", type=pathlib.Path, help="run directory or learning_curve.csv")
    training.add_argument("--window", type=int, default=20, help="smoothing window, iterations")
    compare = kinds.add_parser("compare", help="several runs' learning curves, to the iteration all reached")
    compare.add_argument("sources", type=pathlib.Path, nargs="+", help="run directories, learning_curve.csv")
    compare.add_argument("--labels", nargs="+", help="one name per source (default: the directory names)")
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
    for parser in (training, compare, over_seeds, test, episode, gait, reward, response):
        default = "the source directory" if parser in (training, test) else DEFAULT_FIGURES
        parser.add_argument("--out", type=pathlib.Path, help=f"output directory (default: {default})")


def _resolved_experiments(args: argparse.Namespace) -> dict[str, "Experiment"]:
    from tuning import experiment

    entries = experiment.select(experiment.load_file(args.file), args.only)
    overrides = list(args.set)
    if args.stop_iters is not None:
        if args.stop_iters < 1:
            raise experiment.ConfigError(f"--stop-iters must be positive, got {args.stop_iters}")
        overrides.append(f"stop.training_iteration={args.stop_iters}")
    resolved = {
        name: experiment.Experiment.from_entry(name, experiment.apply_overrides(entry, overrides))
        for name, entry in entries.items()
    }
    for resolved_experiment in resolved.values():
        _validate_with_rllib(resolved_experiment)
    return resolved


def _validate_with_rllib(experiment: "Experiment") -> None:
    """RLlib's own consistency checks of the PPO config (minibatch <= batch, fragments that
    fill the batch, ...), before any Ray process starts: its first line, exit 2."""
    import logging

    from tuning.experiment import ConfigError
    from tuning.runner import build_ppo_config

    # validate() logs "You are running PPO on the new API stack!" (a notice, not about the
    # file) through this logger; the validation's own output is the one line or nothing.
    config_logger = logging.getLogger("ray.rllib.algorithms.algorithm_config")
    level = config_logger.level
    config_logger.setLevel(logging.ERROR)
    try:
        build_ppo_config(experiment).validate()
    except ValueError as error:
        raise ConfigError(f"experiment {experiment.name!r}: {str(error).splitlines()[0]}") from None
    finally:
        config_logger.setLevel(level)


def _run(args: argparse.Namespace) -> int:
    from tuning import runner
    from tuning.experiment import ConfigError

    if args.seeds is not None:
        _check_seeds(args)
        if len(args.seeds) == 1:  # one run: in this process, as --set seed=S would
            args.set, args.storage = [*args.set, f"seed={args.seeds[0]}"], _seed_storage(args, args.seeds[0])
            args.seeds = None
    experiments = _resolved_experiments(args)
    if args.max_concurrent is not None and args.max_concurrent < 1:
        raise ConfigError(f"--max-concurrent must be positive, got {args.max_concurrent}")
    if args.restore is not None:
        experiments = _with_restore(experiments, args.restore)
    jobs = {name: ["--only", name, "--storage", args.storage] for name in experiments}
    from tuning import storage

    storage.check(args.storage, "--storage")  # an unknown scheme, a missing bucket: before Ray
    if args.dry_run:
        return _dry_run(args, experiments)
    if args.seeds is not None:
        jobs = {
            f"{name}_seed{seed}": [
                "--only",
                name,
                "--set",
                f"seed={seed}",
                "--storage",
                _seed_storage(args, seed),
            ]
            for name in experiments
            for seed in args.seeds
        }
    concurrent = min(len(jobs), args.max_concurrent or os.cpu_count() or 1)
    if len(jobs) > 1:
        return _run_side_by_side(args, jobs, concurrent)
    status = 0
    for name, selected in experiments.items():
        results, run_dir = runner.run_experiment(selected, args.storage, args.address, args.verbose)
        code = _report(name, results, run_dir)
        if code == INTERRUPTED:
            return code
        status = status or code
    return status


def _dry_run(args: argparse.Namespace, experiments: dict[str, "Experiment"]) -> int:
    """What `drs run` would start: one line per run, after every check that needs no Ray."""
    seeds = args.seeds or [None]
    for name, experiment in experiments.items():
        for seed in seeds:
            storage = args.storage if seed is None else _seed_storage(args, seed)
            chosen = experiment.seed if seed is None else seed
            stop = experiment.stop.get("training_iteration")
            print(
                f"drs: would run {name!r} (seed {chosen}, {stop} iterations) in {storage.rstrip('/')}/{name}"
                + (f" on the Ray cluster at {args.address}" if args.address else "")
            )
    return 0


def _check_seeds(args: argparse.Namespace) -> None:
    """--seeds: distinct non-negative seeds, not with --set seed= or --restore."""
    from tuning.experiment import ConfigError

    if any(seed < 0 for seed in args.seeds):
        raise ConfigError(f"--seeds must be non-negative, got {args.seeds}")
    if len(set(args.seeds)) != len(args.seeds):
        raise ConfigError(f"--seeds names a seed twice: {args.seeds}")
    if any(override.split("=", 1)[0].strip() in ("seed", "config.seed") for override in args.set):
        raise ConfigError("--seeds and --set seed=... both choose the seed: give one of them")
    if args.restore is not None:
        raise ConfigError("--seeds starts new runs from scratch; --restore continues one run")


def _seed_storage(args: argparse.Namespace, seed: int) -> str:
    """Where seed `seed`'s run goes: a seedS folder of --storage (runs/seed1/exp2)."""
    return f"{args.storage.rstrip('/')}/seed{seed}"


def _with_restore(experiments: dict[str, "Experiment"], location: str) -> dict[str, "Experiment"]:
    """The experiment, set to start from the checkpoint at `location` (a path or URI),
    which must hold a policy for the same env and network as the experiment builds. A URI
    is checked in the local mirror and restored from the object store by the trial,
    wherever it runs."""
    from analysis.episode import checkpoint_config, validate_checkpoint
    from tuning import storage
    from tuning.experiment import ConfigError

    if len(experiments) != 1:
        raise ConfigError(
            f"--restore continues one experiment; select it with --only ({len(experiments)} selected)"
        )
    local = storage.pull_checkpoint(location, "--restore").resolve()  # a URI's files into the mirror
    checkpoint = location if storage.is_remote(location) else str(local)
    try:
        validate_checkpoint(local)
    except FileNotFoundError as error:
        raise ConfigError(str(error)) from None
    ((name, selected),) = experiments.items()
    saved = checkpoint_config(local)
    if saved.get("env") != selected.env:
        raise ConfigError(
            f"--restore {checkpoint}: a checkpoint of {saved.get('env')!r}, not of {name}'s env"
        )
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    for key in ("fcnet_hiddens", "fcnet_activation"):
        default = getattr(DefaultModelConfig(), key)
        wanted = _plain(selected.config.get("_model_config", {}).get(key, default))
        found = _plain(saved.get("_model_config", {}).get(key, default))
        if wanted != found:
            raise ConfigError(
                f"--restore {checkpoint}: its network has {key} {found}, {name} builds {wanted}"
            )
    return {name: selected.restoring(checkpoint)}


def _plain(value: Any) -> Any:
    """A model setting as comparable data: tuples (as RLlib may save them) as lists."""
    return list(value) if isinstance(value, (list, tuple)) else value


def _run_side_by_side(args: argparse.Namespace, jobs: dict[str, list[str]], concurrent: int) -> int:
    """Each job (an experiment, or an experiment with one of --seeds) as its own `drs run`
    (its own Ray, its own trial; `jobs`: label -> its --only, --set seed and --storage),
    at most `concurrent` at a time: on 2 cores two appendix-A trials fill the core that
    one trial's learner leaves idle (BENCHMARKS.md). Output per job in a log file in
    --storage (a remote one's in its local mirror, uploaded beside the runs as they go)."""
    from tuning import storage

    logs = storage.local_path(args.storage)
    logs.mkdir(parents=True, exist_ok=True)
    shared = [str(args.file)]
    for override in args.set:
        shared += ["--set", override]
    if args.stop_iters is not None:
        shared += ["--stop-iters", str(args.stop_iters)]
    if args.address:
        shared += ["--address", args.address]
    if args.verbose:
        shared.append("--verbose")
    names = list(jobs)
    waiting, running, status = list(names), {}, 0
    print(f"drs: {len(names)} runs, {concurrent} at a time", flush=True)
    uploaded = time.monotonic()
    # A job started with `&` by a script inherits SIGINT ignored; this process stops its
    # runs on Ctrl-C, `kill -INT` and SIGTERM (raised as SIGINT), so it must hear it.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        while waiting or running:
            while waiting and len(running) < concurrent:
                name = waiting.pop(0)
                log = logs / f"{name}.log"
                command = [
                    sys.executable,
                    "-m",
                    "tuning.cli",
                    "run",
                    *shared,
                    *jobs[name],
                    "--max-concurrent",
                    "1",
                ]
                # Its own session, so that a terminal's Ctrl-C reaches it once, through this process.
                # A Ctrl-C while it starts waits until it is registered, so that it is passed on.
                with _ctrl_c_deferred(), log.open("w") as output:
                    child = subprocess.Popen(
                        command, stdout=output, stderr=subprocess.STDOUT, start_new_session=True
                    )
                    running[name] = (child, log)
                print(f"drs: {name}: started, output in {_log_location(log, args.storage)}", flush=True)
            time.sleep(1)
            if time.monotonic() - uploaded >= LOG_UPLOAD_SECONDS:
                _upload_logs([log for _, log in running.values()], args.storage)
                uploaded = time.monotonic()
            for name, (process, log) in list(running.items()):
                if process.poll() is None:
                    continue
                del running[name]
                _upload_logs([log], args.storage)
                status = max(status, _exit_status(process.returncode))  # 2 bad input, 130 interrupted
                _print_outcome(name, process, log)
    except KeyboardInterrupt:  # Ctrl-C, `kill -INT` or SIGTERM of this process
        _stop_children([process for process, _ in running.values()])
        _upload_logs([log for _, log in running.values()], args.storage)
        for name, (process, log) in running.items():
            _print_outcome(name, process, log)
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
    return status


LOG_UPLOAD_SECONDS = 30  # how often running side-by-side runs' logs go to a remote --storage


def _log_location(log: pathlib.Path, location: str) -> str:
    """Where a side-by-side run's log can be read: the file, and for a remote --storage
    its copy there."""
    from tuning import storage

    if not storage.is_remote(location):
        return str(log)
    return f"{log} (in {location.rstrip('/')}/{log.name} every {LOG_UPLOAD_SECONDS} s and at its end)"


def _upload_logs(logs: list[pathlib.Path], location: str) -> None:
    """Side-by-side runs' logs into a remote --storage, beside the runs (nothing to do for a
    local one, where they are written); an upload that fails is a warning, the runs go on."""
    from tuning import storage

    try:
        storage.push(logs, location)
    except OSError as error:
        print(f"drs: warning: logs not uploaded to {location} ({error})", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _ctrl_c_deferred() -> Iterator[None]:
    """A Ctrl-C inside the block takes effect at its end, as a KeyboardInterrupt."""
    pressed: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda number, frame: pressed.append(number))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if pressed:
        raise KeyboardInterrupt


def _exit_status(returncode: int) -> int:
    """A child's status as a shell reports it: killed by signal N is 128 + N."""
    return 128 - returncode if returncode < 0 else returncode


def _print_outcome(name: str, process: subprocess.Popen, log: pathlib.Path) -> None:
    """A finished side-by-side run's last line about itself (iterations, or how to resume)."""
    summary = [line for line in log.read_text().splitlines() if line.startswith(f"drs: {name}:")]
    print(summary[-1] if summary else f"drs: {name}: exited {process.returncode}, see {log}", flush=True)


def _stop_children(children: list[subprocess.Popen]) -> None:
    """Passes each Ctrl-C on to the side-by-side runs: the first lets each checkpoint its
    iteration and stop (tuning/interrupt.py), a second stops them at once."""
    try:
        for child in children:
            child.send_signal(signal.SIGINT)
        for child in children:
            child.wait()
    except KeyboardInterrupt:
        for child in children:
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
        for child in children:
            child.wait()


INTERRUPTED = 130  # the shell's status for Ctrl-C
TERMINATED = 143  # ... and for SIGTERM
_terminated = False


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM (a scheduler's or `kill`'s stop) does what Ctrl-C does: the trials
    checkpoint their iteration and stop, Tune saves the experiment state and returns, so
    that `drs resume` continues (side-by-side runs pass it on to each run)."""

    def handler(signum: int, frame: Any) -> None:
        global _terminated
        _terminated = True
        signal.raise_signal(signal.SIGINT)  # drs's Ctrl-C handler, or KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _terminated_status(status: int) -> int:
    return TERMINATED if _terminated and status == INTERRUPTED else status


def _report(name: str, results, run_dir: str) -> int:
    """The final line per trial; exit status 1 if a trial failed, 130 if the run was
    interrupted (a trial's last result is not its last: Tune returns normally on Ctrl-C)."""
    from tuning import checkpoints

    errors = results.errors
    unfinished = [r for r in results if r.error is None and not (r.metrics or {}).get("done", False)]
    for result in results:
        metrics = result.metrics or {}
        runners = metrics.get("env_runners", {})
        print(
            f"drs: {name}: {metrics.get('training_iteration', 0)} iterations, "
            f"return {runners.get('episode_return_mean', float('nan')):.1f}, "
            f"success {runners.get('success_rate', float('nan')):.2f}, "
            f"distance {runners.get('distance', float('nan')):.1f} m, "
            f"checkpoint {checkpoints.location_of(result.checkpoint) if result.checkpoint else None}"
        )
    if errors:
        for error in errors:
            print(f"drs: {name}: trial failed: {_failure_reason(error)}", file=sys.stderr)
        print(f"drs: {name}: {len(errors)} trial(s) failed; see {run_dir}", file=sys.stderr)
        if all("TrainingFailure" in str(error) for error in errors):  # resuming would repeat it
            print(f"drs: {name}: fix what the line above names and run again", file=sys.stderr)
        else:
            print(f"drs: continue with: drs resume {run_dir}", file=sys.stderr)
        return 1
    if unfinished:
        print(f"drs: {name}: interrupted; continue with: drs resume {run_dir}", file=sys.stderr)
        return INTERRUPTED
    return 0


def _failure_reason(error: BaseException) -> str:
    """One line for a failed trial: a TrainingFailure's message (tuning/callbacks.py), else
    the last line of the error Tune kept (its traceback is in the trial's error.txt)."""
    text = str(error)
    reasons = re.findall(r"TrainingFailure: (.+)", text)
    if reasons:
        return reasons[-1].strip()
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else type(error).__name__


def _report_files(args: argparse.Namespace) -> int:
    from tuning.experiment import ConfigError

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


def _evaluate(args: argparse.Namespace) -> int:
    from analysis import evaluation
    from tuning.experiment import ConfigError

    _check_evaluation_options(args.episodes, args.workers, args.address)
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed must be non-negative, got {args.seed}")
    from analysis.episode import validate_checkpoint
    from tuning import run_record, storage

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
                seed=evaluation.EVALUATION_SEED if args.seed is None else args.seed,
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
    from tuning.experiment import ConfigError

    if episodes < 1 or workers < 1:
        raise ConfigError("--episodes and --workers must be positive")
    cores = os.cpu_count() or 1
    if address is None and workers > cores:  # each worker holds a policy and a simulator
        raise ConfigError(f"--workers {workers}: this machine has {cores} CPU cores (more: --address)")


def _publish(args: argparse.Namespace) -> int:
    from analysis.publish import publish
    from tuning import storage
    from tuning.experiment import ConfigError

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
    import pandas as pd
    import yaml

    from tuning.experiment import ConfigError

    for directory in directories:
        if not (directory / "summary.csv").is_file() or not (directory / "evaluation.yaml").is_file():
            raise ConfigError(f"{directory}: not a drs evaluate directory (summary.csv, evaluation.yaml)")
        try:
            info = yaml.safe_load((directory / "evaluation.yaml").read_text())
            columns = pd.read_csv(directory / "summary.csv", nrows=0).columns
        except (yaml.YAMLError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as error:
            raise ConfigError(f"{directory}: damaged evaluation ({str(error).splitlines()[0]})") from None
        if not isinstance(info, dict) or not {"terrain", "success_rate", "falling_rate"} <= set(columns):
            raise ConfigError(
                f"{directory}: damaged evaluation (evaluation.yaml is not a mapping, or summary.csv lacks "
                "terrain, success_rate or falling_rate): evaluate the checkpoint again with drs evaluate"
            )


def _table(args: argparse.Namespace) -> int:
    from analysis import tables
    from tuning.experiment import ConfigError

    _check_evaluation_dirs(args.results)
    try:
        frame = tables.build_table(args.results, args.table, paper=args.paper, duplicates=args.duplicates)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    print(tables.render(frame, args.format, args.table), end="")
    return 0


def _seeds(args: argparse.Namespace) -> int:
    from analysis import seeds
    from tuning.experiment import ConfigError

    _check_evaluation_dirs(args.results)
    try:
        frame = seeds.per_seed(args.results)
        aggregated = seeds.aggregate(frame, args.resamples)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    print(seeds.render(frame, aggregated, args.format), end="")
    return 0


def _results(args: argparse.Namespace) -> int:
    from analysis import results
    from tuning.experiment import ConfigError

    if not args.results.is_dir():
        raise ConfigError(f"--results {args.results}: no such directory")
    try:
        print(f"drs: wrote {results.write(args.results, args.out, args.force)}")
    except results.FewerRows as error:
        raise ConfigError(str(error)) from None
    return 0


def _plot(args: argparse.Namespace) -> int:
    from analysis import figures
    from analysis.evaluation import evaluated_threshold, evaluation_title
    from analysis.learning_curve import read_training_curves, recorded_threshold
    from tuning import run_record
    from tuning.experiment import ConfigError

    out = args.out or DEFAULT_FIGURES
    if args.figure in ("training", "test") and not args.source.exists():
        raise ConfigError(f"{args.source}: no such file or directory")
    try:
        if args.figure == "training":
            curves = read_training_curves(args.source)
            run_dir = args.source.parent if args.source.is_file() else args.source
            threshold = recorded_threshold(run_record.read(str(run_dir)))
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
            figure = figures.evaluation_figure(episodes, title, evaluated_threshold(directory))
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
    from tuning.experiment import ConfigError

    labels = args.labels or [_run_label(source) for source in args.sources]
    if len(labels) != len(args.sources):
        raise ConfigError(f"--labels: {len(labels)} names for {len(args.sources)} sources")
    for source in args.sources:
        if not source.exists():
            raise ConfigError(f"{source}: no such file or directory")
    curves = {label: read_training_curves(source) for label, source in zip(labels, args.sources)}
    return figures.save(figures.comparison_figure(curves, args.window), out, args.name)


def _plot_seeds(args: argparse.Namespace, out: pathlib.Path) -> list[pathlib.Path]:
    from analysis import figures
    from analysis.learning_curve import read_training_curves
    from tuning.experiment import ConfigError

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
    from analysis import figures
    from analysis.episode import load_policy, run_episode

    policy, env_config = load_policy(args.source)
    gait = args.figure == "gait"
    episode = run_episode(policy, env_config, args.terrain, args.seed, render=gait, max_steps=args.max_steps)
    name = "open-loop" if args.source == "open-loop" else pathlib.Path(args.source).name
    title = f"{name}, {args.terrain} seed {args.seed} ({episode.steps} steps)"
    if gait:
        return figures.save(figures.gait_figure(episode, title), out, "gait")
    return figures.episode_figures(episode, title, out)


def _render(args: argparse.Namespace) -> int:
    from analysis.video import render
    from tuning.experiment import ConfigError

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


def _feasibility(args: argparse.Namespace) -> int:
    from analysis.feasibility import report
    from tuning.experiment import ConfigError

    if args.episodes < 1:
        raise ConfigError("--episodes must be positive")
    try:
        print(report(args.sources, args.episodes, args.terrain), end="")
    except FileNotFoundError as error:
        raise ConfigError(str(error)) from None
    return 0


def _critic(args: argparse.Namespace) -> int:
    from analysis.critic import critic_statistics
    from analysis.episode import validate_checkpoint
    from tuning.experiment import ConfigError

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


def _tensorboard(args: argparse.Namespace) -> int:
    from analysis.dashboard import write_runs
    from tuning.experiment import ConfigError

    try:
        write_runs(args.results, args.out)
    except (FileNotFoundError, ValueError) as error:
        raise ConfigError(str(error)) from None
    print(f"drs: open it with: tensorboard --logdir {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from tuning.experiment import ConfigError

    try:
        if args.command == "validate":
            for name in _resolved_experiments(args):
                print(f"drs: {args.file}: {name}: ok")
            return 0
        if args.command == "run":
            with _terminate_as_interrupt():
                return _terminated_status(_run(args))
        if args.command in ("curve", "pbt-report"):
            return _report_files(args)
        if args.command == "evaluate":
            return _evaluate(args)
        if args.command == "publish":
            return _publish(args)
        if args.command == "table":
            return _table(args)
        if args.command == "seeds":
            return _seeds(args)
        if args.command == "results":
            return _results(args)
        if args.command == "plot":
            return _plot(args)
        if args.command == "render":
            return _render(args)
        if args.command == "feasibility":
            return _feasibility(args)
        if args.command == "critic":
            return _critic(args)
        if args.command == "tensorboard":
            return _tensorboard(args)
        from tuning import runner, storage

        storage.check(args.run_dir, "")  # a missing bucket, an object store that does not answer
        with _terminate_as_interrupt():
            results, run_dir = runner.resume(args.run_dir, args.address, args.verbose)
            return _terminated_status(_report(run_dir.rstrip("/").rsplit("/", 1)[-1], results, run_dir))
    except ConfigError as error:
        print(f"drs: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("drs: interrupted; resume with: drs resume <run directory>", file=sys.stderr)
        return TERMINATED if _terminated else INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
