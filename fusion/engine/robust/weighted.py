"""Weighted fusion: per joint and frame a confidence-weighted robust average of the sensors.

Three steps, each with arrays in and out:

- ``sensor_weights``: a confidence in [0, 1] per sensor, frame and joint from the paper's
  terms R (tracked / inferred), O (occluded), D (temporal smoothness), F (normal facing the
  sensor), whether the skeleton was relabelled (mirrored fits are noisier) and the sensor's
  registration quality. Products of soft factors, so no single term zeroes a sensor that is
  the only one left.
- ``crossfade``: each sensor's weight ramps in and out over a few frames where its data
  starts or stops, so the fused joint does not jump when the set of sensors changes.
- ``robust_average``: start from the weighted medoid (the sensor closest to the others),
  then iteratively reweighted least squares with a Cauchy kernel; a sensor farther than
  ``reject_m`` from the consensus of the others gets weight 0 for that joint.
"""
from __future__ import annotations

import numpy as np

from ...result import SOURCE_BLEND, SOURCE_NONE
from ...rigid import finite3, norm3


def _norm(v):
    # |v| over the last axis; einsum avoids linalg.norm's temporaries on take-long arrays
    return np.sqrt(np.einsum("...k,...k->...", v, v))


def _dist_to(P0, centre, norm=_norm) -> np.ndarray:
    """(C, T, J) norm(P0[c] - centre) per sensor: one sensor's difference at a time, not the
    (C, T, J, 3) one (the same numbers, elementwise, with a quarter of the temporaries)."""
    out = np.empty(P0.shape[:-1], np.result_type(P0, centre))
    tmp = np.empty(centre.shape, out.dtype)
    for c in range(P0.shape[0]):
        np.subtract(P0[c], centre, out=tmp)
        out[c] = norm(tmp)
    return out


def sensor_weights(R, O, D, F, *, mirrored=None, registration_mm=None,
                   inferred_weight: float = 0.1, not_tracked_weight: float = 0.02,
                   occluded_weight: float = 0.3, mirrored_weight: float = 0.5,
                   registration_scale_mm: float = 50.0) -> np.ndarray:
    """(C, T, J) weights >= 0 (0 where there is no data).

    R, O, D, F (C, T, J) float with NaN where the sensor has no data (the paper's terms);
    mirrored (C, T) bool: the skeleton was relabelled; mirrored_weight a number, (C,) per
    sensor or (C, T, J), its weight factor there; registration_mm (C,) the sensor's
    registration residual (NaN: unknown, no penalty)."""
    # float32 throughout: weights need no more, and the arrays are take-long
    f32 = np.float32
    R = np.asarray(R, f32)
    valid = np.isfinite(R)
    w = np.where(R >= 0.75, f32(1.0), np.where(R >= 0.25, f32(inferred_weight),
                                                f32(not_tracked_weight)))
    w *= np.where(np.asarray(O, f32) < 0.5, f32(occluded_weight), f32(1.0))   # NaN: not occluded
    d = np.nan_to_num(np.asarray(D, f32), nan=1.0)
    w *= f32(0.25) + f32(0.75) * d
    f = np.nan_to_num(np.asarray(F, f32), nan=0.5)
    w *= f32(0.3) + f32(0.7) * np.clip(f, 0, 1)
    if mirrored is not None:
        # one factor for every sensor, or one per sensor (C,) (measured: robust.backviews)
        mw = np.asarray(mirrored_weight, f32)
        if mw.ndim == 1:
            mw = mw.reshape(-1, 1, 1)
        w *= np.where(np.asarray(mirrored)[..., None], mw, f32(1.0))
    if registration_mm is not None:
        r = np.nan_to_num(np.asarray(registration_mm, np.float64), nan=0.0)
        w *= (1.0 / (1.0 + (r / registration_scale_mm) ** 2)).astype(f32)[:, None, None]
    w[~valid] = 0
    return w


