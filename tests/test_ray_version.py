"""The one guard on the Ray version (tuning/ray_version.py): the pin is pyproject's, every
file that reaches into Ray's internals is listed, and another Ray gets one warning naming
the pin and those files."""

import pathlib
import re
import tomllib
import warnings

import pytest

from tuning import ray_version

REPO = pathlib.Path(__file__).parent.parent
# Ways of reaching into Ray: its private modules, a private name imported from it, a
# private method of a Ray base class called or replaced.
INTERNALS = re.compile(
    r"ray\._private|\._internal|from ray[\w.]* import _|super\(\)\._[a-z]|TuneController\._"
)


def test_the_pin_is_pyprojects():
    dependencies = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"][
        "train"
    ]
    assert f"ray[rllib,tune]=={ray_version.PINNED}" in dependencies


def test_every_file_that_uses_rays_internals_is_listed():
    using = {
        path.relative_to(REPO).as_posix()
        for path in sorted((REPO / "tuning").glob("*.py"))
        if "ray" in path.read_text() and INTERNALS.search(path.read_text())
    }
    assert using and using <= set(ray_version.RAY_INTERNALS)
    assert all((REPO / name).is_file() for name in ray_version.RAY_INTERNALS)


def test_another_ray_is_named_in_one_warning():
    with pytest.warns(ray_version.RayVersionWarning) as caught:
        ray_version.check("2.62.0")
    (warning,) = caught
    message = str(warning.message)
    assert "pinned to Ray 2.61.0, this is Ray 2.62.0" in message and "tuning/learner.py" in message
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ray_version.check(ray_version.PINNED)  # the pinned one: no warning


def test_drs_imports_the_guard_where_it_starts_ray():
    assert "from tuning import ray_version" in (REPO / "tuning" / "cluster.py").read_text()
