
from plfsep_mb.kernel_cache import invalidate_stale_kernel_cache as _invalidate_stale_kernel_cache
from plfsep_mb.numba_blas import load_cython_blas as _load_cython_blas

_invalidate_stale_kernel_cache()
_load_cython_blas()  # before any kernel loads: numba's BLAS check then spares scipy.linalg's import
