"""The compiled core: numba kernels over plain SI arrays for the push-phase step (no case, no units, no I/O)."""
