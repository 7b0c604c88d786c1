"""Per-joint selection (spec section 4) and the user's per-frame overrides."""
from __future__ import annotations

import numpy as np

from ..errors import TakeError
from ..result import SOURCE_NONE


def override_masks(overrides, sensor_names, joint_set, n_frames: int):
    """Turn Override rules into (force (C, T, J) bool, exclude (C, T, J) bool).

    Rules apply in order; for one (frame, joint) a later force replaces an earlier force of
    another sensor, and a later exclude cancels a force of the same sensor. An unknown sensor
    or joint raises TakeError."""
    C, J = len(sensor_names), len(joint_set)
    force = np.zeros((C, n_frames, J), bool)
    exclude = np.zeros((C, n_frames, J), bool)
    for k, o in enumerate(overrides):
        if o.sensor not in sensor_names:
            raise TakeError(f"override {k + 1}: unknown sensor {o.sensor!r} (sensors: "
                            f"{', '.join(sensor_names)})")
        try:
            joints = list(joint_set.resolve(o.joints))
        except TakeError as e:
            raise TakeError(f"override {k + 1}: {e.detail}") from None
        c = sensor_names.index(o.sensor)
        a, b = max(int(o.first), 0), min(int(o.last), n_frames - 1)
        if b < a:
            continue
        sl = (slice(a, b + 1),)
        if o.mode == "force":
            force[(slice(None),) + sl + (joints,)] = False
            force[(c,) + sl + (joints,)] = True
            exclude[(c,) + sl + (joints,)] = False
        else:
            exclude[(c,) + sl + (joints,)] = True
            force[(c,) + sl + (joints,)] = False
    return force, exclude


def select(S: np.ndarray, candidate: np.ndarray, tie_eps: float, force=None, exclude=None,
           usable=None):
    """Per joint and frame the candidate sensor with the highest S; where the previous
    frame's sensor is still a candidate and within tie_eps of the best, keep it (the paper's
    flicker). S (C, T, J) float; candidate (C, T, J) bool; force/exclude from override_masks;
    usable (C, T, J) bool: the sensor has a position (a forced sensor without one is ignored).
    Returns source (T, J) int (SOURCE_NONE where no candidate)."""
    C, T, J = S.shape
    cand = candidate.copy()
    if exclude is not None:
        cand &= ~exclude
    if usable is None:
        usable = np.isfinite(S)
    cand &= usable
    Sm = np.where(cand, np.nan_to_num(S, nan=-np.inf), -np.inf)
    forced = None
    if force is not None:
        f = force & usable
        forced = np.where(f.any(axis=0), np.argmax(f, axis=0), -1)   # (T, J)
    src = np.full((T, J), SOURCE_NONE, np.int64)
    prev = np.full(J, SOURCE_NONE, np.int64)
    jj = np.arange(J)
    for t in range(T):
        s = Sm[:, t]                                   # (C, J)
        best = np.argmax(s, axis=0)
        bmax = s[best, jj]
        pick = np.where(np.isfinite(bmax), best, SOURCE_NONE)
        pv = np.where(prev >= 0, prev, 0)
        keep = (prev >= 0) & np.isfinite(s[pv, jj]) & (s[pv, jj] >= bmax - tie_eps)
        pick = np.where(keep, prev, pick)
        if forced is not None:
            pick = np.where(forced[t] >= 0, forced[t], pick)
        src[t] = pick
        prev = pick
    return src


def switches(source: np.ndarray) -> np.ndarray:
    """(J,) number of frames where a joint's source changes between two used sensors."""
    a, b = source[1:], source[:-1]
    return ((a != b) & (a >= 0) & (b >= 0)).sum(axis=0)
