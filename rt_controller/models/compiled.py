"""Compiled CasADi functions: C generated once, compiled with the system's C compiler, cached, and
called through ctypes with preallocated buffers (not real-time safe to build; real-time safe to call).

The cache key is a hash of everything that determines the generated code (the model's
parameters, the source files that build the expressions, the CasADi version), so a changed
model never loads a stale library. Without a C compiler the callers fall back to CasADi's
virtual machine (``VMFunction``, same interface, several times slower).
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

log = logging.getLogger(__name__)


_SOURCES: dict[str, bytes] = {}  # source file (real path) -> its bytes when this process first read it


def source_bytes(f: str | Path) -> bytes:
    """The bytes of source file ``f`` as this process first read them (``pin_sources``): a module
    edited on disk after its import keeps the key of the code this process runs. Read at call time
    instead, a process that imported one version and hashed the next compiled the old code under the
    new key, and every later process loaded it (a campaign running while its source was edited)."""
    key = os.path.realpath(f)
    b = _SOURCES.get(key)
    if b is None:
        b = _SOURCES[key] = Path(f).read_bytes()
    return b


def pin_sources(*files: str | Path) -> None:
    """Read these source files now (at the import of the modules that generate code from them)."""
    for f in files:
        source_bytes(f)


def source_hash(parts: Iterable[Any], files: Iterable[str | Path], n: int = 20) -> str:
    """Hex digest of ``parts`` (reprs), the bytes of ``files`` (``source_bytes``) and the CasADi version."""
    h = hashlib.sha256()
    for p in parts:
        h.update(repr(p).encode())
    for f in files:
        h.update(source_bytes(f))
    h.update(str(getattr(ca, "__version__", "")).encode())
    return h.hexdigest()[:n]


def default_cache_dir() -> Path:
    """KBC_CACHE_DIR, else $XDG_CACHE_HOME/kbc-antisway (~/.cache/kbc-antisway)."""
    env = os.environ.get("KBC_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "kbc-antisway"


def compiler() -> str | None:
    """The C compiler used: $CC, else gcc, cc or clang on PATH; None if there is none."""
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


def library_path(stem: str, key: str, cache_dir: Path | None = None) -> Path:
    return (cache_dir or default_cache_dir()) / f"{stem}_{key}.so"


def compile_functions(
    funcs: dict[str, ca.Function], stem: str, key: str, cache_dir: Path | None = None, opt: str = "-O1"
) -> Path | None:
    """Shared library with all ``funcs``, from the cache or freshly built; None without a compiler.

    Concurrent callers of the same library (processes or threads) build it once: the others wait
    on a lock file beside it. -O1 by default (bench/README.md: -O2 compiles ~40% longer for ~7%
    faster evaluation)."""
    so = library_path(stem, key, cache_dir)
    if so.exists():
        return so
    cc = compiler()
    if cc is None:
        return None
    so.parent.mkdir(parents=True, exist_ok=True)
    # one builder per library: concurrent callers (a campaign's workers, a plant and a controller
    # started together) wait for its result instead of compiling the same code again
    with open(so.with_name(so.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if so.exists():
            return so
        with tempfile.TemporaryDirectory(dir=so.parent) as tmp:
            gen = ca.CodeGenerator(f"{stem}_{key}.c", {"with_header": False})
            for f in funcs.values():
                gen.add(f)
            cfile = gen.generate(tmp + os.sep)
            tmp_so = Path(tmp) / so.name
            log.info("compiling %s (%s, %s); cached in %s", stem, cc, opt, so)
            subprocess.run(
                [cc, opt, "-shared", "-fPIC", "-o", str(tmp_so), cfile],
                check=True,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            os.replace(tmp_so, so)  # atomic: a reader without the lock never sees a half-written library
    return so


class CFunction:
    """Direct ctypes call of one CasADi-generated C function with preallocated buffers.

    CasADi's own Python call costs 60-80 us per evaluation (argument conversion, DM
    outputs); calling the generated entry point ``name(arg, res, iw, w, mem)`` with fixed
    numpy buffers costs a few us. Outputs are dense, column-major, returned as copies.
    """

    def __init__(self, lib: ctypes.CDLL, f: ca.Function) -> None:
        name = f.name()
        self._fn = getattr(lib, name)
        self._fn.restype = ctypes.c_int
        work = getattr(lib, name + "_work")
        sz = [ctypes.c_longlong() for _ in range(4)]
        if work(*[ctypes.byref(x) for x in sz]) != 0:
            raise RuntimeError(f"{name}_work failed")
        n_arg, n_res, n_iw, n_w = (x.value for x in sz)
        self.inputs = [np.zeros(f.size_in(i), order="F") for i in range(f.n_in())]
        self.outputs = [np.zeros(f.size_out(i), order="F") for i in range(f.n_out())]
        self._arg = (ctypes.c_void_p * max(n_arg, 1))(*[a.ctypes.data for a in self.inputs])
        self._res = (ctypes.c_void_p * max(n_res, 1))(*[r.ctypes.data for r in self.outputs])
        self._iw = (ctypes.c_longlong * max(n_iw, 1))()
        self._w = (ctypes.c_double * max(n_w, 1))()
        self._call = lambda: self._fn(self._arg, self._res, self._iw, self._w, 0)
        # per input: a flat view of a column buffer (filled by one slice assignment), else the matrix
        self._dest = [b[:, 0] if b.shape[1] == 1 else b for b in self.inputs]

    def preset(self, i: int, x) -> None:
        """Fill input ``i`` once: a call with fewer arguments than inputs keeps the trailing ones."""
        buf = self.inputs[i]
        buf[...] = np.reshape(np.asarray(x, dtype=float), buf.shape, order="F")

    def __call__(self, *args) -> list[np.ndarray]:
        """Outputs of the leading inputs ``args`` (vectors, or matrices of the input's shape) and
        the trailing ones as ``preset`` left them."""
        for dest, x in zip(self._dest, args):
            dest[...] = x
        if self._call() != 0:
            raise RuntimeError("generated model function failed")
        return [o.copy() for o in self.outputs]


class VMFunction:
    """The CFunction interface over CasADi's interpreter (the fallback without a C compiler)."""

    def __init__(self, f: ca.Function) -> None:
        self._f = f
        self._preset: dict[int, np.ndarray] = {}

    def preset(self, i: int, x) -> None:
        self._preset[i] = np.reshape(np.asarray(x, dtype=float), self._f.size_in(i), order="F")

    def __call__(self, *args) -> list[np.ndarray]:
        full = list(args) + [self._preset[i] for i in range(len(args), self._f.n_in())]
        return [np.asarray(o) for o in self._f(*full)]


def load_functions(
    funcs: dict[str, ca.Function], stem: str, key: str, compiled: bool, cache_dir: Path | None = None
) -> tuple[dict[str, CFunction | VMFunction], Path | None]:
    """Callables for ``funcs``: compiled (cached) if ``compiled`` and a compiler exists, else interpreted."""
    so = compile_functions(funcs, stem, key, cache_dir) if compiled else None
    if so is None:
        return {k: VMFunction(f) for k, f in funcs.items()}, None
    lib = ctypes.CDLL(str(so))
    return {k: CFunction(lib, f) for k, f in funcs.items()}, so