def crossfade(w: np.ndarray, frames: int) -> np.ndarray:
    """Scale each (sensor, joint) weight series by a ramp that rises over ``frames`` frames
    after a frame without data and falls over ``frames`` frames before one. w (C, T, J).

    The ramp is the distance (in frames) to the nearest frame where the weight is 0, divided
    by frames + 1, capped at 1: symmetric in time, so it adds no lag. The take's ends are not
    treated as missing data.

    The ramp only fades against the other sensors: it starts at 1 minus the weight the
    other sensors have there (capped to [0, 1]). Fading a sensor in over frames where the
    others are sure keeps the joint continuous; fading it in where the others hardly saw
    the joint (a lone mirrored back view, a guessed joint) would keep that poor estimate for
    the length of the ramp, and where no other sensor has it the value around the gap is
    this sensor's own (interpolated), so there is nothing to fade against."""
    w = np.asarray(w)
    if frames <= 0 or w.shape[1] == 0:
        return w.copy()
    C, T, J = w.shape
    absent = w <= 0
    big = 10 * (T + frames + 1)
    # frame numbers as int32 where they fit: half the memory of the take-long index arrays
    idx = np.arange(T, dtype=np.int32 if big < 2 ** 31 else np.int64)[None, :, None]
    last = np.where(absent, idx, -big)
    np.maximum.accumulate(last, axis=1, out=last)
    np.subtract(idx, last, out=last)                       # frames since the last absence
    nxt = np.where(absent, idx, big)[:, ::-1]
    np.minimum.accumulate(nxt, axis=1, out=nxt)
    nxt = nxt[:, ::-1]
    nxt -= idx                                             # frames to the next one
    dist = np.minimum(last, nxt, out=last)
    ramp = np.clip(dist / np.float32(frames + 1.0), 0.0, 1.0).astype(w.dtype, copy=False)
    others = np.clip(w.sum(axis=0, keepdims=True) - w, 0.0, 1.0)
    return w * np.maximum(ramp, (1.0 - others).astype(w.dtype, copy=False))


def robust_average(P, w, *, scale_m: float = 0.05, reject_m: float = 0.15,
                   iterations: int = 2, single_share: float = 0.999):
    """Robust weighted average of C sensors' positions.

    P (C, T, J, 3) world positions (NaN: none); w (C, T, J) weights (0: unused). Returns
    (positions (T, J, 3) NaN where no sensor, source (T, J) int: the sensor index where one
    sensor carries more than ``single_share`` of the weight, SOURCE_BLEND where several,
    SOURCE_NONE where none; disagreement (T, J) weighted RMS distance (m) of the contributing
    sensors from the result, NaN where none; share (C, T, J) each sensor's final share of
    the weight)."""
    P = np.asarray(P, np.float64)
    w = np.where(finite3(P), np.asarray(w, np.float32), np.float32(0))
    C, T, J = w.shape
    # float32 inside (micrometres are plenty): half the memory traffic on take-long arrays.
    # NaN -> 0 after the cast: the numbers of nan_to_num(P).astype(float32) (an infinity
    # stays one either way) without the float64 copy
    P0 = P.astype(np.float32)
    np.copyto(P0, np.float32(0), where=np.isnan(P0))
    have = w > 0
    n = have.sum(axis=0)
    # weighted medoid: the sensor with the smallest weighted distance to the others
    if C > 1:
        cost = np.zeros((C, T, J), np.float32)
        for a in range(C):
            for b in range(a + 1, C):
                d = np.minimum(_norm(P0[a] - P0[b]), 2 * reject_m)
                cost[a] += w[b] * d
                cost[b] += w[a] * d
        cost = np.where(have, cost, np.inf)
        med = np.argmin(cost, axis=0)
        centre = np.take_along_axis(P0, med[None, :, :, None], axis=0)[0]
    else:
        centre = P0[0]
    eff = w.copy()
    for _ in range(max(1, iterations)):
        r = _dist_to(P0, centre)
        k = 1.0 / (1.0 + (r / scale_m) ** 2)
        eff = w * k
        # a sensor far from the consensus is rejected for that joint when some other sensor
        # is within reach of it (a lone sensor is kept: better than a hole)
        far = r > reject_m
        near_other = (have & ~far).any(axis=0)
        eff = np.where(far & near_other[None], 0.0, eff)
        s = eff.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            new = (eff[..., None] * P0).sum(axis=0) / s[..., None]
        centre = np.where((s > 0)[..., None], new, centre)
    s = eff.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(s > 0, eff / s, 0.0)
        r = _dist_to(P0, centre, norm3)
        dis = np.sqrt((share * r ** 2).sum(axis=0))
    pos = np.where((n > 0)[..., None], centre.astype(np.float64), np.nan)
    dis = np.where(n > 0, dis, np.nan)
    top = np.argmax(share, axis=0)
    # the largest share is the one at top (a NaN where argmax found one): no gather needed
    top_share = share.max(axis=0)
    source = np.where(n == 0, SOURCE_NONE, np.where(top_share >= single_share, top, SOURCE_BLEND))
    return pos, source.astype(np.int64), dis, share
