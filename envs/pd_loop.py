"""The compiled PD loop (envs/pd_loop.c): built on first use, loaded, or the reason why not.

Which loop Robot.pd_control runs is env_config `pd_loop` (envs/config.py): "auto" (the
default) runs the compiled loop where it builds and the Python loop otherwise, with one
warning per process; "compiled" and "python" force one of them ("compiled" fails where it
cannot be built). Both give bit-for-bit the same results (tests/test_pd_loop.py).

The library is compiled with the C compiler ($CC, else `cc`) into drs's cache directory
($XDG_CACHE_HOME, else ~/.cache; then drs/pd_loop), under a name hashed from its source,
the compile command and the machine, so an edit or another compiler builds a new file and
a stale one is never loaded. It is plain C loaded with cffi's ABI mode (`ffi.dlopen`): no
Python headers, no setuptools, nothing linked against pymunk (Chipmunk's functions come as
pointers from pymunk's own cffi library, envs/robot.py). Built on use rather than at
install, it is there for an editable and a plain install alike and for the code that Ray
ships to a node as a working directory. Processes that compile at once (the env runners
of a fresh machine) each write a file of their own and rename it into place, an atomic
replace: a reader sees a whole library or none.
"""

import functools
import hashlib
import logging
import os
import pathlib
import platform
import shlex
import shutil
import subprocess
import tempfile
from typing import NamedTuple

import cffi

PD_LOOPS = ("auto", "compiled", "python")
SOURCE_DIR = pathlib.Path(__file__).parent
HEADER, SOURCE = SOURCE_DIR / "pd_loop.h", SOURCE_DIR / "pd_loop.c"
# IEEE arithmetic as numpy does it: no -ffast-math, and no contraction of a * b - c * d
# into fused multiply-adds, which round once where numpy rounds after each operation.
COMPILE_FLAGS = ("-O2", "-std=c99", "-fPIC", "-shared", "-fno-fast-math", "-ffp-contract=off")
COMPILE_TIMEOUT_S = 120
STRUCTS = ("drs_chipmunk", "drs_pd_params", "drs_robot")  # the order of drs_struct_sizes

logger = logging.getLogger(__name__)


class PdLoopLibrary(NamedTuple):
    ffi: cffi.FFI
    lib: object  # the dlopen'ed library: drs_pd_control and drs_struct_sizes


class PdLoopUnavailable(RuntimeError):
    """The compiled loop cannot be built or loaded here."""


def cache_dir() -> pathlib.Path:
    """Where the compiled library is kept: drs's directory in the user's cache."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "drs" / "pd_loop"


def _compiler() -> list[str]:
    return shlex.split(os.environ.get("CC") or "cc")


def library_path() -> pathlib.Path:
    """The library's file for this source, compile command and machine."""
    key = hashlib.sha256()
    for part in (HEADER.read_bytes(), SOURCE.read_bytes(), *_compiler(), *COMPILE_FLAGS, platform.machine()):
        key.update(part if isinstance(part, bytes) else part.encode())
        key.update(b"\0")
    return cache_dir() / f"pd_loop-{key.hexdigest()[:16]}.so"


def _build(path: pathlib.Path) -> None:
    """Compile into a file of this process's own, then rename it to `path`."""
    compiler = _compiler()
    if not compiler or shutil.which(compiler[0]) is None:
        raise PdLoopUnavailable(f"no C compiler ({' '.join(compiler) or '$CC is blank'})")
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, partial = tempfile.mkstemp(prefix=f"{path.name}.", suffix=".partial", dir=path.parent)
    os.close(descriptor)
    try:
        command = [*compiler, *COMPILE_FLAGS, "-I", str(SOURCE_DIR), str(SOURCE), "-o", partial]
        done = subprocess.run(command, capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S)
        if done.returncode != 0:
            raise PdLoopUnavailable(f"{shlex.join(command)} failed: {done.stderr.strip()[-2000:]}")
        os.replace(partial, path)
    finally:
        if os.path.exists(partial):
            os.unlink(partial)


@functools.cache
def load() -> PdLoopLibrary | str:
    """The compiled loop, built first where this source has no library yet; or why it
    cannot be had (once per process: a failed build is not retried)."""
    try:
        path = library_path()
        if not path.is_file():
            _build(path)
        ffi = cffi.FFI()
        ffi.cdef(HEADER.read_text())
        lib = ffi.dlopen(str(path))
    except (PdLoopUnavailable, OSError, subprocess.SubprocessError, cffi.CDefError) as error:
        return f"{type(error).__name__}: {error}"
    for which, struct in enumerate(STRUCTS):
        if lib.drs_struct_sizes(which) != ffi.sizeof(struct):
            return f"{struct} has another size in {path} than cffi gives it"
    return PdLoopLibrary(ffi, lib)


@functools.cache
def _warn_fallback(reason: str) -> None:
    logger.warning("the env runs its Python PD loop: the compiled one is unavailable (%s)", reason)


def pd_loop_library(pd_loop: str) -> PdLoopLibrary | None:
    """The library the `pd_loop` setting asks for, None for the Python loop."""
    if pd_loop not in PD_LOOPS:
        raise ValueError(f"pd_loop must be one of {PD_LOOPS}, got {pd_loop!r}")
    if pd_loop == "python":
        return None
    loaded = load()
    if isinstance(loaded, PdLoopLibrary):
        return loaded
    if pd_loop == "compiled":
        raise PdLoopUnavailable(f"pd_loop='compiled', but the compiled PD loop is unavailable: {loaded}")
    _warn_fallback(loaded)
    return None
