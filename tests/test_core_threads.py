"""Thread policy of the compiled core (core.threads): a study's runs share the cores, a run's kernels
use the threads it is given (numba's setting is per calling thread)."""
import threading

import numba

from plfsep_mb.core import threads


def test_threads_per_run_shares_the_cores():
    assert threads.threads_per_run(2, 1) == 2
    assert threads.threads_per_run(2, 2) == 1
    assert threads.threads_per_run(2, 8) == 1       # never below one
    assert threads.threads_per_run(16, 3) == 5


def test_use_threads_is_clamped_and_per_thread():
    pool = numba.config.NUMBA_NUM_THREADS
    seen = {}

    def worker():
        seen["set"] = threads.use_threads(10 * pool)
        seen["got"] = numba.get_num_threads()

    before = numba.get_num_threads()
    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == {"set": pool, "got": pool}
    assert numba.get_num_threads() == before      # the caller's setting is untouched
    assert threads.use_threads(0) == 1
    threads.use_threads(before)


def test_a_layer_is_loaded():
    assert threads.fast_layer_or_single_thread() in ("omp", "tbb", "workqueue")
