"""The actor's front and the sequential gating rules (spec sections 1-2, made explicit).

Once the sensors are registered, each one's torso normal gives a line through the actor; the
faces found give its sign. ``track_front`` follows the front through the take (``voted_front``
is the untracked alternative), ``continuity_and_fallback`` applies the paper's continuity and
fallback rules against it, and ``mirrored_candidates`` flags skeletons whose left and right
are swapped against it. Plain arrays in and out; no image is touched here.
"""
from __future__ import annotations

import numpy as np

from .faces import CONTINUITY, FALLBACK


def voted_front(faced: np.ndarray, available: np.ndarray, sensor_front: np.ndarray):
    """(front (T, 3), fresh (T,) bool): the mean of the fronts of the sensors whose face was
    found (or gap-filled) in each frame, NaN where none voted; fresh where some did. The
    front before ``track_front`` (``front_tracking`` off): it goes stale while no face is
    seen anywhere."""
    trusted = faced & available & np.isfinite(sensor_front).all(axis=-1)
    m = np.where(trusted[..., None], np.nan_to_num(sensor_front), 0.0).sum(axis=0)   # (T, 3)
    nm = np.linalg.norm(m, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        front = np.where((nm > 1e-9)[:, None], m / nm[:, None], np.nan)
    return front, np.isfinite(front).all(axis=1)


ANCHOR_MIN_DOT = 0.3   # |front . view| a face must show to fix or override the front's sign


def track_front(axes: np.ndarray, available: np.ndarray, found: np.ndarray, view: np.ndarray,
                max_turn_deg: float = 60.0):
    """The actor's front in every frame, tracked through the take (ours, the paper's "normal
    of the root joint from the previous frame" made explicit).

    axes (C, T, 3): each registered sensor's torso normal in world axes, used *without its
    sign*: a back-facing (mirrored) fit swaps left and right, which flips the sign of its
    torso normal but not the line, so every sensor, mirrored or not, measures the line. The
    sign comes from the previous frame (an actor does not turn 90 degrees in one frame); a
    frame where a face is found (found (C, T)) fixes it outright, since the actor faces that
    sensor: front . view > 0 (view (C, T, 3) unit vectors from the root to each sensor).
    A measurement more than max_turn_deg from the previous front is not believed (a glitch,
    or the torso seen edge-on): the previous front is held. Frames before the first face are
    tracked backwards from it.

    Returns (front (T, 3), NaN before any face or where nothing was ever measured; fresh (T,)
    bool: measured in that frame rather than held). Without any face the sign is unknown and
    the front stays NaN throughout.
    """
    C, T = available.shape
    front = np.full((T, 3), np.nan)
    fresh = np.zeros(T, bool)
    with np.errstate(invalid="ignore"):
        ok = available & np.isfinite(axes).all(axis=-1)
    anchors = found & ok & np.isfinite(view).all(axis=-1)
    if not anchors.any():
        return front, fresh
    cos_max = float(np.cos(np.radians(max_turn_deg)))

    def measure(t, ref):
        a = axes[ok[:, t], t]
        if a.shape[0] == 0:
            return None
        a = a * np.where(a @ ref < 0, -1.0, 1.0)[:, None]
        m = a.sum(axis=0)
        n = np.linalg.norm(m)
        return m / n if n > 1e-9 else None

    def step(t, prev):
        """The front in frame t from the previous one (or None); (front, fresh)."""
        if anchors[:, t].any():
            a = view[anchors[:, t], t].sum(axis=0)
            a /= max(np.linalg.norm(a), 1e-9)
            m = measure(t, prev if prev is not None else a)
            # The face says the actor looks towards that sensor: front . view > 0. A face in
            # profile, seen by a sensor at right angles to the front, says nothing about the
            # sign (front . view near 0, either way by noise), so only a clear disagreement
            # overrides the previous frame, and only a clear answer starts the tracking.
            if m is not None:
                d = float(m @ a)
                if prev is None and abs(d) < ANCHOR_MIN_DOT:
                    return None, False
                if d < -ANCHOR_MIN_DOT or (prev is None and d < 0):
                    m = -m
                return m, True
        if prev is None:
            return None, False
        m = measure(t, prev)
        if m is None or m @ prev < cos_max:
            return prev, False
        return m, True

    first = int(np.flatnonzero(anchors.any(axis=0))[0])
    prev = None
    for t in range(first, T):
        prev, fresh[t] = step(t, prev)
        if prev is not None:
            front[t] = prev
    known = np.flatnonzero(np.isfinite(front).all(axis=1))
    if known.size == 0:
        return front, fresh
    first = int(known[0])
    prev = front[first]
    for t in range(first - 1, -1, -1):
        prev, fresh[t] = step(t, prev)
        if prev is not None:
            front[t] = prev
    return front, fresh


def continuity_and_fallback(faced: np.ndarray, reasons: np.ndarray, front: np.ndarray,
                            fresh: np.ndarray, view: np.ndarray, available: np.ndarray,
                            min_dot: float, fallback_margin: float, max_frames: int = 30,
                            prefer: "np.ndarray | None" = None):
    """The sequential rules. faced (C, T) bool from faces and gap filling; reasons (C, T) int8
    (updated in place); front (T, 3) the actor's front (``track_front`` or ``voted_front``,
    NaN: unknown) and fresh (T,) whether it was measured in that frame; view (C, T, 3) unit
    vectors from the actor's root to each sensor; available (C, T) bool: the sensor has a
    skeleton there.

    Where the front is unknown the last known one stands in, and before the first one the
    first. continuity: a sensor faced in t-1 (by any rule) that lost its face in t stays a
    candidate while front . view > min_dot; while the front is stale (held, not measured),
    for at most max_frames frames in a row (ours). fallback: a frame with no candidate takes
    the sensor(s) whose view best matches the front (within fallback_margin of the best dot
    product), or every available sensor when no front was ever known. prefer (C, T) bool,
    optional: the fallback looks only at these where any is available (the sensors whose
    skeleton agrees with the front, so a mirrored fit is not picked while a good one exists).
    Returns (final (C, T) bool, front (T, 3) as given)."""
    C, T = faced.shape
    out = faced.copy()
    front = np.asarray(front, np.float64)
    known = np.flatnonzero(np.isfinite(front).all(axis=1))
    last_front = front[known[0]] if known.size else np.full(3, np.nan)
    run = np.zeros(C, np.int64)
    for t in range(T):
        if np.isfinite(front[t]).all():
            last_front = front[t]
        f = last_front
        if t > 0 and np.isfinite(f).all():
            dots = view[:, t] @ f
            with np.errstate(invalid="ignore"):
                keep = (~out[:, t] & out[:, t - 1] & available[:, t] & (dots > min_dot)
                        & (run < max_frames))
            out[keep, t] = True
            reasons[keep, t] = CONTINUITY
            # the cap is for a stale front: while it is measured, the paper's rule (the root
            # normal still faces the sensor) holds as it is
            run = np.where(keep, 0 if fresh[t] else run + 1, 0)
        if not (out[:, t] & available[:, t]).any() and available[:, t].any():
            pool = available[:, t]
            if prefer is not None and (pool & prefer[:, t]).any():
                pool = pool & prefer[:, t]
            if np.isfinite(f).all():
                dots = view[:, t] @ f
                dots = np.where(pool & np.isfinite(dots), dots, -np.inf)
                pick = pool & (dots >= dots.max() - fallback_margin)
            else:
                pick = pool.copy()
            out[pick, t] = True
            reasons[pick, t] = FALLBACK
    return out, front


def mirrored_candidates(faced: np.ndarray, torso_front: np.ndarray, front: np.ndarray,
                        keep_all: bool = True):
    """(C, T) bool: candidates whose own torso front opposes the actor's front (ours).

    torso_front (C, T, 3) from each sensor's registered skeleton; front (T, 3) the actor's
    front (NaN: unknown; the last known one stands in). A mirrored fit swaps left and right,
    which turns its torso front around. A frame whose every candidate looks mirrored keeps
    them (keep_all): then the front estimate is the doubtful part, not all the sensors.
    """
    T = front.shape[0]
    f = front.copy()
    known = np.isfinite(f).all(axis=1)
    if not known.any():
        return np.zeros(faced.shape, bool)
    idx = np.where(known, np.arange(T), 0)
    np.maximum.accumulate(idx, out=idx)
    f = f[idx]
    f[~np.isfinite(f).all(axis=1)] = front[np.flatnonzero(known)[0]]
    with np.errstate(invalid="ignore"):
        d = np.einsum("ctk,tk->ct", torso_front, f)
    flip = faced & (d < 0)
    if not keep_all:
        return flip
    all_flip = faced.any(axis=0) & ~(faced & ~flip).any(axis=0)
    flip[:, all_flip] = False
    return flip
