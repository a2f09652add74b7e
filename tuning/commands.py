"""The training commands of `drs` (analysis/cli.py reads the command line): `drs
validate`, `drs run` (in this process, or several runs side by side, each a `drs run` of
its own that this process supervises) and `drs resume`; each run's final lines and exit
status. Ray and RLlib are imported only where a command needs them, so that `drs --help`
and the reading commands start fast."""

import argparse
import os
import pathlib
import re
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from tuning import carry
from tuning.carry import ARCHIVE_SUFFIX
from tuning.errors import INTERRUPTED, ConfigError

if TYPE_CHECKING:
    from tuning.experiment import Experiment

DEFAULT_STORAGE = "runs"
RESUME_HINT = "drs: interrupted; resume with: drs resume <run directory>"


def add_commands(commands: Any) -> None:
    """The parsers of `drs run`, `drs resume` and `drs validate` (`commands`: what
    add_subparsers returned, made to give each parser drs's help format)."""
    run = commands.add_parser("run", help="run experiments of a YAML file through Ray Tune")
    _add_selection(run)
    run.add_argument(
        "--storage",
        default=DEFAULT_STORAGE,
        help="results directory; on a cluster a shared directory or a URI Tune accepts (s3://...)",
    )
    add_address(run)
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
    resume.add_argument(
        "run_dir",
        help=f"the run directory (or URI) drs run printed, or a drs pack archive (*{ARCHIVE_SUFFIX})",
    )
    resume.add_argument(
        "--storage",
        default=DEFAULT_STORAGE,
        help="where an archive's run is unpacked first (default: %(default)s)",
    )
    add_address(resume)
    resume.add_argument("--verbose", action="store_true", help="Tune's own output too")
    pack = commands.add_parser(
        "pack", help="a stopped run as one archive to commit, for drs resume on another machine"
    )
    pack.add_argument("run_dir", type=pathlib.Path, help="the run directory")
    pack.add_argument(
        "--out", type=pathlib.Path, required=True, help=f"the archive, e.g. results/pbt/run{ARCHIVE_SUFFIX}"
    )
    validate = commands.add_parser("validate", help="check an experiment file without running it")
    _add_selection(validate)


def add_address(parser: argparse.ArgumentParser) -> None:
    """--address, for every command that may run on a Ray cluster."""
    parser.add_argument(
        "--address",
        help="an existing Ray cluster (host:port or auto; for a remote cluster submit drs as a Ray Job "
        "instead, docker/README.md: Tune advises against ray://) (default: $RAY_ADDRESS, else a local Ray)",
    )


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


def validate(args: argparse.Namespace) -> int:
    """`drs validate`: every selected experiment checked, no Ray started."""
    for name in _resolved_experiments(args):
        print(f"drs: {args.file}: {name}: ok")
    return 0


def run(args: argparse.Namespace) -> int:
    """`drs run`."""
    return _interruptible(lambda: _run(args))


def resume(args: argparse.Namespace) -> int:
    """`drs resume`: the run continues in its own directory."""
    from tuning import storage
    from tuning.resume import resume as resume_run

    storage.check(args.run_dir, "")  # a missing bucket, an object store that does not answer
    if carry.is_archive(args.run_dir):
        if "://" in args.storage:
            raise ConfigError(f"--storage {args.storage}: an archive is unpacked into a local directory")
        args.run_dir = str(carry.unpack(pathlib.Path(args.run_dir), pathlib.Path(args.storage)))

    def resumed() -> int:
        results, run_dir = resume_run(args.run_dir, args.address, args.verbose)
        return _report(run_dir.rstrip("/").rsplit("/", 1)[-1], results, run_dir)

    return _interruptible(resumed)


def pack(args: argparse.Namespace) -> int:
    """`drs pack`: the run as one archive (tuning/carry.py)."""
    packed = carry.pack(args.run_dir, args.out)
    print(
        f"drs: {args.out}: {packed['trials']} trials, {packed['checkpoints']} checkpoints, "
        f"{packed['bytes'] / 1e6:.1f} MB; on another machine: drs resume {args.out}"
    )
    return 0


def _interruptible(command: Callable[[], int]) -> int:
    """A training command with SIGTERM taken as Ctrl-C (tuning/interrupt.py); its status
    after an interruption is the shell's for the signal that caused it."""
    from tuning import interrupt

    try:
        with interrupt.terminate_as_interrupt():
            return interrupt.interrupted_status(command())
    except KeyboardInterrupt:
        print(RESUME_HINT, file=sys.stderr)
        return interrupt.interrupted_status()


def _resolved_experiments(args: argparse.Namespace) -> dict[str, "Experiment"]:
    """The selected experiments of the file, overrides applied, each checked by drs and by
    RLlib."""
    from tuning import experiment_file
    from tuning.experiment import Experiment

    entries = experiment_file.select(experiment_file.load_file(args.file), args.only)
    overrides = list(args.set)
    if args.stop_iters is not None:
        if args.stop_iters < 1:
            raise ConfigError(f"--stop-iters must be positive, got {args.stop_iters}")
        overrides.append(f"stop.training_iteration={args.stop_iters}")
    resolved = {
        name: Experiment.from_entry(name, experiment_file.apply_overrides(entry, overrides))
        for name, entry in entries.items()
    }
    for resolved_experiment in resolved.values():
        _validate_with_rllib(resolved_experiment)
    return resolved


def _validate_with_rllib(experiment: "Experiment") -> None:
    """RLlib's own consistency checks of the PPO config (minibatch <= batch, fragments that
    fill the batch, ...), before any Ray process starts: its first line, exit 2."""
    import logging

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
        from tuning.side_by_side import run_side_by_side

        return run_side_by_side(args, jobs, concurrent)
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
    from tuning import storage
    from tuning.checkpoints import checkpoint_config, validate_checkpoint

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


def _report(name: str, results, run_dir: str) -> int:
    """The final line per trial; exit status 1 if a trial failed, 130 if the run was
    interrupted (a trial's last result is not its last: Tune returns normally on Ctrl-C)."""
    from tuning.run_record import location_of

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
            f"checkpoint {location_of(result.checkpoint) if result.checkpoint else None}"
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
