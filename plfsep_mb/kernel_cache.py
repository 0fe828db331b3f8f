"""numba's on-disk kernel cache: invalidated when any kernel source of the package changes, probed,
and filled by a second process while this one compiles (`compile_in_child`).

numba's `cache=True` keys a kernel's cache entry on its own source file only: a kernel that calls
a changed kernel of another module keeps loading the old machine code (seen when core/push.py's
forces_and_loads called a changed core/bellows_fold.py). This module hashes every package source
file that declares cached kernels and, when the digest differs from the stamp left by the last
check, deletes the numba index/data files (*.nbi, *.nbc) next to those sources, so every kernel
recompiles once. Only `__pycache__` folders beside the sources are handled (numba's default);
with NUMBA_CACHE_DIR set, the user owns that folder and this check does nothing.

A first run compiles the push kernels (~30 s on one core, most of it `core.push.advance`).
`compile_in_child` compiles one of them for a given signature in a child process, which writes it
to the cache, while the caller compiles the others; the caller then loads it from the cache.
`is_cached` tells whether the cache holds a kernel for a signature without loading it.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
STAMP_NAME = "kernel_sources.sha256"


def kernel_sources(root: Path) -> list[Path]:
    """The .py files under `root` that declare numba kernels cached on disk (sorted)."""
    return sorted(p for p in root.rglob("*.py")
                  if "__pycache__" not in p.parts and "cache=True" in p.read_text(encoding="utf-8"))


def sources_digest(files: list[Path], root: Path) -> str:
    """sha256 over the relative path and bytes of each file."""
    h = hashlib.sha256()
    for p in files:
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def invalidate_stale_kernel_cache(root: Path = PACKAGE) -> int:
    """Delete the kernel cache files under `root` when its kernel sources changed since the last
    call; returns the number of files deleted (0 when up to date or not writable)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return 0
    files = kernel_sources(root)
    digest = sources_digest(files, root)
    stamp = root / "__pycache__" / STAMP_NAME
    try:
        if stamp.read_text() == digest:
            return 0
    except OSError:
        pass
    deleted = 0
    for folder in {p.parent / "__pycache__" for p in files}:
        for f in list(folder.glob("*.nbi")) + list(folder.glob("*.nbc")):
            try:
                f.unlink()
                deleted += 1
            except OSError:
                pass
    try:
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(digest)
        tmp.replace(stamp)
    except OSError:
        pass
    return deleted


def is_cached(kernel, sig: tuple) -> bool:
    """Whether numba's disk cache holds dispatcher `kernel` compiled for the argument types `sig`
    (its index read, the code not loaded). True when that cannot be told (a numba whose cache
    internals differ, or no cache): the caller then loads or compiles it itself, as without the probe."""
    try:
        cache = kernel._cache
        key = cache._index_key(sig, kernel.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:   # noqa: BLE001 - numba internals: any failure means "do not know"
        return True


_CHILD = """
import importlib, pickle, sys
module, name, sig = pickle.load(sys.stdin.buffer)
getattr(importlib.import_module(module), name).compile(sig)
"""


def compile_in_child(kernel, sig: tuple) -> subprocess.Popen | None:
    """Start a process (this interpreter, this sys.path and environment) that compiles dispatcher
    `kernel` for the argument types `sig` into numba's disk cache (numba writes its cache files
    atomically, so the two processes may write side by side). Returns the process, or None when
    it cannot start; whatever it does, the caller's own compile or cache load stays the result (a
    child that fails costs only its time). The caller waits for it or kills it (`finish_child`)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    try:
        payload = pickle.dumps((kernel.py_func.__module__, kernel.py_func.__name__, sig))
        child = subprocess.Popen([sys.executable, "-c", _CHILD], stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL, env=env)
    except (OSError, pickle.PicklingError, AttributeError, TypeError):
        return None
    try:
        child.stdin.write(payload)
        child.stdin.close()
    except OSError:
        finish_child(child, kill=True)
        return None
    return child


#: longest wait for a compiling child (s): it takes ~21 s on this project's 2-core machine
CHILD_TIMEOUT_S = 900.0


def finish_child(child: subprocess.Popen | None, kill: bool = False) -> None:
    """Wait for a compile_in_child process to end (kill it first when `kill`, or after CHILD_TIMEOUT_S):
    none is left behind."""
    if child is None:
        return
    if not kill:
        try:
            child.wait(timeout=CHILD_TIMEOUT_S)
            return
        except subprocess.TimeoutExpired:
            pass
    child.kill()
    child.wait()
