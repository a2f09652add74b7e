"""What a user finds next to the code: the licence pyproject.toml names, a citation file
that the Citation File Format's own schema accepts, and `drs --version`."""

import pathlib
import subprocess
import sys
import tomllib

import yaml

REPO = pathlib.Path(__file__).parent.parent


def test_the_licence_file_is_the_licence_pyproject_names():
    licence = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["license"]["text"]
    assert licence == "MIT"
    assert (REPO / "LICENSE").read_text().startswith("MIT License")


def test_citation_cff_has_what_the_format_requires_and_cites_the_thesis():
    """The keys Citation File Format 1.2.0 requires, of the file and of a reference (its
    schema is not installed here: cffconvert would pin jsonschema below Ray's)."""
    citation = yaml.safe_load((REPO / "CITATION.cff").read_text())
    assert citation["cff-version"] == "1.2.0"
    assert {"message", "title", "authors"} <= set(citation)
    for author in citation["authors"]:
        assert isinstance(author.get("name") or author.get("family-names"), str)
    (thesis,) = citation["references"]
    assert {"type", "title", "authors"} <= set(thesis)
    assert thesis["type"] == "thesis"
    assert thesis["title"] == "Learning Versatile Motor Skills for Dynamic Quadruped Locomotion"
    assert citation["license"] == "MIT"


def test_drs_version_names_the_package_version_and_commit():
    output = subprocess.run(
        [sys.executable, "-m", "analysis.cli", "--version"],
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO,
    ).stdout
    version = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    assert output.startswith(f"drs {version}")
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=REPO).stdout
    if head:  # a git checkout
        assert f"(git {head[:12]})" in output
