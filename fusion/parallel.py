"""Independent numpy jobs on a small pool of threads.

The registration's sensor pairs, and per-sensor work on take-long arrays, are independent
jobs whose time is spent inside numpy (which releases the GIL): on a machine with two or
more cores they run side by side. Every job computes exactly what it would on one thread
(nothing is shared between jobs), so results do not depend on the number of workers.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

# None: the CPU count, at most MAX_WORKERS; 1: every job on the calling thread (tests and
# benchmarks set it to compare)
WORKERS = None
MAX_WORKERS = 4


def workers() -> int:
    return WORKERS or min(os.cpu_count() or 1, MAX_WORKERS)


def thread_map(fn, jobs) -> list:
    """[fn(job) for job in jobs], in that order, on up to workers() threads; the first
    error is re-raised."""
    jobs = list(jobs)
    n = min(len(jobs), workers())
    if n <= 1:
        return [fn(j) for j in jobs]
    with ThreadPoolExecutor(n) as pool:
        return list(pool.map(fn, jobs))
