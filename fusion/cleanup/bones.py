"""Constant bone lengths over the take.

``bone_lengths`` measures each bone (parent -> joint) as a robust, optionally weighted,
median over the take. ``enforce_lengths`` refits the skeleton frame by frame from the root
outwards: every bone keeps its direction in that frame and gets the take's length, so the
pose is kept and the sizes are constant (not a per-frame rescale of the whole body).
``fit_lengths`` is the least-squares version used by the robust method: a few rounds of
constraint projection spread each bone's length error over both its ends (a root-outward
refit alone hands the root's error and every bone's length error down the chain to the
hands and feet), then the exact root-outward refit along the resulting bone directions and
the translation that best matches the input.
"""
from __future__ import annotations

import numpy as np

from ..parallel import split_parts, thread_map
from ..rigid import norm3
from .gaps import topological_order


def _wmedian(x, w):
    if w.size and (w == 1.0).all():
        # unit weights (a measured joint-frame counts once): the cumulative weights are
        # 1, 2, ..., n exactly, so the weighted median is the ((n - 1) // 2)-th smallest
        # value: a selection instead of a sort
        k = (x.size - 1) // 2
        return float(np.partition(x, k)[k])
    o = np.argsort(x)
    x, w = x[o], w[o]
    c = np.cumsum(w)
    return float(x[np.searchsorted(c, 0.5 * c[-1])])


def bone_lengths(pos, parents, weights=None) -> np.ndarray:
    """(J,) median length (m) of the bone ending at each joint (NaN for the root or where
    never measured). pos (T, J, 3); weights (T, J) optional (e.g. not counting filled
    frames: weight 0)."""
    pos = np.asarray(pos, np.float64)
    T, J = pos.shape[:2]
    out = np.full(J, np.nan)
    idx = [j for j in range(J) if parents[j] >= 0]
    if not idx:
        return out
    # every bone's lengths in one pass, each bone's then a contiguous row
    L = np.ascontiguousarray(norm3(np.take(pos, idx, axis=1)
                                   - np.take(pos, [parents[j] for j in idx], axis=1)).T)
    W = (None if weights is None
         else np.ascontiguousarray(np.take(np.asarray(weights, np.float64), idx, axis=1).T))

    def one(k):
        w = np.ones(T) if W is None else W[k]
        ok = np.isfinite(L[k]) & (w > 0)
        if ok.any():
            out[idx[k]] = _wmedian(L[k][ok], w[ok])
    # each bone on its own (a selection or sort per bone): side by side on long takes
    if T >= SPLIT_FRAMES:
        thread_map(one, range(len(idx)))
    else:
        for k in range(len(idx)):
            one(k)
    return out


def enforce_lengths(pos, parents, lengths, _lead=None) -> np.ndarray:
    """pos (T, J, 3) -> a copy whose every bone (parent -> j) has length lengths[j] and the
    direction it had in pos. A zero-length (or missing) bone keeps the direction of the
    previous frame (or +y)."""
    pos = np.asarray(pos, np.float64)
    # in pos's own memory order: the bone fit hands in a component-major (J, 3, T) array
    # seen as (T, J, 3), whose joints' tracks are then contiguous here too
    out = pos.copy(order="K")
    T = pos.shape[0]
    for j in topological_order(parents):
        p = parents[j]
        if p < 0 or not np.isfinite(lengths[j]):
            continue
        d = pos[:, j] - pos[:, p]
        n = norm3(d)
        bad = ~(n > 1e-9)
        u = d / (np.where(bad, 1.0, n) if bad.any() else n)[:, None]
        if _lead is not None and bad[:1].any():
            # a stretch that starts on such a bone: its direction is the previous
            # stretch's (the caller then runs the take in one piece)
            _lead.append(j)
        if bad.any():
            last = np.array([0.0, 1.0, 0.0])
            for t in range(T):
                if bad[t]:
                    u[t] = last
                else:
                    last = u[t]
        out[:, j] = out[:, p] + lengths[j] * u
    return out


def length_std_mm(pos, parents) -> np.ndarray:
    """(J,) standard deviation over the take of each bone's length, mm (NaN: root)."""
    pos = np.asarray(pos, np.float64)
    out = np.full(pos.shape[1], np.nan)
    for j, p in enumerate(parents):
        if p >= 0:
            L = norm3(pos[:, j] - pos[:, p])
            L = L[np.isfinite(L)]
            if L.size:
                out[j] = float(L.std() * 1000)
    return out


# frames per stretch of a long take's bone fit run side by side (every frame is fitted on
# its own: the same numbers in any split)
SPLIT_FRAMES = 3000


def fit_lengths(pos, parents, lengths, iterations: int = 4) -> np.ndarray:
    """pos (T, J, 3) -> positions with every bone exactly lengths[j] long, close to pos in
    the least-squares sense (see the module docstring)."""
    pos = np.asarray(pos, np.float64)
    parts = split_parts(pos.shape[0], SPLIT_FRAMES)
    if len(parts) > 1:
        leads = [[] for _ in parts]
        out = thread_map(lambda k: _fit_lengths(pos[parts[k][0]:parts[k][1]], parents,
                                                lengths, iterations, leads[k]),
                         range(len(parts)))
        # a stretch whose first frame has a zero-length bone takes its direction from the
        # frames before it (enforce_lengths): then the take in one piece
        if not any(leads[1:]):
            return np.concatenate(out)
    return _fit_lengths(pos, parents, lengths, iterations)


def _fit_lengths(pos, parents, lengths, iterations, lead=None):
    # component-major (J, 3, T): each step reads and writes two joints' whole tracks, and
    # each coordinate of a track is contiguous (the same arithmetic, elementwise, as on
    # (T, J, 3); contiguous passes instead of strided ones on long takes)
    x = np.ascontiguousarray(pos.transpose(1, 2, 0))
    order = [j for j in topological_order(parents) if parents[j] >= 0
             and np.isfinite(lengths[j])]
    for _ in range(max(0, iterations)):
        for j in order:
            p = parents[j]
            d = x[j] - x[p]
            # norm3's sum, x*x + y*y + z*z in that order
            n = d[0] * d[0]
            n += d[1] * d[1]
            n += d[2] * d[2]
            np.sqrt(n, out=n)
            if (n > 1e-9).all():
                # no zero-length bone: the guarded expression's numbers without its guards
                d *= (n - lengths[j]) / n
            else:
                d = np.where(n > 1e-9, (n - lengths[j]) / np.maximum(n, 1e-9), 0.0) * d
            d *= 0.5
            x[j] -= d
            x[p] += d
    x = enforce_lengths(x.transpose(2, 0, 1), parents, lengths, lead)
    # the translation that best matches the input (mean offset over the joints)
    # (x is component-major: both results made in frame-major order, as the means sum it)
    d = np.subtract(pos, x, order="C")
    # no NaN: nanmean is the mean (the same sum over the joints and division by their count)
    off = (d.mean(axis=1, keepdims=True) if not np.isnan(d).any()
           else np.nan_to_num(np.nanmean(d, axis=1, keepdims=True)))
    return np.add(x, off, order="C")
