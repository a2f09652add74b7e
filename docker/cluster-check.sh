#!/usr/bin/env bash
# A drs run submitted as a Ray Job to a two-node Ray cluster whose nodes do not have the
# project: both nodes run from a Python environment that has Ray (with its dashboard, which
# serves Ray Jobs) and the project's dependencies but not envs/, tuning/ or analysis/; the
# code reaches them only through docker/runtime_env.yaml (the repository as the job's
# working directory). The env runners are pinned to the second node; the check passes when
# the job succeeds and result.json says they ran there. Two minutes or so; run from the
# repository root with the project's virtual environment (make test installs it):
#   bash docker/cluster-check.sh [.venv]
# Its own Ray lives in a temporary RAY_TMPDIR, so it neither joins nor is joined by another
# Ray on the machine, and it stops only what it started.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${1:-.venv}
work=$(mktemp -d /tmp/drs-cluster-check.XXXX)  # short: Ray's socket paths live under it
trap 'rm -rf "$work"' EXIT

# The bare environment: the project's packages as a plain path entry (its .pth files, the
# project's editable install among them, are not run), Ray's dashboard packages beside them.
"$venv/bin/python" -m venv --without-pip "$work/bare"
site=$("$work/bare/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
"$venv/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])" >"$site/project-dependencies.pth"
dashboard=$("$venv/bin/python" -c "
from importlib.metadata import requires
print(' '.join(r.split(';')[0].replace(' ', '') for r in requires('ray') if 'extra == \"default\"' in r))")
# shellcheck disable=SC2086  # one argument per requirement
"$venv/bin/python" -m pip install --quiet --target "$work/ray-default" $dashboard
echo "$work/ray-default" >"$site/zz-ray-default.pth"  # after the project's: its versions win

mkdir "$work/ray" "$work/elsewhere"
cd "$work/elsewhere"  # not the repository: the driver and the nodes cannot import it from here
PATH="$work/bare/bin:$PATH" RAY_TMPDIR="$work" env -u PYTHONPATH -u RAY_ADDRESS \
  "$work/bare/bin/python" - "$OLDPWD" "$work/runs" <<'EOF'
import json, pathlib, socket, sys, time

import yaml
from ray.cluster_utils import Cluster
from ray.job_submission import JobStatus, JobSubmissionClient

repo, storage = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
try:
    import envs
    sys.exit(f"not a bare environment: it imports envs from {envs.__file__}")
except ModuleNotFoundError:
    print("drs cluster check: this environment cannot import envs; Ray", __import__("ray").__version__)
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
    runtime_env.pop("pip")  # this environment has the packages; installing them is minutes and GBs
    runtime_env["working_dir"] = str(repo)  # `.` in the file: ray job submit runs in the repository
    settings = [
        "train_batch_size=200", "minibatch_size=100", "num_epochs=1", "num_envs_per_env_runner=1",
        "rollout_fragment_length=100", "checkpoint_config.checkpoint_frequency=1",
        "'_model_config.fcnet_hiddens=[32, 32]'", "learner_config_dict.compile_update=false",
        "'custom_resources_per_env_runner={rollout_node: 1}'",
    ]
    entrypoint = (
        f"python -m tuning.cli run experiments/thesis.yaml --only exp6 --stop-iters 1 --storage {storage} "
        + " ".join(f"--set {setting}" for setting in settings)
    )
    client = JobSubmissionClient(f"http://127.0.0.1:{port}")
    job = client.submit_job(entrypoint=entrypoint, runtime_env=runtime_env)
    print(f"drs cluster check: submitted {job}: {entrypoint}")
    while (status := client.get_job_status(job)) not in (JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.STOPPED):
        time.sleep(2)
    print(client.get_job_logs(job))
    if status != JobStatus.SUCCEEDED:
        sys.exit(f"drs cluster check: the job ended {status}")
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
