"""`drs pack` and `drs resume ARCHIVE`: what they refuse, in one line and exit status 2.
The whole round trip (a PBT sweep interrupted, packed, its directory deleted, unpacked
elsewhere and resumed to its stop) is tests/test_pbt.py's interrupted-sweep test."""

import io
import json
import pathlib
import tarfile

from analysis import cli
from tuning.carry import PACK_FILE


def _error(capsys, *argv: str) -> str:
    status = cli.main(list(argv))
    captured = capsys.readouterr()
    assert status == 2, captured
    assert len(captured.err.strip().splitlines()) == 1, captured.err
    return captured.err


def _archive(path: pathlib.Path, members: dict[str, str]) -> pathlib.Path:
    with tarfile.open(path, "w:xz") as archive:
        for name, text in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(text.encode())
            archive.addfile(info, io.BytesIO(text.encode()))
    return path


def test_pack_refuses_what_is_not_a_run_and_an_archive_name_it_would_not_read(tmp_path, capsys):
    assert "not a Tune run directory" in _error(
        capsys, "pack", str(tmp_path), "--out", str(tmp_path.parent / "a.tar.xz")
    )
    assert "ends with .tar.xz" in _error(
        capsys, "pack", str(tmp_path), "--out", str(tmp_path.parent / "a.zip")
    )
    assert "inside the run directory" in _error(
        capsys, "pack", str(tmp_path), "--out", str(tmp_path / "a.tar.xz")
    )


def test_resume_of_an_archive_refuses_to_unpack_over_a_run_or_to_read_another_archive(tmp_path, capsys):
    packed = _archive(
        tmp_path / "run.tar.xz", {f"pbt/{PACK_FILE}": json.dumps({"run_dir": "/x/pbt", "state": "s"})}
    )
    (tmp_path / "runs" / "pbt").mkdir(parents=True)
    message = _error(capsys, "resume", str(packed), "--storage", str(tmp_path / "runs"))
    assert "exists: it is the run" in message and f"drs resume {tmp_path / 'runs' / 'pbt'}" in message
    assert (tmp_path / "runs" / "pbt").is_dir() and not any((tmp_path / "runs" / "pbt").iterdir())

    foreign = _archive(tmp_path / "other.tar.xz", {"pbt/result.json": "{}"})
    assert "not an archive drs pack wrote" in _error(
        capsys, "resume", str(foreign), "--storage", str(tmp_path)
    )
    assert "no such archive" in _error(capsys, "resume", str(tmp_path / "missing.tar.xz"))


def test_an_archive_is_unpacked_into_a_local_directory_only(tmp_path, capsys):
    packed = _archive(tmp_path / "run.tar.xz", {f"pbt/{PACK_FILE}": "{}"})
    assert "local directory" in _error(capsys, "resume", str(packed), "--storage", "s3://bucket/runs")
