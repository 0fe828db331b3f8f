"""Threads of the compiled core: numba's thread pool for the push step's two-way kernels.

The parallel kernels split their work into `PARTS` fixed chunks whatever the number of threads (each
chunk's sums in their own accumulators, combined in chunk order), so a run gives the same numbers,
bit for bit, with one thread or two. A single run uses every core (numba's default, one thread per
core, or NUMBA_NUM_THREADS). A study that runs one case per worker process calls `single_thread()` in
each worker: two processes each driving two spinning OpenMP threads on two cores slow each other
down, and the study is already parallel across its workers.

numba's OpenMP layer costs ~2 us per parallel region here; its `workqueue` fallback (used when
neither OpenMP nor TBB loads) costs ~115 us, more than the regions save, so with it the kernels run
on one thread (`fast_layer_or_single_thread`).
"""
from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

#: fixed number of chunks of every two-way kernel (the results do not depend on the thread count)
PARTS = 2

FAST_LAYERS = ("omp", "tbb")


@njit(cache=True, parallel=True)
def _probe(out):
    for i in prange(out.size):
        out[i] = i


def threading_layer() -> str:
    """The threading layer numba loaded (starting it with a trivial parallel kernel if needed)."""
    _probe(np.zeros(PARTS))
    return numba.threading_layer()


def use_threads(n: int) -> int:
    """n threads (clamped to 1 .. numba's pool size) for this thread's parallel kernels from now on
    (numba's setting is per calling thread); returns the number set."""
    n = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


def single_thread() -> None:
    """One thread for this (worker) thread's parallel kernels from now on."""
    use_threads(1)


def threads_per_run(cpus: int, workers: int) -> int:
    """Threads each of `workers` concurrent runs gets on `cpus` cores (at least 1)."""
    return max(1, cpus // max(1, workers))


def fast_layer_or_single_thread() -> str:
    """The loaded threading layer; with a slow one (workqueue) the kernels run on one thread."""
    layer = threading_layer()
    if layer not in FAST_LAYERS:
        single_thread()
    return layer
