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
from ...rigid import finite3, norm3_planes


def _base_block(Rb, Ob, Db, Fb, inferred_weight, not_tracked_weight, occluded_weight):
    """The terms' product of one block of sensor_weights (float32)."""
    f32 = np.float32
    w = np.where(Rb >= 0.75, f32(1.0), np.where(Rb >= 0.25, f32(inferred_weight),
                                                 f32(not_tracked_weight)))
    # NaN: not occluded
    w *= np.where(np.asarray(Ob, f32) < 0.5, f32(occluded_weight), f32(1.0))
    d = np.nan_to_num(np.asarray(Db, f32), nan=1.0)
    w *= f32(0.25) + f32(0.75) * d
    fb = np.nan_to_num(np.asarray(Fb, f32), nan=0.5)
    w *= f32(0.3) + f32(0.7) * np.clip(fb, 0, 1)
    return w


def _blocks(C, T, J):
    # in blocks of frames (every weight is its sensor-frame-joint's own): a block's
    # temporaries stay in the core's cache
    step = max(1, BLOCK // max(1, C * J))
    return [slice(a, min(T, a + step)) for a in range(0, T, step)]


def base_weights(R, O, D, F, *, inferred_weight: float = 0.1,
                 not_tracked_weight: float = 0.02, occluded_weight: float = 0.3) -> np.ndarray:
    """(C, T, J) float32 the part of ``sensor_weights`` that reads the terms alone (not the
    mirrored factor nor the registration): it can be computed before the mirrored factors
    are measured and handed to ``sensor_weights(..., base=)`` (the same numbers)."""
    R = np.asarray(R, np.float32)
    O, D, F = np.asarray(O), np.asarray(D), np.asarray(F)
    C, T, J = R.shape
    out = np.empty((C, T, J), np.float32)
    for f in _blocks(C, T, J):
        out[:, f] = _base_block(R[:, f], O[:, f], D[:, f], F[:, f], inferred_weight,
                                not_tracked_weight, occluded_weight)
    return out


def sensor_weights(R, O, D, F, *, mirrored=None, registration_mm=None,
                   inferred_weight: float = 0.1, not_tracked_weight: float = 0.02,
                   occluded_weight: float = 0.3, mirrored_weight: float = 0.5,
                   registration_scale_mm: float = 50.0, base=None) -> np.ndarray:
    """(C, T, J) weights >= 0 (0 where there is no data).

    R, O, D, F (C, T, J) float with NaN where the sensor has no data (the paper's terms);
    mirrored (C, T) bool: the skeleton was relabelled; mirrored_weight a number, (C,) per
    sensor or (C, T, J), its weight factor there; registration_mm (C,) the sensor's
    registration residual (NaN: unknown, no penalty); base: ``base_weights`` of these terms
    and weights, computed earlier (float32 (C, T, J), overwritten: the result)."""
    # float32 throughout: weights need no more, and the arrays are take-long
    f32 = np.float32
    R = np.asarray(R, f32)
    O, D, F = np.asarray(O), np.asarray(D), np.asarray(F)
    C, T, J = R.shape
    mw = None
    if mirrored is not None:
        # one factor for every sensor, or one per sensor (C,) (measured: robust.backviews)
        mirrored = np.asarray(mirrored)
        mw = np.asarray(mirrored_weight, f32)
        if mw.ndim == 1:
            mw = mw.reshape(-1, 1, 1)
        per_frame = mw.ndim == 3 and mw.shape[1] == T     # else broadcast as it is
    reg = None
    if registration_mm is not None:
        r = np.nan_to_num(np.asarray(registration_mm, np.float64), nan=0.0)
        reg = (1.0 / (1.0 + (r / registration_scale_mm) ** 2)).astype(f32)[:, None, None]
    if base is not None:
        assert base.shape == (C, T, J) and base.dtype == f32
    out = np.empty((C, T, J), f32) if base is None else base
    for f in _blocks(C, T, J):
        Rb = R[:, f]
        valid = np.isfinite(Rb)
        if base is None:
            w = _base_block(Rb, O[:, f], D[:, f], F[:, f], inferred_weight,
                            not_tracked_weight, occluded_weight)
        else:
            w = base[:, f]                  # a view: the factors below are applied in place
        if mw is not None:
            w *= np.where(mirrored[:, f, None], mw[:, f] if per_frame else mw, f32(1.0))
        if reg is not None:
            w *= reg
        w[~valid] = 0
        if base is None:
            out[:, f] = w
    return out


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
    ramp = _ramp(w <= 0, frames, w.dtype)
    others = np.clip(w.sum(axis=0, keepdims=True) - w, 0.0, 1.0)
    return w * np.maximum(ramp, (1.0 - others).astype(w.dtype, copy=False))


# up to this many frames the ramp is grown by dilating the absences one frame at a time
# (a few passes over booleans); longer ramps take the distances by running max/min
DILATE_FRAMES = 16


def _ramp(absent, frames, dtype) -> np.ndarray:
    """(C, T, J) the cross-fade ramp: the distance in frames to the nearest absent frame
    (along axis 1, the take's ends not absent) over frames + 1, capped to [0, 1], as the
    float64 quotient cast to dtype."""
    C, T, J = absent.shape
    if float(frames).is_integer() and frames <= DILATE_FRAMES:
        F = int(frames)
        # the ramp takes only the values k / (F + 1) of the distances k <= F + 1 (the rest
        # clip to 1): computed once each as below (int / float32 is a float64 quotient)
        lut = np.clip(np.arange(F + 2) / np.float32(frames + 1.0), 0.0, 1.0).astype(dtype)
        ramp = np.zeros(absent.shape, dtype)
        # near: an absent frame within k frames; where there is none, the distance is > k
        near = absent
        for k in range(F + 1):
            if k:
                grown = near.copy()
                grown[:, 1:] |= near[:, :-1]
                grown[:, :-1] |= near[:, 1:]
                near = grown
            np.copyto(ramp, lut[k + 1], where=~near)
        return ramp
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
    return np.clip(dist / np.float32(frames + 1.0), 0.0, 1.0).astype(dtype, copy=False)


# sensor-joint-frames per block of the robust average: its dozen temporaries of a block
# stay in the core's cache instead of streaming take-long arrays through memory (a third
# less time on long takes). Every number is its joint-frame's own (sums over the sensors
# only), so the blocks give those of the one piece.
BLOCK = 1 << 16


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
    w = np.asarray(w)
    C, T, J = w.shape
    step = max(1, BLOCK // max(1, C * J))
    kw = dict(scale_m=scale_m, reject_m=reject_m, iterations=iterations,
              single_share=single_share)
    if T <= step:
        return _average_block(P, w, **kw)
    out = None
    for a in range(0, T, step):
        b = min(T, a + step)
        r = _average_block(P[:, a:b], w[:, a:b], **kw)
        if out is None:
            out = (np.empty((T,) + r[0].shape[1:], r[0].dtype), np.empty((T, J), r[1].dtype),
                   np.empty((T, J), r[2].dtype), np.empty((C, T, J), r[3].dtype))
        out[0][a:b], out[1][a:b], out[2][a:b], out[3][:, a:b] = r
    return out


def _first_min(x):
    """(np.argmin(x, axis=0), x.min(axis=0)) for a short first axis: argmin's choice (the
    first minimum; the first NaN where there is one) from the fast min, counting the
    slices before the first that holds it (argmin across the slices is a slow loop)."""
    m = x.min(axis=0)
    return _first_hit(x, m), m


def _first_max(x):
    """(np.argmax(x, axis=0), x.max(axis=0)) as _first_min."""
    m = x.max(axis=0)
    return _first_hit(x, m), m


def _first_hit(x, m) -> np.ndarray:
    """(...) intp the first c with x[c] == m (the extreme m of x along axis 0; where m is
    NaN the first NaN: min and max propagate it), the last where none before it."""
    C = x.shape[0]
    if C == 1:
        return np.zeros(m.shape, np.intp)
    hit = x[:-1] == m
    if np.isnan(m).any():
        hit |= np.isnan(x[:-1])
    # the number of leading misses
    run = ~hit[0]
    idx = run.astype(np.intp)
    for c in range(1, C - 1):
        run &= ~hit[c]
        idx += run
    return idx


def _average_block(P, w, *, scale_m, reject_m, iterations, single_share):
    """robust_average of a block of frames. Positions coordinate-major inside, (C, 3, T, J):
    every operation then runs on contiguous (T, J) planes (a (T, J, 3) array's operations
    with a (T, J) one broadcast along the coordinates run three elements at a time). The
    numbers are those of the (T, J, 3) operations: sums over the sensors added one sensor
    after the other, as .sum(axis=0) of their stack adds them, and the norms norm3's (for
    float32 the bits of the einsum's; tests/core/test_fast_paths_middle.py checks both)."""
    f32 = np.float32
    w = np.where(finite3(P), np.asarray(w, f32), f32(0))
    C, T, J = w.shape
    # float32 inside (micrometres are plenty): half the memory traffic.
    # NaN -> 0 after the cast: the numbers of nan_to_num(P).astype(float32) (an infinity
    # stays one either way) without the float64 copy
    P0 = np.empty((C, 3, T, J), f32)
    np.copyto(P0, np.asarray(P).transpose(0, 3, 1, 2), casting="same_kind")
    np.copyto(P0, f32(0), where=np.isnan(P0))
    have = w > 0
    n = have.sum(axis=0)
    # weighted medoid: the sensor with the smallest weighted distance to the others
    if C > 1:
        cost = np.zeros((C, T, J), f32)
        d = np.empty((T, J), f32)
        for a in range(C):
            for b in range(a + 1, C):
                norm3_planes(P0[a], P0[b], out=d)
                np.minimum(d, 2 * reject_m, out=d)
                cost[a] += w[b] * d
                cost[b] += w[a] * d
        np.copyto(cost, f32(np.inf), where=~have)
        med, _ = _first_min(cost)
        # the medoid's position: one gather (med's sensor, same coordinate, frame, joint)
        rows = (med * (3 * T * J)).reshape(1, -1) + np.arange(T * J)
        rows = rows + (np.arange(3) * (T * J))[:, None]
        centre = np.take(P0.reshape(-1), rows).reshape(3, T, J)
    else:
        centre = P0[0].copy()
    r = np.empty((C, T, J), f32)
    tmp = np.empty((T, J), f32)
    for _ in range(max(1, iterations)):
        for c in range(C):
            norm3_planes(P0[c], centre, out=r[c])
        # eff = w / (1 + (r / scale_m) ** 2), the same operations in place
        eff = r / scale_m
        np.square(eff, out=eff)
        eff += 1.0
        np.divide(1.0, eff, out=eff)
        np.multiply(w, eff, out=eff)
        # a sensor far from the consensus is rejected for that joint when some other sensor
        # is within reach of it (a lone sensor is kept: better than a hole)
        far = r > reject_m
        near_other = have[0] & ~far[0]
        for c in range(1, C):
            near_other |= have[c] & ~far[c]
        far &= near_other
        np.copyto(eff, f32(0), where=far)
        s = eff.sum(axis=0)
        new = np.empty((3, T, J), f32)
        for k in range(3):
            np.multiply(eff[0], P0[0, k], out=new[k])
            for c in range(1, C):
                np.multiply(eff[c], P0[c, k], out=tmp)
                new[k] += tmp
        with np.errstate(invalid="ignore", divide="ignore"):
            new /= s
        centre = np.where(s > 0, new, centre)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(s > 0, eff / s, 0.0)
        for c in range(C):
            norm3_planes(P0[c], centre, out=r[c])
        dis = np.sqrt((share * r ** 2).sum(axis=0))
    none = n == 0
    pos = np.empty((T, J, 3))
    np.copyto(pos, centre.transpose(1, 2, 0))
    pos[none] = np.nan
    dis = np.where(none, np.nan, dis)
    top, top_share = _first_max(share)
    source = np.where(none, SOURCE_NONE, np.where(top_share >= single_share, top, SOURCE_BLEND))
    return pos, source.astype(np.int64), dis, share
