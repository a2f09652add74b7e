"""Every `drs` line of README.md runs as written, from a directory laid out like the
repository (experiments/ and the committed results/), with its words as bash expands them
(globs and braces as a user's shell does), with relative paths. Each line runs in this
process, through the function `drs` and `python -m analysis.cli` call (analysis.cli.main): a
process of its own per line cost its imports (Ray, torch, RLlib) 25 times over. Ray is
shut down and the environment put back after each line.

A tiny exp6 run made by the test stands in for `runs/exp6`; the substitutions below are
the only changes to the lines, each for a reason given beside it. `drs run` lines get
`--dry-run` (every check that needs no Ray cluster: file, overrides, seeds, --restore,
--storage), since each would train for hours. A README line that is in none of the lists
fails the test: a new command is covered when it is documented."""

import contextlib
import io
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import traceback

import pytest

REPO = pathlib.Path(__file__).parent.parent
WRITTEN_ROWS = ("exp6",)  # README lines write into results/exp6 (curve, publish): a copy
# (pattern, replacement): the tiny run has checkpoint_000000, not a 1000-iteration run's
# checkpoint_000099; and one episode stands for the protocol's 100.
SUBSTITUTIONS = (
    (r"(runs/exp6/PPO_\*/(evaluation_)?)checkpoint_000099", r"\1checkpoint_000000"),
    (r"--episodes 100\b", "--episodes 1"),
    (r"^(drs publish .*)$", r"\1 --episodes 1"),
    # results/exp6 holds the committed 1000-iteration row, which publish rightly refuses to
    # replace with an older run: the tiny run is published as a row of its own.
    (r"^(drs publish runs/exp6 --out results/)exp6\b", r"\1exp6_tiny"),
    # runs/exp6 is still here, which the archive's resume rightly refuses to unpack over:
    # the next machine's runs/ is another directory.
    (r"^(drs resume \S+\.tar\.xz)$", r"\1 --storage runs/next_machine"),
)
NOT_RUN = {  # line prefix -> why
    "drs pbt-report runs/pbt": "needs a PBT sweep: tests/test_pbt.py runs one and this command on it",
}
SHELL_ONLY = ("make ", "tensorboard ", "source ")  # set-up, a server, the venv


def readme_commands() -> list[str]:
    """The `drs` lines of README.md's bash blocks, without their comments."""
    lines, in_bash = [], False
    for line in (REPO / "README.md").read_text().splitlines():
        if line.startswith("```"):
            in_bash = line.strip() == "```bash"
            continue
        if in_bash and line.strip() and not line.startswith(SHELL_ONLY):
            assert line.startswith("drs "), f"a README command this test does not know: {line!r}"
            lines.append(re.sub(r"\s+#.*$", "", line).strip())
    return lines


def _as_run(line: str) -> str:
    for pattern, replacement in SUBSTITUTIONS:
        line = re.sub(pattern, replacement, line)
    return f"{line} --dry-run" if line.startswith("drs run ") else line


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory) -> pathlib.Path:
    """experiments/ and results/ as in the repository (results/exp6 a copy, the others
    links), and runs/exp6: a 1-iteration exp6 run on a tiny budget."""
    root = tmp_path_factory.mktemp("readme")
    (root / "experiments").symlink_to(REPO / "experiments")
    (root / "results").mkdir()
    for row in (REPO / "results").iterdir():
        if row.name in WRITTEN_ROWS:
            shutil.copytree(row, root / "results" / row.name)
        else:
            (root / "results" / row.name).symlink_to(row)
    # No env runner actors (the trial samples itself): what the lines read of the run is its
    # record, checkpoint and curve, and 2 more processes to start cost most of its time.
    settings = (
        "num_env_runners=0 train_batch_size=200 minibatch_size=100 num_epochs=1 num_envs_per_env_runner=1 "
        "rollout_fragment_length=200 _model_config.fcnet_hiddens=[16,16] env_config.max_episode_steps=60"
    )
    tiny = [part for setting in settings.split() for part in ("--set", setting)]
    training = _drs(root, ["run", "experiments/thesis.yaml", "--only", "exp6", "--stop-iters", "1", *tiny])
    assert training.returncode == 0, training.stdout[-3000:]
    return root


def _drs(cwd: pathlib.Path, arguments: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "analysis.cli", *arguments],
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_readme_commands_are_found_and_every_reason_not_to_run_one_is_current():
    commands = readme_commands()
    assert len(commands) >= 25 and sum(c.startswith("drs run ") for c in commands) >= 7
    for prefix in NOT_RUN:
        assert any(c.startswith(prefix) for c in commands), f"no README line {prefix!r} any more"


def _words(command: str, cwd: pathlib.Path) -> list[str]:
    """The words bash makes of `command` in `cwd` (braces, globs, word splitting)."""
    expanded = subprocess.run(
        ["bash", "-c", f"printf '%s\\0' {command}"], cwd=cwd, capture_output=True, check=True
    ).stdout
    return expanded.decode().split("\0")[:-1]


def _run_in_process(words: list[str]) -> tuple[int, str]:
    """`drs WORDS` through analysis.cli.main here: its exit status and what it printed (a
    traceback as a process would print it, exit 1). Afterwards no Ray, the environment and
    signal handlers as they were."""
    import ray

    from analysis import cli
    from tuning import cluster  # noqa: F401 - as in a drs process, its thread variables set first

    environment, handlers = (
        dict(os.environ),
        {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)},
    )
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
            status = cli.main(words)
    except SystemExit as error:  # argparse's usage errors
        status = error.code if isinstance(error.code, int) else 1
    except Exception:
        status, printed = 1, io.StringIO(printed.getvalue() + traceback.format_exc())
    finally:
        ray.shutdown()
        os.environ.clear()
        os.environ.update(environment)
        for number, handler in handlers.items():
            signal.signal(number, handler)
    return status, printed.getvalue()


def test_the_readme_commands_run_as_written(sandbox, monkeypatch):
    monkeypatch.chdir(sandbox)
    failures = []
    for line in readme_commands():
        if line.startswith(tuple(NOT_RUN)):
            continue
        command = _as_run(line)
        words = _words(command, sandbox)
        assert words[0] == "drs", words
        status, printed = _run_in_process(words[1:])
        if status != 0:
            failures.append(f"{command}\n  exit {status}: {printed[-600:]}")
    assert not failures, "\n".join(failures)
    # What the lines wrote, where a user would look for it.
    assert (sandbox / "results" / "exp6" / "learning_curve.csv").is_file()
    assert (sandbox / "results" / "exp6_tiny" / "evaluation" / "summary.csv").is_file()
    assert (sandbox / "rough3.mp4").stat().st_size > 10_000
    assert any((sandbox / "runs" / "board").iterdir())
