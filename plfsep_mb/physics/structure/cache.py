"""On-disk cache of :class:`~plfsep_mb.physics.structure.modes.ModalModel` objects (DESIGN 3:
"the modal model of a sector is cached on disk, keyed by its inputs").

One ``<key>.npz`` per model under ``$PLFSEP_CACHE`` (default ``~/.cache/plfsep_mb``); the key is
the SHA-256 of a canonical JSON of every structural input plus :data:`SCHEMA`, so any changed
input (mesh, material, masses, cutoff, damping, external file bytes, code schema) rebuilds.
:func:`cached_array` keeps other derived arrays (e.g. the modal recurrence's matrix exponentials) the
same way, one ``<key>.npy`` per array under a sub-folder.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from plfsep_mb.inputs.paths import cache_dir

from .modes import ModalModel

#: bump when the ModalModel layout or the way it is computed changes
SCHEMA = "plfsep_mb.structure/5"


def _canon(obj):
    if isinstance(obj, dict):
        return {str(k): _canon(v) for k, v in sorted(obj.items())}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [_canon(v) for v in np.asarray(obj, dtype=object).ravel().tolist()] \
            if isinstance(obj, np.ndarray) else [_canon(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj)  # json writes repr(): full precision, so the key sees any change
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    return obj


def input_key(inputs: dict) -> str:
    """SHA-256 hex digest of the canonical JSON of ``inputs`` (floats at full precision)."""
    text = json.dumps({"schema": SCHEMA, "inputs": _canon(inputs)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def save(mm: ModalModel, path) -> None:
    """Write a ModalModel to ``path`` (npz): arrays as-is, tuples as ``name__i``, the rest JSON."""
    arrays, meta = {}, {}
    for f in dataclasses.fields(mm):
        v = getattr(mm, f.name)
        if isinstance(v, np.ndarray):
            arrays[f.name] = v
        elif isinstance(v, tuple) and v and isinstance(v[0], np.ndarray):
            meta[f.name] = {"tuple_of_arrays": len(v)}
            for i, a in enumerate(v):
                arrays[f"{f.name}__{i}"] = a
        else:
            meta[f.name] = {"value": v}
    arrays["__meta__"] = np.array(json.dumps(meta, default=_json_default))
    _write_atomic(path, lambda fh: np.savez(fh, **arrays))


def _write_atomic(path, write) -> None:
    """``write(binary file)`` into a temporary file beside ``path``, then rename it to ``path``:
    a concurrent reader never sees a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=path.suffix + ".tmp")
    os.close(fd)
    os.chmod(tmp, 0o644)  # mkstemp makes 0600; a shared cache must stay readable
    with open(tmp, "wb") as fh:
        write(fh)
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def load(path) -> ModalModel:
    """Read a ModalModel written by :func:`save`."""
    with np.load(path, allow_pickle=False) as d:
        meta = json.loads(str(d["__meta__"]))
        kw = {}
        for f in dataclasses.fields(ModalModel):
            if f.name in meta:
                m = meta[f.name]
                if "tuple_of_arrays" in m:
                    kw[f.name] = tuple(d[f"{f.name}__{i}"] for i in range(m["tuple_of_arrays"]))
                else:
                    v = m["value"]
                    kw[f.name] = tuple(v) if isinstance(v, list) else v
            else:
                kw[f.name] = d[f.name]
    return ModalModel(**kw)


def cached(inputs: dict, build, directory=None):
    """Return (ModalModel, hit: bool): load ``<key>.npz`` if present, else ``build()`` and save."""
    directory = Path(directory) if directory is not None else cache_dir()
    path = directory / f"{input_key(inputs)}.npz"
    if path.exists():
        try:
            return load(path), True
        except Exception:  # a corrupt or stale file is rebuilt, never trusted
            pass
    mm = build()
    save(mm, path)
    return mm, False


def cached_array(inputs: dict, build, folder: str, directory=None):
    """Return (array, hit: bool): ``<directory>/<folder>/<key>.npy`` if present, else ``build()`` and
    save it; ``inputs`` must name everything the array depends on (its key is :func:`input_key`)."""
    directory = Path(directory) if directory is not None else cache_dir()
    path = directory / folder / f"{input_key(inputs)}.npy"
    if path.exists():
        try:
            return np.load(path, allow_pickle=False), True
        except Exception:  # a corrupt file (cut short by a killed process) is rebuilt, never trusted
            pass
    a = np.asarray(build())
    try:
        _write_atomic(path, lambda fh: np.save(fh, a, allow_pickle=False))
    except OSError:
        pass  # an unwritable cache: built again next time
    return a, False
