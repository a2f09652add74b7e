"""Code shipped to a node that does not have the project: a Python environment with Ray and
the project's dependencies but not envs/, tuning/ or analysis/ (no install, not on its
path, not its working directory) imports them only through docker/runtime_env.yaml."""

import json
import os
import pathlib
import subprocess
import sys
import sysconfig
import textwrap

import yaml

REPO = pathlib.Path(__file__).parent.parent

# Run by the bare environment's Python: a Ray task that imports the project and steps its env,
# once in a Ray without a runtime env and once in a Ray with docker/runtime_env.yaml's.
DRIVER = textwrap.dedent(
    """
    import json, sys
    import ray

    def project():
        import envs
        import analysis.evaluation, tuning.runner
        env = envs.QuadrupedWalker()
        env.reset(seed=0)
        env.step(env.action_space.sample())
        return envs.__file__

    try:
        import envs
        sys.exit(f"the driver imports envs from {envs.__file__}")
    except ModuleNotFoundError:
        pass
    for runtime_env in (None, json.loads(sys.argv[1])):
        ray.init("local", num_cpus=1, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
        try:
            print(json.dumps({"imported": ray.get(ray.remote(project).remote())}))
        except ray.exceptions.RayTaskError as error:
            print(json.dumps({"failed": str(error).strip().splitlines()[-1]}))
        ray.shutdown()
    """
)


def _bare_python(directory: pathlib.Path) -> pathlib.Path:
    """A virtual environment that sees this one's packages (Ray, torch, pymunk, ...) as a
    plain path entry: its .pth files, the project's editable install among them, are not
    run, so the project is not importable."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(directory)], check=True)
    python = directory / "bin" / "python"
    site = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    (pathlib.Path(site) / "project-dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python


def test_a_bare_node_imports_the_project_only_through_the_shipped_code(tmp_path):
    python = _bare_python(tmp_path / "bare")
    runtime_env = yaml.safe_load((REPO / "docker" / "runtime_env.yaml").read_text())
    # Its pip list is what this environment has already (installing it is minutes and GBs);
    # its working_dir, `.` from the repository root as `ray job submit` runs there, is REPO.
    runtime_env.pop("pip")
    runtime_env["working_dir"] = str(REPO)
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    env = {name: value for name, value in os.environ.items() if name not in ("PYTHONPATH", "RAY_ADDRESS")}
    process = subprocess.run(
        [python, "-c", DRIVER, json.dumps(runtime_env)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert process.returncode == 0, process.stdout + process.stderr
    without, shipped = [json.loads(line) for line in process.stdout.splitlines() if line.startswith("{")]
    assert without == {"failed": "ModuleNotFoundError: No module named 'envs'"}
    imported = pathlib.Path(shipped["imported"])
    assert "runtime_resources" in imported.parts and "working_dir_files" in imported.parts
    assert REPO not in imported.parents
