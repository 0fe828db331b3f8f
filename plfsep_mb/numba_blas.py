"""scipy.linalg.cython_blas for numba without the rest of scipy.linalg.

numba looks for BLAS the first time it loads or compiles a kernel (``numba.np.arraymath`` calls
``numba.np.linalg.ensure_blas``: ``import scipy.linalg.cython_blas``, the module whose function
pointers numba's ``np.dot`` calls through). That import runs scipy.linalg's ``__init__`` first: its
decompositions, and numpy.ma, numpy.testing, unittest ... through scipy._lib, 0.11-0.13 s of every
run (measured), against 3 ms for the extension module alone. :func:`load_cython_blas` loads the
extension module by itself under its own name, where numba (and any later ``import
scipy.linalg``, whose own Cython modules import it the same way) finds it in ``sys.modules``.
Python sets a submodule as its package's attribute only when it imports the submodule itself, so
a one-shot finder (`_AttachCythonBlas`) sets ``scipy.linalg.cython_blas`` when scipy.linalg is
imported later, as a plain import of scipy would have it.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
from pathlib import Path

NAME = "scipy.linalg.cython_blas"


def load_cython_blas() -> bool:
    """Load ``scipy.linalg.cython_blas`` alone into ``sys.modules`` unless scipy.linalg (or it) is
    imported already; True if it was loaded here. Nothing is done (False) when scipy or the
    extension module is not where expected, or it does not load: numba then imports it itself."""
    if NAME in sys.modules or "scipy.linalg" in sys.modules:
        return False
    spec = importlib.util.find_spec("scipy")
    if spec is None or not spec.submodule_search_locations:
        return False
    folder = Path(next(iter(spec.submodule_search_locations))) / "linalg"
    path = next((folder / f"cython_blas{s}" for s in importlib.machinery.EXTENSION_SUFFIXES
                 if (folder / f"cython_blas{s}").is_file()), None)
    if path is None:
        return False
    try:
        blas_spec = importlib.util.spec_from_file_location(NAME, path)
        module = importlib.util.module_from_spec(blas_spec)
        blas_spec.loader.exec_module(module)
    except Exception:  # an unusual scipy: numba's own import then stands
        return False
    sys.modules[NAME] = module
    sys.meta_path.insert(0, _AttachCythonBlas())
    return True


class _AttachCythonBlas(importlib.abc.MetaPathFinder):
    """Finds nothing itself: the first import of scipy.linalg gets the spec the path finder gives,
    whose loader then also sets the cython_blas loaded here as the package's attribute. It leaves
    sys.meta_path at that first import (or finds nothing more if that spec is not a plain one)."""

    def find_spec(self, name, path=None, target=None):
        if name != "scipy.linalg":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is None or not hasattr(spec.loader, "exec_module"):
            return None   # the other finders take it; scipy.linalg then has no cython_blas attribute
        run = spec.loader.exec_module   # (the path finder makes a loader per spec: patching it is local)

        def exec_module(module):
            run(module)
            if NAME in sys.modules:
                module.cython_blas = sys.modules[NAME]
        spec.loader.exec_module = exec_module
        return spec
