"""The fusion methods: per-joint selection (spec section 4), the averaging baseline, the
user's per-frame overrides, and the provenance of the result (source switches).

A fusion method is a function ``method(terms, geometry, candidates, states, force,
exclude, params) -> Fused`` registered in ``FUSION_METHODS``; core calls the one
params.method names.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import TakeError
from ..result import SOURCE_BLEND, SOURCE_NONE
from ..take import INFERRED, TRACKED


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


def source_switches(source: np.ndarray) -> list:
    """Frames where the per-frame majority source sensor changes: [(frame, sensor index)].

    ``source`` (T, J) int with negative codes for blend/none; frame 0 is always listed.
    """
    src = np.asarray(source)
    if src.size == 0:
        return []
    T = src.shape[0]
    K = int(max(src.max(), -2)) + 3           # codes -2.. max shifted to 0..
    counts = np.zeros((T, K), np.int64)
    rows = np.repeat(np.arange(T), src.shape[1])
    np.add.at(counts, (rows, src.reshape(-1) + 2), 1)
    major = np.argmax(counts, axis=1) - 2
    change = np.nonzero(np.diff(major) != 0)[0] + 1
    return [(0, int(major[0]))] + [(int(t), int(major[t])) for t in change]


# ----------------------------------------------------------------------------------------
# the fusion methods


@dataclass
class Fused:
    positions: np.ndarray    # (T, J, 3) world positions, NaN: none
    source: np.ndarray       # (T, J) int: sensor index, SOURCE_NONE or SOURCE_BLEND


def paper(terms, geometry, candidates, states, force, exclude, params) -> Fused:
    """The paper's selection: per joint the candidate sensor with the highest S, with tie
    hysteresis. candidates (C, T) bool: the gated sensors."""
    valid = geometry.valid
    cand = candidates[:, :, None] & valid
    source = select(terms["S"], cand, params.tie_eps, force, exclude, usable=valid)
    pick = np.where(source >= 0, source, 0)
    positions = np.take_along_axis(geometry.positions, pick[None, :, :, None], axis=0)[0]
    positions[source < 0] = np.nan
    return Fused(positions, source)


def average(terms, geometry, candidates, states, force, exclude, params) -> Fused:
    """Baseline: per joint the mean of every registered sensor's position where TRACKED
    (INFERRED ones only where no sensor tracks it). A force override uses that sensor only.
    The gating is not used."""
    valid = geometry.valid & ~exclude
    force = force & geometry.valid
    Pw = geometry.positions
    tracked = valid & (states == TRACKED)
    inferred = valid & (states == INFERRED)
    use = np.where(tracked.any(axis=0)[None], tracked, inferred)
    use = np.where(force.any(axis=0)[None], force, use)
    n = use.sum(axis=0)
    with np.errstate(invalid="ignore"):
        pos = np.where(use[..., None], Pw, 0.0).sum(axis=0) / n[..., None]
    pos[n == 0] = np.nan
    source = np.where(n == 0, SOURCE_NONE,
                      np.where(n == 1, np.argmax(use, axis=0), SOURCE_BLEND))
    return Fused(pos, source)


FUSION_METHODS = {"paper": paper, "average": average}
