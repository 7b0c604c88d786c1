"""Independent numpy jobs on a small pool of threads.

The registration's sensor pairs, and per-sensor work on take-long arrays, are independent
jobs whose time is spent inside numpy (which releases the GIL): on a machine with two or
more cores they run side by side. Every job computes exactly what it would on one thread
(nothing is shared between jobs), so results do not depend on the number of workers.
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

# None: the CPU count, at most MAX_WORKERS; 1: every job on the calling thread (tests and
# benchmarks set it to compare)
WORKERS = None
MAX_WORKERS = 4


def workers() -> int:
    return WORKERS or min(os.cpu_count() or 1, MAX_WORKERS)


# set in the pool's threads: a job that calls thread_map itself (a stage split into
# stretches, run beside another stage) runs its jobs on its own thread, so the machine's
# cores are not oversubscribed by pools inside pools
_inside = threading.local()


def _run_marked(fn, job):
    _inside.busy = True
    try:
        return fn(job)
    finally:
        _inside.busy = False


def thread_map(fn, jobs) -> list:
    """[fn(job) for job in jobs], in that order, on up to workers() threads (on the calling
    thread alone when it is itself one of a pool's); the first error is re-raised."""
    jobs = list(jobs)
    n = min(len(jobs), workers())
    if n <= 1 or getattr(_inside, "busy", False):
        return [fn(j) for j in jobs]
    with ThreadPoolExecutor(n) as pool:
        return list(pool.map(lambda j: _run_marked(fn, j), jobs))


def run_beside(*fns) -> list:
    """[f() for f in fns], side by side on the pool (thread_map of the calls)."""
    return thread_map(lambda f: f(), fns)


def split_parts(n: int, min_size: int) -> list:
    """[(start, stop)] covering 0..n in up to workers() parts of at least min_size each
    (one part when n is small or the pool has one worker): the stretches a job splits
    into where each element is computed on its own (the same numbers in any split)."""
    k = max(1, min(workers(), n // max(1, min_size)))
    if getattr(_inside, "busy", False):
        k = 1
    edges = [round(i * n / k) for i in range(k + 1)]
    return list(zip(edges[:-1], edges[1:]))


def run_aside(first, then) -> tuple:
    """(first(), then()) with first on a thread of its own beside then on the calling
    thread: then keeps the pool for its own jobs, first runs its jobs on its thread (as a
    pool job does). For two stages in that order that read the same inputs and write
    nothing the other reads: an error is raised as if they had run one after the other
    (first's, else then's). One worker (or already inside a pool): one after the other."""
    if workers() <= 1 or getattr(_inside, "busy", False):
        a = first()
        return a, then()
    box = {}

    def job():
        _inside.busy = True
        try:
            box["out"] = first()
        except BaseException as e:          # re-raised on the calling thread
            box["err"] = e

    t = threading.Thread(target=job, name="run_aside", daemon=True)
    t.start()
    try:
        b = then()
    except BaseException:
        t.join()
        if "err" in box:
            raise box["err"] from None
        raise
    t.join()
    if "err" in box:
        raise box["err"]
    return box["out"], b
