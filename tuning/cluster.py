"""The Ray cluster a command runs on: this machine or the one at --address, one
torch/OpenMP thread per process, and what a trial may ask of it. Below training and
evaluation alike (`drs run`, `drs evaluate --workers`)."""

import contextlib
import json
import os
import signal
import socket
import threading
from typing import Any

from tuning import ray_version  # noqa: F401 - its import warns where the running Ray is not the pinned one
from tuning.errors import ConfigError
from tuning.storage import ENDPOINT_VARIABLES

# One torch/OpenMP thread per process unless the user says otherwise: on 2 cores the
# learner and the env runners oversubscribe the CPU and an iteration grows from 20 s to
# minutes. Set before torch is imported anywhere in this process; Ray's workers inherit
# the variables (and get them through the runtime env on a cluster). XLA (the learner's
# JAX update, tuning/jax_update.py) reads its thread settings from XLA_FLAGS.
ONE_THREAD = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}
THREAD_VARIABLES = tuple(ONE_THREAD)
for _variable, _value in ONE_THREAD.items():
    os.environ.setdefault(_variable, _value)


def _variables_for_workers() -> dict[str, str]:
    """The thread variables and the object store's endpoint (tuning/storage.py, where set)
    for every worker, less those a Ray Job's own runtime env sets (`ray job submit
    --runtime-env`): Ray refuses a driver runtime env that sets the same variable again,
    and the job's value is what the user chose."""
    from ray._private.runtime_env.constants import RAY_JOB_CONFIG_JSON_ENV_VAR

    job = json.loads(os.environ.get(RAY_JOB_CONFIG_JSON_ENV_VAR, "{}"))
    set_by_job = (job.get("runtime_env") or {}).get("env_vars") or {}
    wanted = [*THREAD_VARIABLES, *(v for v in ENDPOINT_VARIABLES if os.environ.get(v))]
    return {v: os.environ[v] for v in wanted if v not in set_by_job}


@contextlib.contextmanager
def _ray_in_its_own_process_group():
    """Start the local Ray's processes (GCS, raylet, and the workers they start) in a process
    group of their own. systemd, SLURM and `kill -TERM -PGID` stop a job by signalling its
    process group: in drs's group, Ray's GCS died at once, drs waited 60 s for it and no
    trial could checkpoint. In their own group they live on while drs stops like Ctrl-C
    (each trial's iteration checkpointed), and ray.shutdown ends them; if drs is killed,
    Ray's fate sharing (a parent-death signal on Linux) still takes them with it."""
    from ray._private import services

    plain = services.ConsolePopen

    class OwnGroupPopen(plain):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            kwargs.setdefault("process_group", 0)
            super().__init__(*args, **kwargs)

    services.ConsolePopen = OwnGroupPopen
    try:
        yield
    finally:
        services.ConsolePopen = plain


def init_ray(address: str | None = None, num_cpus: int | None = None) -> None:
    """Connect to the Ray cluster at `address` (or $RAY_ADDRESS), or start a local one with
    `num_cpus`."""
    import ray

    if ray.is_initialized():
        return
    runtime_env = {"env_vars": _variables_for_workers()}
    target = address or os.environ.get("RAY_ADDRESS") or None
    connecting = target is not None
    if connecting:
        check_reachable(target)
    # Ray's core installs a C-level SIGTERM handler that aborts the process; the one the
    # command installed (tuning/interrupt.py: SIGTERM stops like Ctrl-C) is put back after it.
    sigterm_handler = signal.getsignal(signal.SIGTERM)
    try:
        with contextlib.nullcontext() if connecting else _ray_in_its_own_process_group():
            ray.init(
                # "local", not None: ray.init(None) joins the cluster a `ray start` (or a
                # test's ray.cluster_utils.Cluster) on this machine last recorded in
                # /tmp/ray/ray_current_cluster; without --address drs starts its own.
                address=target or "local",
                num_cpus=None if connecting else num_cpus,
                runtime_env=runtime_env,
                include_dashboard=None if connecting else False,
                log_to_driver=False,
            )
    except ConnectionError as error:
        raise ConfigError(f"cannot reach the Ray cluster at {target}: {error}") from None
    if callable(sigterm_handler) and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, sigterm_handler)


def check_resources(name: str, config: Any) -> None:
    """Refuse a trial that asks for more of a resource than the whole Ray cluster (this
    machine, or the cluster at --address) has: Tune would leave it pending forever."""
    import ray
    from ray.rllib.algorithms.ppo import PPO

    available = ray.cluster_resources()
    for resource, amount in PPO.default_resource_request(config).required_resources.items():
        if amount > available.get(resource, 0):
            raise ConfigError(
                f"experiment {name!r}: a trial needs {amount:g} {resource}, the Ray cluster has "
                f"{available.get(resource, 0):g} (num_env_runners x num_cpus_per_env_runner + 1 learner)"
            )


def check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast on a host:port nobody listens on (ray.init retries for minutes)."""
    if address in ("auto", "local") or "://" in address or ":" not in address:
        return
    host, _, port = address.rpartition(":")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except (OSError, ValueError) as error:
        raise ConfigError(f"cannot reach the Ray cluster at {address}: {error}") from None
