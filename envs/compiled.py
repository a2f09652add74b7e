"""The env's compiled inner loops: built on first use, loaded, or the reason why not.

Two loops of the env run as one call into C each where a C compiler builds them: the PD
ticks of a policy step (envs/pd_loop.c, for envs/robot.py) and the LIDAR's ray casting
(envs/lidar.c, for envs/terrain.py). Which implementation runs is env_config
`inner_loops` (envs/config.py): "auto" (the default) runs the compiled loops where they
build and the Python ones otherwise, with one warning per process; "compiled" and
"python" force one of them ("compiled" fails where they cannot be built). Both give
bit-for-bit the same results (tests/test_compiled.py).

The library is compiled with the C compiler ($CC, else `cc`) into drs's cache directory
($XDG_CACHE_HOME, else ~/.cache; then drs/compiled), under a name hashed from its sources,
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

INNER_LOOPS = ("auto", "compiled", "python")
SOURCE_DIR = pathlib.Path(__file__).parent
HEADER = SOURCE_DIR / "compiled.h"
SOURCES = (SOURCE_DIR / "pd_loop.c", SOURCE_DIR / "lidar.c")
# IEEE arithmetic as numpy does it: no -ffast-math, and no contraction of a * b - c * d
# into fused multiply-adds, which round once where numpy rounds after each operation.
COMPILE_FLAGS = ("-O2", "-std=c99", "-fPIC", "-shared", "-fno-fast-math", "-ffp-contract=off")
COMPILE_TIMEOUT_S = 120
STRUCTS = ("drs_chipmunk", "drs_pd_params", "drs_robot", "drs_terrain")  # the order of drs_struct_sizes

logger = logging.getLogger(__name__)


class CompiledLibrary(NamedTuple):
    ffi: cffi.FFI
    lib: object  # the dlopen'ed library: drs_pd_control, drs_lidar and drs_struct_sizes


class CompiledUnavailable(RuntimeError):
    """The compiled loops cannot be built or loaded here."""


def cache_dir() -> pathlib.Path:
    """Where the compiled library is kept: drs's directory in the user's cache."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "drs" / "compiled"


def _compiler() -> list[str]:
    return shlex.split(os.environ.get("CC") or "cc")


def library_path() -> pathlib.Path:
    """The library's file for these sources, compile command and machine."""
    key = hashlib.sha256()
    sources = [source.read_bytes() for source in SOURCES]
    for part in (HEADER.read_bytes(), *sources, *_compiler(), *COMPILE_FLAGS, platform.machine()):
        key.update(part if isinstance(part, bytes) else part.encode())
        key.update(b"\0")
    return cache_dir() / f"compiled-{key.hexdigest()[:16]}.so"


def _build(path: pathlib.Path) -> None:
    """Compile into a file of this process's own, then rename it to `path`."""
    compiler = _compiler()
    if not compiler or shutil.which(compiler[0]) is None:
        raise CompiledUnavailable(f"no C compiler ({' '.join(compiler) or '$CC is blank'})")
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, partial = tempfile.mkstemp(prefix=f"{path.name}.", suffix=".partial", dir=path.parent)
    os.close(descriptor)
    try:
        command = [*compiler, *COMPILE_FLAGS, "-I", str(SOURCE_DIR), *map(str, SOURCES), "-o", partial]
        done = subprocess.run(command, capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S)
        if done.returncode != 0:
            raise CompiledUnavailable(f"{shlex.join(command)} failed: {done.stderr.strip()[-2000:]}")
        os.replace(partial, path)
    finally:
        if os.path.exists(partial):
            os.unlink(partial)


@functools.cache
def load() -> CompiledLibrary | str:
    """The compiled loops, built first where these sources have no library yet; or why
    they cannot be had (once per process: a failed build is not retried)."""
    try:
        path = library_path()
        if not path.is_file():
            _build(path)
        ffi = cffi.FFI()
        ffi.cdef(HEADER.read_text())
        lib = ffi.dlopen(str(path))
    except (CompiledUnavailable, OSError, subprocess.SubprocessError, cffi.CDefError) as error:
        return f"{type(error).__name__}: {error}"
    for which, struct in enumerate(STRUCTS):
        if lib.drs_struct_sizes(which) != ffi.sizeof(struct):
            return f"{struct} has another size in {path} than cffi gives it"
    return CompiledLibrary(ffi, lib)


@functools.cache
def _warn_fallback(reason: str) -> None:
    logger.warning("the env runs its Python loops: the compiled ones are unavailable (%s)", reason)


def compiled_library(inner_loops: str) -> CompiledLibrary | None:
    """The library the `inner_loops` setting asks for, None for the Python loops."""
    if inner_loops not in INNER_LOOPS:
        raise ValueError(f"inner_loops must be one of {INNER_LOOPS}, got {inner_loops!r}")
    if inner_loops == "python":
        return None
    loaded = load()
    if isinstance(loaded, CompiledLibrary):
        return loaded
    if inner_loops == "compiled":
        raise CompiledUnavailable(f"inner_loops='compiled', but the compiled loops are unavailable: {loaded}")
    _warn_fallback(loaded)
    return None
