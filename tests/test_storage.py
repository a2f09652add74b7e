"""Runs in an object store, end to end, against a real S3-compatible server started here on
loopback (moto's standalone server): `drs run` (also `--restore` from a checkpoint in the
bucket, and side-by-side runs' logs), `drs resume`, `drs evaluate`, `drs curve` and `drs
publish` through `s3://` URIs, and bad storage as one line and exit 2."""

import json
import math
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time

import pytest
import yaml

from analysis import cli
from tests.test_tune_e2e import NO_COMPILE, TINY, TINY_BUDGET
from tuning import checkpoints, side_by_side
from tuning.run_record import RUN_RECORD_FILE

REPO = pathlib.Path(__file__).parent.parent
BUCKET = "drs-runs"
CREDENTIALS = {  # moto accepts any; set so that no AWS lookup (instance metadata) is tried
    "AWS_ACCESS_KEY_ID": "testing",
    "AWS_SECRET_ACCESS_KEY": "testing",
    "AWS_DEFAULT_REGION": "us-east-1",
    "AWS_EC2_METADATA_DISABLED": "true",
}


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def s3_server(tmp_path_factory):
    """moto's S3 server on 127.0.0.1 with an empty bucket BUCKET; the environment that
    points pyarrow (and so Tune and drs) at it."""
    import pyarrow.fs

    port = _free_port()
    log = (tmp_path_factory.mktemp("moto") / "moto.log").open("w")
    server = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    endpoint = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            assert server.poll() is None and time.monotonic() < deadline, "moto's server did not start"
            time.sleep(0.2)
    environment = {**CREDENTIALS, "AWS_ENDPOINT_URL": endpoint}
    saved = {name: os.environ.get(name) for name in environment}
    os.environ.update(environment)  # pyarrow in this process reads them too
    pyarrow.fs.S3FileSystem(endpoint_override=endpoint, allow_bucket_creation=True).create_dir(BUCKET)
    yield environment
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value
    server.terminate()
    server.wait(timeout=30)
    log.close()


def _bucket_files(prefix: str) -> dict[str, int]:
    """The objects under s3://BUCKET/prefix, by their key below it, with their sizes."""
    import pyarrow.fs

    filesystem, path = pyarrow.fs.FileSystem.from_uri(f"s3://{BUCKET}/{prefix}")
    selector = pyarrow.fs.FileSelector(path, recursive=True, allow_not_found=True)
    return {
        info.path[len(path) + 1 :]: info.size
        for info in filesystem.get_file_info(selector)
        if info.type == pyarrow.fs.FileType.File
    }


def _read(key: str) -> bytes:
    import pyarrow.fs

    filesystem, path = pyarrow.fs.FileSystem.from_uri(f"s3://{BUCKET}/{key}")
    with filesystem.open_input_stream(path) as stream:
        return stream.read()


def _local_files(directory: pathlib.Path) -> list[str]:
    return sorted(str(p.relative_to(directory)) for p in directory.rglob("*") if p.is_file())


