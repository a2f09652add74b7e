"""The committed cluster files are what Ray and KubeRay accept: docker/cluster.yaml against
the schema the Ray cluster launcher ships, the KubeRay manifests against the fields their
CRDs require, their `drs` entrypoint against drs itself, and docker/runtime_env.yaml's
packages against pyproject.toml's pins."""

import importlib.metadata
import json
import pathlib
import re
import shlex
import tomllib

import jsonschema
import pytest
import ray
import yaml

from analysis import cli
from tuning.cluster import THREAD_VARIABLES, _variables_for_workers
from tuning.storage import ENDPOINT_VARIABLES

REPO = pathlib.Path(__file__).parent.parent
DOCKER = REPO / "docker"
IMAGE_ROOT = "/opt/drs"  # the Dockerfile's WORKDIR, where it copies experiments/


def _yaml(path: pathlib.Path) -> dict:
    return yaml.safe_load(path.read_text())


def test_the_cluster_launcher_file_follows_rays_schema_and_runs_the_image():
    schema = json.loads((pathlib.Path(ray.__file__).parent / "autoscaler" / "ray-schema.json").read_text())
    config = _yaml(DOCKER / "cluster.yaml")
    jsonschema.validate(config, schema)
    assert config["provider"]["type"] == "local"
    image = config["docker"]["image"]
    assert image == f"drs-quadruped:{importlib.metadata.version('drs-quadruped')}"
    options = " ".join(config["docker"]["run_options"])
    assert "--shm-size" in options
    if "ENTRYPOINT" in (DOCKER / "Dockerfile").read_text():  # the launcher runs its own commands
        assert '--entrypoint ""' in options
    assert any("ray start --head" in command for command in config["head_start_ray_commands"])
    with pytest.raises(jsonschema.ValidationError):  # the schema does catch a wrong file
        jsonschema.validate({**config, "provider": {"type": "local", "head_ip": 7}}, schema)


# The fields of KubeRay's v1 CRDs that these manifests use and the CRDs require.
CONTAINER = {
    "type": "object",
    "required": ["name", "image"],
    "properties": {"name": {"type": "string"}, "image": {"type": "string"}},
}
POD_TEMPLATE = {
    "type": "object",
    "required": ["spec"],
    "properties": {
        "spec": {
            "type": "object",
            "required": ["containers"],
            "properties": {"containers": {"type": "array", "minItems": 1, "items": CONTAINER}},
        }
    },
}
RAY_CLUSTER_SPEC = {
    "type": "object",
    "required": ["headGroupSpec"],
    "properties": {
        "rayVersion": {"type": "string"},
        "headGroupSpec": {
            "type": "object",
            "required": ["template"],
            "properties": {"rayStartParams": {"type": "object"}, "template": POD_TEMPLATE},
        },
        "workerGroupSpecs": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["groupName", "template"],
                "properties": {
                    "groupName": {"type": "string"},
                    "replicas": {"type": "integer", "minimum": 0},
                    "minReplicas": {"type": "integer", "minimum": 0},
                    "maxReplicas": {"type": "integer", "minimum": 0},
                    "rayStartParams": {"type": "object"},
                    "template": POD_TEMPLATE,
                },
            },
        },
    },
}
MANIFEST = {
    "type": "object",
    "required": ["apiVersion", "kind", "metadata", "spec"],
    "properties": {
        "apiVersion": {"const": "ray.io/v1"},
        "metadata": {"type": "object", "required": ["name"]},
    },
}
RAY_JOB_SPEC = {
    "type": "object",
    "required": ["entrypoint"],
    "properties": {
        "entrypoint": {"type": "string"},
        "clusterSelector": {"type": "object", "additionalProperties": {"type": "string"}},
        "rayClusterSpec": RAY_CLUSTER_SPEC,
        "submissionMode": {"enum": ["K8sJobMode", "HTTPMode", "InteractiveMode", "SidecarMode"]},
    },
    "oneOf": [{"required": ["clusterSelector"]}, {"required": ["rayClusterSpec"]}],
}


