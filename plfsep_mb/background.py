"""Work handed to a thread of low scheduling priority while the caller goes on (what NumPy's
products, zlib and numba's nogil kernels compute runs outside the GIL, so on a second core).

The thread's nice value (NICE; Linux sets it per thread) lets it run on a core the caller and the
machine's other work leave idle without slowing either when there is none; whoever needs the result
then waits for it (Future.result), so the caller is never much later than doing the work itself.
"""

from __future__ import annotations

import contextlib
import os
import threading
from concurrent.futures import ThreadPoolExecutor

#: the nice value of a background thread
NICE = 10


def _lower_priority() -> None:
    with contextlib.suppress(AttributeError, OSError):   # (no per-thread nice: the thread runs as is)
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), NICE)


def low_priority_pool(name: str) -> ThreadPoolExecutor:
    """A one-thread pool whose thread runs at NICE; shut it down (wait=False) once its jobs are in."""
    return ThreadPoolExecutor(1, thread_name_prefix=name, initializer=_lower_priority)
