"""Every joint in every frame: fill what no sensor gave.

Short interior gaps (at most ``max_interp_frames``) are interpolated linearly in world
space. Everything else (long gaps, the take's ends, a joint never seen) is rebuilt from its
parent with a bone-length-constrained offset: the joint's offset from its parent is taken
from the frames on either side of the gap, interpolated between them (normalised to the
bone's length, so the bone neither shrinks nor grows), or held from the nearest side at the
ends. The root is interpolated (held at the ends). Each filled value is reported in the
returned mask, for the provenance.
"""
from __future__ import annotations

import numpy as np

from ..rigid import finite3, norm3


def topological_order(parents) -> list:
    """Joint indices with every parent before its children."""
    J = len(parents)
    order, seen = [], set()

    def visit(j):
        if j in seen:
            return
        p = parents[j]
        if p >= 0:
            visit(p)
        seen.add(j)
        order.append(j)
    for j in range(J):
        visit(j)
    return order


def _runs(missing):
    """(start, end_exclusive) of the True runs of a 1-D bool array."""
    m = np.concatenate([[False], missing, [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _own(pos, overwrite):
    """pos as float64, a copy unless overwrite (the caller's own array, edited in place)."""
    if overwrite and isinstance(pos, np.ndarray) and pos.dtype == np.float64:
        return pos
    return np.array(pos, np.float64)


def interpolate_short(pos, max_frames: int, *, overwrite: bool = False):
    """Linear interpolation of interior NaN runs of at most max_frames frames, per joint.
    pos (T, J, 3) (filled in place with overwrite). Returns (new pos, filled (T, J) bool)."""
    pos = _own(pos, overwrite)
    T, J = pos.shape[:2]
    filled = np.zeros((T, J), bool)
    if max_frames <= 0:
        return pos, filled
    have = finite3(pos)
    for j in range(J):
        for a, b in _runs(~have[:, j]):
            if a == 0 or b == T or b - a > max_frames:
                continue
            w = (np.arange(a, b) - (a - 1)) / (b - (a - 1))
            pos[a:b, j] = pos[a - 1, j] * (1 - w[:, None]) + pos[b, j] * w[:, None]
            filled[a:b, j] = True
    return pos, filled


def fill_long(pos, parents, lengths=None, *, overwrite: bool = False):
    """Fill every remaining NaN of pos (T, J, 3) from the parent chain (see the module
    docstring; in place with overwrite). lengths (J,) bone lengths (parent -> joint),
    NaN/None: measured here as the median. Returns (new pos, filled (T, J) bool,
    never_seen (J,) bool)."""
    pos = _own(pos, overwrite)
    T, J = pos.shape[:2]
    filled = np.zeros((T, J), bool)
    never = np.zeros(J, bool)
    if T == 0:
        return pos, filled, never
    have0 = finite3(pos)
    if lengths is None:
        lengths = np.full(J, np.nan)
    lengths = np.asarray(lengths, np.float64).copy()
    for j in topological_order(parents):
        p = parents[j]
        miss = ~finite3(pos[:, j])
        if not miss.any():
            continue
        if p < 0:
            ok = ~miss
            if not ok.any():
                pos[:, j] = 0.0
                never[j] = True
            else:
                t = np.arange(T)
                for k in range(3):
                    pos[miss, j, k] = np.interp(t[miss], t[ok], pos[ok, j, k])
            filled[miss, j] = True
            continue
        # offsets from the parent where both were known (the parent may itself be filled)
        off = pos[:, j] - pos[:, p]
        ok = have0[:, j] & finite3(off)
        L = lengths[j]
        offk = off[ok]
        nk = norm3(offk)
        if not np.isfinite(L):
            L = float(np.median(nk)) if ok.any() else np.nan
        if not ok.any():
            # never seen: hang it below the parent at a token length (stated in the
            # result's warnings by the caller)
            never[j] = True
            d = np.array([0.0, -1.0, 0.0])
            pos[:, j] = pos[:, p] + d * (0.05 if not np.isfinite(L) else L)
            filled[:, j] = True
            continue
        # the unit offsets where known, interpolated at the missing frames only (each
        # frame's value is its own: the numbers of interpolating every frame)
        t = np.arange(T)
        tk, tm = t[ok], t[miss]
        with np.errstate(invalid="ignore", divide="ignore"):
            u = offk / nk[:, None]
        ui = np.empty((tm.size, 3))
        for k in range(3):
            ui[:, k] = np.interp(tm, tk, u[:, k])
        n = norm3(ui, keepdims=True)
        ui = ui / np.maximum(n, 1e-9)
        pos[miss, j] = pos[miss, p] + L * ui
        filled[miss, j] = True
    return pos, filled, never


def short_guesses(measured, tracked, max_frames: int):
    """(T, J) bool: the joint-frames to drop in favour of filling. measured (T, J) has a
    fused value, tracked (T, J) some sensor TRACKED the joint there (not only inferred it).
    A run of measured but untracked frames of at most ``max_frames`` that touches a tracked
    frame on either side is a guess the tracked frames around it can do better (a Kinect
    joint is inferred where it is occluded: a guess from the rest of the body); a longer
    run is kept, a guess being better than nothing there."""
    measured = np.asarray(measured, bool)
    tracked = np.asarray(tracked, bool) & measured
    T, J = measured.shape
    out = np.zeros((T, J), bool)
    if max_frames <= 0:
        return out
    guess = measured & ~tracked
    for j in np.flatnonzero(guess.any(axis=0)):
        for a, b in _runs(guess[:, j]):
            if b - a > max_frames:
                continue
            if (a > 0 and tracked[a - 1, j]) or (b < T and tracked[b, j]):
                out[a:b, j] = True
    return out


def fill_gaps(pos, parents, max_interp_frames: int = 10, lengths=None, *,
              overwrite: bool = False):
    """Both steps (on one copy of pos, or on pos itself with overwrite). Returns (pos with
    no NaN, filled (T, J) bool, never_seen (J,) bool)."""
    pos, f1 = interpolate_short(pos, max_interp_frames, overwrite=overwrite)
    pos, f2, never = fill_long(pos, parents, lengths, overwrite=True)
    return pos, f1 | f2, never