def test_the_kuberay_manifests_have_what_their_crds_require_and_fit_together():
    cluster, job = _yaml(DOCKER / "kuberay" / "raycluster.yaml"), _yaml(DOCKER / "kuberay" / "rayjob.yaml")
    for manifest in (cluster, job):
        jsonschema.validate(manifest, MANIFEST)
    assert cluster["kind"] == "RayCluster" and job["kind"] == "RayJob"
    jsonschema.validate(cluster["spec"], RAY_CLUSTER_SPEC)
    jsonschema.validate(job["spec"], RAY_JOB_SPEC)
    assert cluster["spec"]["rayVersion"] == ray.__version__
    for group in cluster["spec"]["workerGroupSpecs"]:
        assert group["minReplicas"] <= group["replicas"] <= group["maxReplicas"]
    assert job["spec"]["clusterSelector"]["ray.io/cluster"] == cluster["metadata"]["name"]
    # The job's command is a drs command that validates against the image's files.
    command = shlex.split(job["spec"]["entrypoint"])
    assert command[:2] == ["drs", "run"]
    arguments = [a.replace(IMAGE_ROOT, str(REPO)) for a in command[1:]]
    parsed = cli.build_parser().parse_args(arguments)
    assert parsed.storage.startswith("s3://")  # an object store: nodes share no disk
    validate = ["validate", str(parsed.file), *(f"--set={s}" for s in parsed.set)]
    assert cli.main(validate) == 0
    population = next(int(s.split("=")[1]) for s in parsed.set if s.startswith("num_samples="))
    cpus = sum(
        int(g["maxReplicas"]) * int(g["template"]["spec"]["containers"][0]["resources"]["limits"]["cpu"])
        for g in cluster["spec"]["workerGroupSpecs"]
    )
    assert cpus >= population  # one CPU a member (experiments/pbt.yaml): the whole population fits


def _pins(requirements: list[str]) -> dict[str, str]:
    pins = {}
    for requirement in requirements:
        name, version = re.fullmatch(r"([A-Za-z0-9_.\[\],-]+)==([^\s;]+)", requirement.strip()).groups()
        pins[name.split("[")[0].lower()] = version
    return pins


def test_the_ray_job_runtime_env_ships_the_code_and_pyprojects_pins():
    environment = _yaml(DOCKER / "runtime_env.yaml")
    assert environment["working_dir"] == "."
    assert {"runs/", ".venv/"} <= set(environment["excludes"])
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    wanted = _pins([*project["dependencies"], *extras["train"], *extras["jax"]])
    assert _pins(environment["pip"]["packages"]) == wanted
    assert "https://download.pytorch.org/whl/cpu" in environment["pip"]["pip_install_options"]


def test_a_ray_jobs_own_variables_are_not_set_again(monkeypatch):
    from ray._private.runtime_env.constants import RAY_JOB_CONFIG_JSON_ENV_VAR

    for variable in ENDPOINT_VARIABLES:
        monkeypatch.delenv(variable, raising=False)
    assert set(_variables_for_workers()) == set(THREAD_VARIABLES)
    # The object store's endpoint goes to every worker, which writes checkpoints there.
    monkeypatch.setenv("AWS_ENDPOINT_URL", "http://127.0.0.1:9000")
    assert _variables_for_workers()["AWS_ENDPOINT_URL"] == "http://127.0.0.1:9000"
    job = {"runtime_env": {"working_dir": "gcs://x.zip", "env_vars": {"OMP_NUM_THREADS": "2"}}}
    monkeypatch.setenv(RAY_JOB_CONFIG_JSON_ENV_VAR, json.dumps(job))
    # Ray refuses a driver runtime env that sets a variable the job's sets ("conflict").
    assert "OMP_NUM_THREADS" not in _variables_for_workers()
