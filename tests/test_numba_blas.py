"""scipy.linalg.cython_blas loaded alone (plfsep_mb.numba_blas): numba's BLAS calls work through it,
and scipy.linalg imported afterwards works, shares it and has it as its attribute."""

import subprocess
import sys

CODE = r"""
import sys
import numpy as np
import plfsep_mb  # loads scipy.linalg.cython_blas alone
assert "scipy.linalg" not in sys.modules and "scipy.linalg.cython_blas" in sys.modules
import numba

@numba.njit
def dot(a, b):
    return np.dot(a, b)  # numba calls dgemm through scipy.linalg.cython_blas

rng = np.random.default_rng(1)
a, b = rng.standard_normal((7, 5)), rng.standard_normal((5, 3))
print(np.abs(dot(a, b) - a @ b).max())
assert "scipy.linalg" not in sys.modules
import scipy.linalg
import scipy.linalg.cython_blas as blas
assert blas is sys.modules["scipy.linalg.cython_blas"]
assert scipy.linalg.cython_blas is blas   # the attribute a plain import of scipy sets
assert not any(type(f).__name__ == "_AttachCythonBlas" for f in sys.meta_path)   # one shot
print(np.abs(scipy.linalg.expm(np.zeros((2, 2))) - np.eye(2)).max())
"""


def test_numba_blas_through_cython_blas_loaded_alone():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, check=True).stdout.split()
    # achieved 0.0 (entries ~2: an ulp is 4.4e-16; numba and numpy call different BLAS builds)
    assert float(out[0]) <= 1e-15
    assert float(out[1]) == 0.0  # expm(0) = I exactly
