#!/usr/bin/env bash
# A drs run submitted as a Ray Job to a two-node Ray cluster whose nodes do not have the
# project: both nodes run from a Python environment that has Ray (with its dashboard, which
# serves Ray Jobs) and the project's dependencies but not envs/, tuning/ or analysis/; the
# code reaches them only through docker/runtime_env.yaml (the repository as the job's
# working directory). The env runners are pinned to the second node; the check passes when
# the job succeeds and result.json says they ran there. Two minutes or so; run from the
# repository root with the project's virtual environment (make test installs it):
#   bash docker/cluster-check.sh [--pip] [.venv]
# --pip: the nodes' environment has Ray (ray[default], as a stock Ray node) and nothing
# else, and the job's runtime env keeps docker/runtime_env.yaml's pip list, which each node
# installs into a virtualenv of its own (minutes and gigabytes; docker/README.md).
# Its own Ray lives in a temporary RAY_TMPDIR, so it neither joins nor is joined by another
# Ray on the machine, and it stops only what it started.
set -euo pipefail
cd "$(dirname "$0")/.."
mode=shipped-code
if [ "${1:-}" = "--pip" ]; then mode=pip; shift; fi
venv=${1:-.venv}
work=$(mktemp -d /tmp/drs-cluster-check.XXXX)  # short: Ray's socket paths live under it
trap 'rm -rf "$work"' EXIT

if [ "$mode" = pip ]; then
    # Ray alone, at the project's version, from the package index.
    ray_version=$("$venv/bin/python" -c "import ray; print(ray.__version__)")
    "$venv/bin/python" -m venv "$work/bare"
    "$work/bare/bin/python" -m pip install --quiet "ray[default]==$ray_version"
else
    # The project's packages as a plain path entry (its .pth files, the project's editable
    # install among them, are not run), Ray's dashboard packages beside them.
    "$venv/bin/python" -m venv --without-pip "$work/bare"
    site=$("$work/bare/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
    "$venv/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])" >"$site/project-dependencies.pth"
    dashboard=$("$venv/bin/python" -c "
from importlib.metadata import requires
print(' '.join(r.split(';')[0].replace(' ', '') for r in requires('ray') if 'extra == \"default\"' in r))")
    # shellcheck disable=SC2086  # one argument per requirement
    "$venv/bin/python" -m pip install --quiet --target "$work/ray-default" $dashboard
    echo "$work/ray-default" >"$site/zz-ray-default.pth"  # after the project's: its versions win
fi

mkdir "$work/ray" "$work/elsewhere"
cd "$work/elsewhere"  # not the repository: the driver and the nodes cannot import it from here
PATH="$work/bare/bin:$PATH" RAY_TMPDIR="$work" env -u PYTHONPATH -u RAY_ADDRESS \
  "$work/bare/bin/python" - "$OLDPWD" "$work/runs" "$mode" <<'EOF'
import json, os, pathlib, socket, sys, time, urllib.request

import yaml
from ray.cluster_utils import Cluster
from ray.job_submission import JobStatus, JobSubmissionClient

repo, storage, mode = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]), sys.argv[3]
lacking = ["envs"] + (["torch", "pymunk", "gymnasium", "jax"] if mode == "pip" else [])
for module in lacking:
    try:
        __import__(module)
        sys.exit(f"not a bare environment: it imports {module}")
    except ModuleNotFoundError:
        pass
print(f"drs cluster check ({mode}): this environment cannot import {', '.join(lacking)}; Ray", __import__("ray").__version__)


def pip_index_answers(options: list[str]) -> bool:
    """Whether the extra index the runtime env names answers (pip retries one that does not
    for every package it looks up, 13 s each here)."""
    url = options[options.index("--extra-index-url") + 1]
    try:
        urllib.request.urlopen(url, timeout=10).close()
        return True
    except OSError:
        return False


def pip_disk() -> dict[str, int]:
    """Bytes in each node's pip runtime env (a virtualenv with the packages it installed)."""
    sizes = {}
    for directory in pathlib.Path(os.environ["RAY_TMPDIR"]).glob("**/runtime_resources*/pip"):
        files = (pathlib.Path(root) / name for root, _, names in os.walk(directory) for name in names)
        sizes[directory.parent.name] = sum(f.lstat().st_size for f in files)
    return sizes
with socket.socket() as probe:
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
start = time.monotonic()
head = {"num_cpus": 1, "include_dashboard": True, "dashboard_port": port}
cluster = Cluster(initialize_head=True, head_node_args=head, enable_token_auth=False)
# Its own runtime env directory, as on a machine of its own (one host shares the session's).
worker = cluster.add_node(num_cpus=1, resources={"rollout_node": 2}, runtime_env_dir_name="runtime_resources_worker")
cluster.wait_for_nodes()
try:
    runtime_env = yaml.safe_load((repo / "docker" / "runtime_env.yaml").read_text())
    if mode != "pip":
        runtime_env.pop("pip")  # this environment has the packages; installing them is minutes and GBs
    elif not pip_index_answers(runtime_env["pip"]["pip_install_options"]):
        print(f"drs cluster check: {runtime_env['pip'].pop('pip_install_options')} left out: it does not answer here")
    runtime_env["working_dir"] = str(repo)  # `.` in the file: ray job submit runs in the repository
    settings = [
        "train_batch_size=200", "minibatch_size=100", "num_epochs=1", "num_envs_per_env_runner=1",
        "rollout_fragment_length=100", "checkpoint_config.checkpoint_frequency=1",
        "'_model_config.fcnet_hiddens=[32, 32]'", "learner_config_dict.compile_update=false",
        "'custom_resources_per_env_runner={rollout_node: 1}'",
    ]
    entrypoint = (
        f"python -m analysis.cli run experiments/thesis.yaml --only exp6 --stop-iters 1 --storage {storage} "
        + " ".join(f"--set {setting}" for setting in settings)
    )
    client = JobSubmissionClient(f"http://127.0.0.1:{port}")
    job = client.submit_job(entrypoint=entrypoint, runtime_env=runtime_env)
    submitted = time.monotonic()
    print(f"drs cluster check: submitted {job}: {entrypoint}")
    while (status := client.get_job_status(job)) not in (JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.STOPPED):
        time.sleep(2)
    print(client.get_job_logs(job))
    print(f"drs cluster check: the job ended {status} {time.monotonic() - submitted:.0f} s after its submission")
    if mode == "pip":
        sizes = ", ".join(f"{node} {size / 2**30:.2f} GiB" for node, size in pip_disk().items())
        print(f"drs cluster check: pip runtime envs: {sizes}")
    if status != JobStatus.SUCCEEDED:
        sys.exit(f"drs cluster check: the job ended {status}: {client.get_job_info(job).message}")
    (result,) = storage.glob("exp6/PPO_*/result.json")
    placement = json.loads(result.read_text().splitlines()[-1])["drs"]
    if placement["env_runner_nodes"] != worker.node_id:
        sys.exit(f"drs cluster check: env runners on {placement['env_runner_nodes']}, not the worker {worker.node_id}")
    print(
        f"drs cluster check: passed in {time.monotonic() - start:.0f} s: the job {status}, its env runners "
        f"on the second node ({worker.node_id[:12]}), the algorithm on the head ({placement['algorithm_node'][:12]})"
    )
finally:
    cluster.shutdown()
EOF
