"""One BLAS thread while the engine computes.

numpy's OpenBLAS starts a thread per core and, between calls, lets those threads spin for
a while. The engine's matrix products are small-by-3 ones on take-long arrays: the extra
threads gain nothing there, and their spinning takes the cores from the engine's own
threads (``parallel``: the sensor pairs side by side). Measured on the 10-minute re-fuse
bench (docs/accuracy.md): 0.45 s of 3.1 s wall and 1.5 s of CPU.

``one_blas_thread()`` sets OpenBLAS to one thread for its block and puts the count back
after. It finds the OpenBLAS numpy loaded (the library mapped into the process, or the one
in numpy's bundled libraries) and does nothing where there is none (another BLAS, or a
build without the call): the numbers are those of a one-thread run either way. With one
BLAS thread a product's rounding no longer depends on the machine's core count.
"""
from __future__ import annotations

import contextlib
import ctypes
import glob
import os
import threading

_lock = threading.Lock()
_state = {"lib": None, "depth": 0, "saved": None}


def _candidates() -> list:
    out = []
    try:                                       # Linux: what this process has mapped
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            for line in f:
                if "openblas" in line.lower():
                    p = line.split()[-1]
                    if p not in out and os.path.isfile(p):
                        out.append(p)
    except OSError:
        pass
    import numpy
    base = os.path.dirname(numpy.__file__)
    for pat in ("../numpy.libs/*openblas*", ".libs/*openblas*", ".dylibs/*openblas*"):
        out += [p for p in sorted(glob.glob(os.path.join(base, pat))) if p not in out]
    return out


def _openblas():
    """(get, set) of the loaded OpenBLAS's thread count, or False."""
    if _state["lib"] is None:
        _state["lib"] = False
        for path in _candidates():
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            # numpy 1's OpenBLAS (64-bit ints: "64_"), numpy 2's scipy_openblas
            for name in ("openblas_%s_num_threads64_", "scipy_openblas_%s_num_threads64_",
                         "openblas_%s_num_threads", "scipy_openblas_%s_num_threads"):
                get = getattr(lib, name % "get", None)
                put = getattr(lib, name % "set", None)
                if get is not None and put is not None:
                    get.restype, get.argtypes = ctypes.c_int, []
                    put.restype, put.argtypes = None, [ctypes.c_int]
                    _state["lib"] = (get, put)
                    return _state["lib"]
    return _state["lib"]


def threads() -> "int | None":
    """OpenBLAS's current thread count (None: no OpenBLAS found)."""
    lib = _openblas()
    return lib[0]() if lib else None


@contextlib.contextmanager
def one_blas_thread():
    """OpenBLAS on one thread inside the block (nested blocks: the outermost restores)."""
    lib = _openblas()
    if not lib:
        yield
        return
    with _lock:
        if _state["depth"] == 0:
            _state["saved"] = lib[0]()
            if _state["saved"] > 1:
                lib[1](1)
        _state["depth"] += 1
    try:
        yield
    finally:
        with _lock:
            _state["depth"] -= 1
            if _state["depth"] == 0 and _state["saved"] and _state["saved"] > 1:
                lib[1](_state["saved"])