def _wait_for_line(process, text: str, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.running() and text not in process.log.read_text():
        time.sleep(0.2)
    assert process.running(), f"the run ended before {text!r}: {process.log.read_text()}"


def test_a_run_resume_evaluation_curve_and_publish_through_the_bucket(s3_server, drs, tmp_path):
    """From an empty working directory and an empty home: nothing lands on the local disk
    but caches (the run, its checkpoints and evaluation are in the bucket only)."""
    cwd, home = tmp_path / "cwd", tmp_path / "home"
    cwd.mkdir()
    home.mkdir()
    env = {"HOME": str(home), "XDG_CACHE_HOME": str(home / ".cache")}
    storage, run_uri = f"s3://{BUCKET}/runs", f"s3://{BUCKET}/runs/exp6"
    experiments = str(REPO / "experiments" / "thesis.yaml")

    process = drs(
        "run", experiments, "--only", "exp6", "--stop-iters", "4", "--storage", storage, *TINY, *NO_COMPILE,
        env=env, cwd=cwd,
    )  # fmt: skip
    _wait_for_line(process, "iter 1/4")
    process.send_signal(signal.SIGINT)  # the end of a session: the iteration checkpointed
    status, output = process.wait(180)
    assert status == 130, output
    assert f"continue with: drs resume {run_uri}" in output
    status, output = drs("resume", run_uri, env=env, cwd=cwd).wait(300)
    assert status == 0, output
    assert f"drs: resuming {run_uri}" in output and f"checkpoint {run_uri}/PPO_" in output

    files = _bucket_files("runs/exp6")
    (trial,) = {key.split("/")[0] for key in files if key.startswith("PPO_")}
    results = [json.loads(line) for line in _read(f"runs/exp6/{trial}/result.json").splitlines()]
    assert [r["training_iteration"] for r in results] == [1, 2, 3, 4]  # each iteration once
    record = yaml.safe_load(_read(f"runs/exp6/{RUN_RECORD_FILE}"))
    assert len(record["sessions"]) == 2 and record["sessions"][-1]["iterations_reached"] == 4
    assert record["outcome"]["trials"][trial]["checkpoint"] == f"{run_uri}/{trial}/checkpoint_000003"
    assert f"{trial}/checkpoint_000003/algorithm_state.pkl" in files

    checkpoint = f"{run_uri}/{trial}/checkpoint_000003"
    evaluate = ("evaluate", checkpoint, "--episodes", "2", "--terrain", "flat", "--workers", "2")
    status, output = drs(*evaluate, env=env, cwd=cwd).wait(300)
    assert status == 0, output
    evaluation = f"runs/exp6/{trial}/evaluation_checkpoint_000003"
    assert f"drs: wrote s3://{BUCKET}/{evaluation}/episodes.csv" in output
    assert len(_read(f"{evaluation}/episodes.csv").splitlines()) == 3  # header + 2 episodes
    info = yaml.safe_load(_read(f"{evaluation}/evaluation.yaml"))
    assert info["experiment"] == "exp6" and info["checkpoint"] == "../checkpoint_000003"  # the record read

    status, output = drs("curve", run_uri, env=env, cwd=cwd).wait(120)
    assert status == 0, output
    curve = _read("runs/exp6/learning_curve.csv").decode().splitlines()
    assert [line.split(",")[0] for line in curve[1:]] == ["1", "2", "3", "4"]

    assert _local_files(cwd) == []  # no run directory, no evaluation, no curve here
    # In the home directory: caches (the mirror, XLA's, matplotlib's) and Ray's own token.
    outside_caches = [f for f in _local_files(home) if pathlib.Path(f).parts[0] != ".cache"]
    assert outside_caches == [".ray/auth_token"]

    row = tmp_path / "results" / "exp6"
    publish = ("publish", run_uri, "--out", str(row), "--checkpoint-only")
    status, output = drs(*publish, env=env, cwd=cwd).wait(120)
    assert status == 0, output
    assert (row / "checkpoint_000003" / "algorithm_state.pkl").is_file()
    assert yaml.safe_load((row / RUN_RECORD_FILE).read_text())["name"] == "exp6"
    assert len((row / "learning_curve.csv").read_text().splitlines()) == 5  # header + 4 iterations


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("drs: error: "), captured.err
    return lines[0]


def test_a_missing_bucket_or_checkpoint_is_one_line_and_exit_2_before_ray(s3_server, capsys):
    import ray

    run = ["run", "experiments/thesis.yaml", "--only", "exp6", "--storage", "s3://no-such-bucket/runs"]
    assert cli.main(run) == 2
    assert "--storage s3://no-such-bucket/runs: no bucket 'no-such-bucket'" in _one_error_line(capsys)
    assert cli.main(["resume", "s3://no-such-bucket/runs/exp6"]) == 2
    assert "no bucket 'no-such-bucket'" in _one_error_line(capsys)
    assert cli.main(["evaluate", f"s3://{BUCKET}/nothing/checkpoint_000001"]) == 2
    assert f"s3://{BUCKET}/nothing/checkpoint_000001: no such checkpoint" in _one_error_line(capsys)
    assert cli.main(["curve", f"s3://{BUCKET}/nothing"]) == 2
    assert "no such run directory" in _one_error_line(capsys)
    import pyarrow.fs

    filesystem, path = pyarrow.fs.FileSystem.from_uri(f"s3://{BUCKET}/not-a-checkpoint/file.txt")
    with filesystem.open_output_stream(path) as stream:
        stream.write(b"not a checkpoint")
    assert cli.main(["evaluate", f"s3://{BUCKET}/not-a-checkpoint"]) == 2
    assert "not an RLlib checkpoint" in _one_error_line(capsys)
    assert not ray.is_initialized()


def test_an_object_store_that_does_not_answer_is_one_line_and_exit_2(s3_server, monkeypatch, capsys):
    monkeypatch.setenv("AWS_ENDPOINT_URL", f"http://127.0.0.1:{_free_port()}")  # nobody listens
    run = ["run", "experiments/thesis.yaml", "--only", "exp6", "--storage", f"s3://{BUCKET}/runs"]
    assert cli.main([*run, "--dry-run"]) == 2
    assert "cannot reach the object store" in _one_error_line(capsys)
    assert cli.main(["evaluate", f"s3://{BUCKET}/runs/exp6/trial/checkpoint_000001"]) == 2
    assert "cannot reach the object store" in _one_error_line(capsys)


def test_a_mirrored_run_has_each_trials_newest_complete_checkpoint_and_nothing_stale(
    s3_server, committed_checkpoint, tmp_path, monkeypatch
):
    import pyarrow.fs

    from tuning import storage

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    run_uri = f"s3://{BUCKET}/mirrored/exp6"
    filesystem, run_path = pyarrow.fs.FileSystem.from_uri(run_uri)
    trial = f"{run_path}/PPO_0"
    for name in ("checkpoint_000000", "checkpoint_000001"):
        pyarrow.fs.copy_files(str(committed_checkpoint), f"{trial}/{name}", destination_filesystem=filesystem)
    with filesystem.open_output_stream(f"{trial}/checkpoint_000002/algorithm_state.pkl") as stream:
        stream.write(b"cut short")  # a checkpoint a kill left incomplete
    with filesystem.open_output_stream(f"{trial}/result.json") as stream:
        stream.write(b"{}\n")
    stale = storage.local_path(run_uri) / "PPO_0" / "events.out.tfevents.old"
    stale.parent.mkdir(parents=True)
    stale.write_text("of a run deleted from the bucket")

    mirror = storage.pull_run(run_uri, with_checkpoints=True)
    port = s3_server["AWS_ENDPOINT_URL"].rsplit(":", 1)[1]
    assert mirror == tmp_path / "cache/drs/storage/s3" / f"127.0.0.1_{port}" / BUCKET / "mirrored/exp6"
    assert (mirror / "PPO_0" / "result.json").read_text() == "{}\n"
    assert not stale.exists()
    downloaded = sorted(p.name for p in (mirror / "PPO_0").glob("checkpoint_*"))
    assert downloaded == ["checkpoint_000001", "checkpoint_000002"]  # the older one is not needed
    storage.pull_run(run_uri)  # again, for `drs curve`: the checkpoints mirrored stay
    assert sorted(p.name for p in (mirror / "PPO_0").glob("checkpoint_*")) == downloaded


@pytest.fixture
def bucket_checkpoint(s3_server, committed_checkpoint) -> str:
    """The committed exp6 row in the bucket (checkpoint, run record, learning curve): the
    checkpoint's URI."""
    import pyarrow.fs

    row = f"s3://{BUCKET}/results/exp6"
    filesystem, path = pyarrow.fs.FileSystem.from_uri(row)
    pyarrow.fs.copy_files(
        str(committed_checkpoint), f"{path}/{committed_checkpoint.name}", destination_filesystem=filesystem
    )
    for name in (RUN_RECORD_FILE, "learning_curve.csv"):
        pyarrow.fs.copy_files(
            str(committed_checkpoint.parent / name), f"{path}/{name}", destination_filesystem=filesystem
        )
    return f"{row}/{committed_checkpoint.name}"


def test_a_run_continues_from_a_checkpoint_in_the_bucket(
    s3_server, bucket_checkpoint, committed_checkpoint, drs, tmp_path
):
    """`drs run --restore s3://...`: the trial restores the checkpoint from the bucket (its
    weights, counters, and the entropy window from the row's curve there); nothing local
    but caches."""
    cwd, home = tmp_path / "cwd", tmp_path / "home"
    cwd.mkdir()
    home.mkdir()
    env = {"HOME": str(home), "XDG_CACHE_HOME": str(home / ".cache")}
    reached = checkpoints.training_iteration(committed_checkpoint)
    process = drs(
        "run", str(REPO / "experiments" / "thesis.yaml"), "--only", "exp6", "--stop-iters", str(reached + 1),
        "--storage", f"s3://{BUCKET}/restored", "--restore", bucket_checkpoint, *TINY_BUDGET, *NO_COMPILE,
        "--set", "entropy_convergence.window=3", env=env, cwd=cwd,
    )  # fmt: skip
    status, output = process.wait(300)
    assert status == 0, output
    files = _bucket_files("restored/exp6")
    (trial,) = {key.split("/")[0] for key in files if key.startswith("PPO_")}
    results = [json.loads(line) for line in _read(f"restored/exp6/{trial}/result.json").splitlines()]
    assert [r["training_iteration"] for r in results] == [reached + 1]  # continues after it
    assert results[0]["num_env_steps_sampled_lifetime"] >= reached * 4000  # counters carried on
    assert math.isfinite(results[0]["drs"]["entropy_slope"])  # window from the bucket's curve
    record = yaml.safe_load(_read(f"restored/exp6/{RUN_RECORD_FILE}"))
    assert record["experiment"]["config"]["learner_config_dict"]["restore_from"] == bucket_checkpoint
    assert _local_files(cwd) == []


def test_a_restore_uri_is_checked_as_a_local_checkpoint_is(s3_server, bucket_checkpoint, capsys):
    import pyarrow.fs
    import ray

    run = ["run", "experiments/thesis.yaml", "--only", "exp6", "--dry-run", "--restore"]
    assert cli.main([*run, bucket_checkpoint]) == 0
    capsys.readouterr()
    missing = "s3://no-such-bucket/results/exp6/checkpoint_000099"
    assert cli.main([*run, missing]) == 2
    assert f"--restore {missing}: no bucket 'no-such-bucket'" in _one_error_line(capsys)
    assert cli.main([*run, f"s3://{BUCKET}/nothing/checkpoint_000001"]) == 2
    assert f"--restore s3://{BUCKET}/nothing/checkpoint_000001: no such checkpoint" in _one_error_line(capsys)
    filesystem, path = pyarrow.fs.FileSystem.from_uri(f"s3://{BUCKET}/not-a-checkpoint/file.txt")
    with filesystem.open_output_stream(path) as stream:
        stream.write(b"not a checkpoint")
    assert cli.main([*run, f"s3://{BUCKET}/not-a-checkpoint"]) == 2
    assert "not an RLlib checkpoint" in _one_error_line(capsys)
    narrow = ["--set", "_model_config.fcnet_hiddens=[32, 32]"]
    assert cli.main([*run, bucket_checkpoint, *narrow]) == 2
    expected = "its network has fcnet_hiddens [256, 256], exp6 builds [32, 32]"
    assert f"--restore {bucket_checkpoint}: {expected}" in _one_error_line(capsys)
    other_env = ["--set", "env=CartPole-v1", "--set", "env_config={}"]
    assert cli.main([*run, bucket_checkpoint, *other_env]) == 2
    assert "a checkpoint of 'QuadrupedWalker-v0'" in _one_error_line(capsys)
    assert not ray.is_initialized()


def test_side_by_side_runs_logs_go_beside_the_runs_in_the_bucket(s3_server, tmp_path, monkeypatch, capsys):
    """Each run's log in --storage in the bucket, while it runs and at its end; none in the
    working directory. Each run here is a script that looks for its own log in the bucket."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(side_by_side, "LOG_UPLOAD_SECONDS", 1)
    storage = f"s3://{BUCKET}/side-by-side"
    real_popen = side_by_side.subprocess.Popen

    def a_run_that_reads_its_log(command, **kwargs):
        name = command[command.index("--only") + 1]
        script = (
            f"import time; print('drs: {name}: started', flush=True); time.sleep(4)\n"
            "import pyarrow.fs\n"
            f"filesystem, path = pyarrow.fs.FileSystem.from_uri('{storage}/{name}.log')\n"
            "with filesystem.open_input_stream(path) as stream: seen = b'started' in stream.read()\n"
            f"print('drs: {name}: 1 iterations, its log in the bucket as it ran:', seen)"
        )
        return real_popen([sys.executable, "-c", script], **kwargs)

    monkeypatch.setattr(side_by_side.subprocess, "Popen", a_run_that_reads_its_log)
    args = cli.build_parser().parse_args(["run", "experiments/thesis.yaml", "--storage", storage])
    jobs = {name: ["--only", name, "--storage", storage] for name in ("exp5", "exp6")}
    assert side_by_side.run_side_by_side(args, jobs, 2) == 0
    output = capsys.readouterr().out
    for name in jobs:
        assert f"(in {storage}/{name}.log every 1 s and at its end)" in output
        assert f"drs: {name}: 1 iterations, its log in the bucket as it ran: True" in output
        log = _read(f"side-by-side/{name}.log").decode()
        assert log.splitlines()[-1] == f"drs: {name}: 1 iterations, its log in the bucket as it ran: True"
    assert [path for path in _local_files(tmp_path) if not path.startswith("cache/")] == []
