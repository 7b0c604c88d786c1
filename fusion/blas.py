"""x @ u for take-long (..., 3) arrays without waking OpenBLAS's threads.

OpenBLAS runs a matrix-vector product on several threads once it is large enough (about
3,000 rows of 3), and its idle threads then spin for a while after the call, taking a
core from the engine's own thread pool (fusion/parallel.py). The same product in blocks
of rows below that size runs on the calling thread: each row's result is its own dot
product, computed by the same kernel, so the numbers are those of the one call
(tests/core/test_fast_paths_late.py checks the bits). A one-row block would take another
kernel, so no block is one row unless the whole array is.
"""
from __future__ import annotations

import numpy as np

# rows per block: OpenBLAS's gemv stays on one thread below 2304 * 4 elements
ROWS = 2048


def _edges(n: int, rows: int, fold: int = 1) -> list:
    """[(start, stop)] blocks of ``rows`` rows covering 0..n; a last block of one row takes
    ``fold`` rows from the one before (the kernel's remainder path, not its one-row path)."""
    edges = list(range(0, n, rows)) + [n]
    if edges[-1] - edges[-2] == 1:
        edges[-2] -= fold
    return list(zip(edges[:-1], edges[1:]))


def rows_dot(x, u) -> np.ndarray:
    """x (..., N, 3) @ u (3,): the numbers of ``x @ u``, in blocks of rows."""
    x = np.asarray(x)
    if x.ndim < 2 or x.shape[-2] <= ROWS:
        return x @ u
    out = np.empty(x.shape[:-1], np.result_type(x, u))
    blocks = _edges(x.shape[-2], ROWS)
    for lead in np.ndindex(*x.shape[:-2]):
        xm, om = x[lead], out[lead]
        for a, b in blocks:
            om[a:b] = xm[a:b] @ u
    return out


# rows per block of an (N, 3) @ (3, 3) product: OpenBLAS's dgemm runs on several threads
# once m * n * k exceeds 65536 * 4 (29,127 rows of 3 x 3 in the transposed layout)
MAT_ROWS = 16384


def rows_matmul(x, m, rows: int = MAT_ROWS, fold: int = 1) -> np.ndarray:
    """x (N, K) @ m (K, ...) in any layout (e.g. ``R.T``): the numbers of ``x @ m``, in
    blocks of ``rows`` rows (below OpenBLAS's threading size). Every row of the product is
    computed by the same kernel whichever block it is in (tests/core/
    test_fast_paths_early.py checks the bits); a last block of one row takes ``fold`` rows
    from the one before (as rows_dot; a kernel that works in groups of rows needs a
    multiple of its group there)."""
    x = np.asarray(x)
    n = x.shape[0]
    if x.ndim != 2 or n <= rows:
        return x @ m
    out = np.empty((n,) + np.shape(m)[1:], np.result_type(x, m))
    for a, b in _edges(n, rows, fold):
        np.matmul(x[a:b], m, out=out[a:b])
    return out
