"""`drs run` on a real two-node Ray cluster on loopback: the env runners land on the
second node, and the test stops only the processes it started."""

import json
import os
import pathlib
import subprocess
import sys
import tempfile

import pytest
import yaml

from tests.test_tune_e2e import NO_COMPILE, tiny_exp6
from tuning.run_record import RUN_RECORD_FILE

WORKER_RESOURCE = "rollout_node"  # a custom resource only the second node has
# The nodes of the Ray that init_ray starts without an address.
OWN_RAY = "import ray; from tuning.cluster import init_ray; init_ray(num_cpus=1); print(len(ray.nodes()))"


@pytest.fixture
def two_node_cluster(monkeypatch):
    """A head node (1 CPU) and a worker node (1 CPU, 2 WORKER_RESOURCE), separate raylets:
    the algorithm takes the head's CPU, the 2 env runners half a CPU each on the worker.
    Not recorded as this machine's current Ray (/tmp/ray/ray_current_cluster, which
    ray.cluster_utils writes and removes): every ray.init() without an address on the
    machine, another test's or a user's, would join it while the test runs."""
    import ray._common.utils
    import ray._private.utils
    from ray.cluster_utils import Cluster

    monkeypatch.setattr(ray._private.utils, "write_ray_address", lambda *args, **kwargs: None)
    monkeypatch.setattr(ray._common.utils, "reset_ray_address", lambda *args, **kwargs: None)

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1}, enable_token_auth=False)
    worker = cluster.add_node(num_cpus=1, resources={WORKER_RESOURCE: 2})
    cluster.wait_for_nodes()
    processes = [
        info.process
        for node in cluster.list_all_nodes()
        for infos in node.all_processes.values()
        for info in infos
    ]
    yield cluster, worker
    cluster.shutdown()
    for process in processes:  # every raylet, GCS, ... this fixture started has exited
        process.wait(timeout=30)


def _cluster_run(drs, storage: str, address_args: list[str], env: dict[str, str] | None = None):
    pin_runners = ["--set", f"custom_resources_per_env_runner={{{WORKER_RESOURCE}: 1}}"]
    return tiny_exp6(drs, storage, 1, *address_args, *pin_runners, *NO_COMPILE, env=env)


def _placement(run_dir: pathlib.Path) -> dict:
    (result_file,) = run_dir.glob("PPO_*/result.json")
    return json.loads(result_file.read_text().splitlines()[-1])["drs"]


def test_run_on_a_two_node_cluster_places_env_runners_on_the_worker(two_node_cluster, drs, tmp_path):
    cluster, worker = two_node_cluster
    head_id, worker_id = cluster.head_node.node_id, worker.node_id

    status, output = _cluster_run(drs, str(tmp_path / "runs"), ["--address", cluster.address]).wait(300)
    assert status == 0, output
    placement = _placement(tmp_path / "runs" / "exp6")
    assert placement["env_runner_nodes"] == worker_id
    assert placement["algorithm_node"] == head_id and placement["num_nodes"] == 2

    # Its checkpoint evaluated by Ray tasks on the cluster.
    (checkpoint,) = (tmp_path / "runs" / "exp6").glob("PPO_*/checkpoint_000000")
    evaluation = tmp_path / "evaluation"
    status, output = drs(
        "evaluate", str(checkpoint), "--episodes", "2", "--terrain", "flat", "--workers", "2",
        "--address", cluster.address, "--out", str(evaluation),
    ).wait(300)  # fmt: skip
    assert status == 0, output
    assert len((evaluation / "episodes.csv").read_text().splitlines()) == 3  # header + 2 episodes

    # Without --address or $RAY_ADDRESS, a Ray of its own, even where `ray start` recorded
    # this cluster as the machine's current one (which ray.init() without an address joins).
    with tempfile.TemporaryDirectory(prefix="ray") as temp:  # short: Ray's socket paths
        (pathlib.Path(temp) / "ray").mkdir()
        (pathlib.Path(temp) / "ray" / "ray_current_cluster").write_text(cluster.address)
        environment = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
        own = subprocess.run(
            [sys.executable, "-c", OWN_RAY],
            env={**environment, "RAY_TMPDIR": temp},
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert own.returncode == 0, own.stderr
    assert own.stdout.split() == ["1"]  # one node: its own, not the cluster's two

    # The same through $RAY_ADDRESS, with the storage given as a URI.
    uri = f"file://{tmp_path / 'uri_runs'}"
    status, output = _cluster_run(drs, uri, [], env={"RAY_ADDRESS": cluster.address}).wait(300)
    assert status == 0, output
    assert f"drs resume {uri}/exp6" in output
    run_dir = tmp_path / "uri_runs" / "exp6"
    assert _placement(run_dir)["env_runner_nodes"] == worker_id
    assert yaml.safe_load((run_dir / RUN_RECORD_FILE).read_text())["name"] == "exp6"


def test_unreachable_cluster_is_one_line_and_exit_2(drs, tmp_path):
    status, output = drs(
        "run",
        "experiments/thesis.yaml",
        "--only",
        "exp6",
        "--address",
        "127.0.0.1:1",
        "--storage",
        str(tmp_path),
    ).wait(120)
    assert status == 2, output
    assert "cannot reach the Ray cluster at 127.0.0.1:1" in output


def test_storage_uri_with_an_unknown_scheme_is_one_line_and_exit_2(drs):
    status, output = drs(
        "run", "experiments/thesis.yaml", "--only", "exp6", "--storage", "nosuch://bucket/runs"
    ).wait(120)
    assert status == 2, output
    assert output.startswith("drs: error: --storage nosuch://bucket/runs") and output.count("\n") == 1
