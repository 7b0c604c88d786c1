"""Camera clocks from the skeletons: each sensor's time offset (and drift) against the take.

Streams recorded on different PCs start at different times and their clocks drift. The
skeletons themselves say when. Per pair of sensors (docs/method.md, section 0):

1. *pose-invariant signals* (joint speeds, turn rates of the shoulder and hip lines, joint
   heights along the body's own up axis, inter-joint distances; left + right summed, so a
   back view gives the same signals) and a masked normalised cross-correlation over every
   integer lag: candidate lags, cheap;
2. *the rigid-fit residual decides*: b's skeleton resampled onto a's times at a trial
   offset, a frame-consensus rigid fit, each frame under the better of both left/right
   labelings, the mean joint distance capped at ``RESIDUAL_CAP_M``; a coarse grid over
   ``max_offset_s`` plus the correlation's peaks, then finer steps, a least-squares parabola,
   and a last pass with the rigid pose held fixed;
3. on long overlaps (``DRIFT_MIN_SPAN_S``) the local offset in windows and a robust line
   through them: a linear drift (30 vs 29.97 fps is 1000 ppm, a frame every 33 s).

Over the take (``estimate_clocks``) every pair is estimated and the offsets and drifts come
from a weighted least-squares solution over the sensor graph, rooted at the sensors whose
offset is given (take.json ``time_offset_s`` or the user), else at the first sensor, whose
clock is the take's; pairs that disagree with it by more than a frame are dropped and named.
An estimate below half a frame (and without drift), or no better than the recorded clocks,
keeps the recorded clock, so hardware-synchronised takes are not resampled for nothing.
"""
from __future__ import annotations

import threading
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ..errors import TakeError
from ..rigid import N_SUMS, kabsch_from_sums, norm3, point_sums
from ..take import Clock

MIN_OVERLAP_FRAMES = 12          # the least overlap a lag may rest on
MIN_CORRELATION = 0.3            # a peak below this is no evidence of a lag
DRIFT_MIN_SPAN_S = 20.0          # a shorter overlap cannot tell a drift from noise
DRIFT_WINDOW_S = 8.0
KEEP_RECORDED_FRAMES = 0.5       # |offset| below this many frames (no drift): clock kept
REFINE_SPAN_FRAMES = 1.5         # the residual refinement searches +- this around step 2
RESIDUAL_CAP_M = 0.15            # a joint further off than this counts as this (robust loss)
MAX_REFINE_FRAMES = 400          # frames the residual refinement fits on (evenly spread)
# frames the fixed-pose step and the drift windows score (every k-th frame of longer takes:
# two minutes at 30 fps; a 10-minute take's drift line still rests on 150 windows)
MAX_POSED_FRAMES = 3600


# --------------------------------------------------------------------------- signals

SMOOTH_SIGMA_FRAMES = 1.5        # Kinect joints jitter by centimetres from frame to frame
SPEED_STEP = 6                   # speeds over +-6 frames: over +-1 or 2 the jitter dominates


def _smooth(P: np.ndarray, sigma: float = SMOOTH_SIGMA_FRAMES) -> np.ndarray:
    """NaN-aware Gaussian smoothing along axis 0 (normalised convolution, symmetric, so
    it shifts nothing in time)."""
    h = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-h, h + 1) / sigma) ** 2)
    ok = np.isfinite(P)
    X = np.where(ok, P, 0.0)
    num = np.zeros_like(X)
    den = np.zeros_like(X)
    n = P.shape[0]
    for i, w in enumerate(k):
        s = i - h
        a, b = max(0, -s), min(n, n - s)
        if a >= b:
            continue
        num[a:b] += w * X[a + s:b + s]
        den[a:b] += w * ok[a + s:b + s]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[~ok] = np.nan            # a missing joint stays missing
    return out


def _distance_pairs(js):
    """Joint pairs whose distance is a signal: (i, j, i', j') summed with the mirrored pair."""
    r = js.named
    out = []
    try:
        hl, hr, fl, fr = r("hand_l"), r("hand_r"), r("foot_l"), r("foot_r")
        head, root = r("head"), r("root")
        sl, sr = r("shoulder_l"), r("shoulder_r")
    except KeyError:
        return out
    out += [(hl, hr, hl, hr), (fl, fr, fl, fr), (hl, head, hr, head), (hl, root, hr, root),
            (fl, root, fr, root), (hl, fl, hr, fr), (hl, fr, hr, fl), (head, root, head, root),
            (head, fl, head, fr), (hl, sr, hr, sl)]
    return out


def invariant_signals(P: np.ndarray, ts_us: np.ndarray, js) -> np.ndarray:
    """(F, K) signals of one sensor's actor, invariant to the sensor's rigid pose and to a
    left/right label swap; NaN where the skeleton does not give them.

    P (F, J, 3) camera space (NaN: missing) at the camera's own times ts_us (F,)."""
    P = np.asarray(P, np.float64)
    F, J = P.shape[:2]
    ts = np.asarray(ts_us, np.float64) / 1e6
    if F < 3:
        return np.full((F, 0), np.nan)
    S = _smooth(P.reshape(F, -1)).reshape(F, J, 3)
    period = np.median(np.diff(ts)) if F > 1 else 1.0
    mirror = js.mirror
    chans = []

    def pairsum(x):
        """(F, J) per-joint values -> left + right summed, central joints alone."""
        return [x[:, j] if mirror[j] == j else x[:, j] + x[:, mirror[j]]
                for j in range(J) if mirror[j] >= j]

    h = SPEED_STEP
    r = js.named
    if F > 2 * h:
        dt = ts[2 * h:] - ts[:-2 * h]
        ok = dt <= (2 * h + 2.5) * period         # no speed across a long gap
        with np.errstate(invalid="ignore"):
            v = np.linalg.norm(S[2 * h:] - S[:-2 * h], axis=-1) / dt[:, None]
        sp = np.full((F, J), np.nan)
        sp[h:-h] = np.where(ok[:, None], v, np.nan)
        chans += pairsum(sp)
        # the turn rate of the shoulder and hip lines: a left/right swap flips the line,
        # which leaves the angle it turns through unchanged
        for l_, r_ in (("shoulder_l", "shoulder_r"), ("hip_l", "hip_r")):
            u = S[:, r(r_)] - S[:, r(l_)]
            with np.errstate(invalid="ignore", divide="ignore"):
                u = u / np.linalg.norm(u, axis=-1, keepdims=True)
                c = np.clip(np.sum(u[2 * h:] * u[:-2 * h], axis=-1), -1, 1)
            w = np.full(F, np.nan)
            w[h:-h] = np.where(ok, np.arccos(c) / dt, np.nan)
            chans.append(w)
    # every joint's height above the root along the body's own up axis (root to neck):
    # signed, so the frame-to-frame jitter averages out instead of adding up
    with np.errstate(invalid="ignore", divide="ignore"):
        up = S[:, r("neck")] - S[:, r("root")]
        up = up / np.linalg.norm(up, axis=-1, keepdims=True)
        hgt = np.sum((S - S[:, r("root")][:, None]) * up[:, None], axis=-1)
    chans += pairsum(hgt)
    for i, j, i2, j2 in _distance_pairs(js):
        d1 = np.linalg.norm(S[:, i] - S[:, j], axis=-1)
        d2 = np.linalg.norm(S[:, i2] - S[:, j2], axis=-1)
        chans.append(d1 + d2 if (i, j) != (i2, j2) else d1)
    X = np.stack(chans, axis=1)
    # robust standardisation per channel: glitches do not set the scale
    for k in range(X.shape[1]):
        x = X[:, k]
        f = np.isfinite(x)
        if f.sum() < 3:
            X[:, k] = np.nan
            continue
        med = np.median(x[f])
        mad = 1.4826 * np.median(np.abs(x[f] - med))
        if not mad > 1e-9:
            X[:, k] = np.nan        # a constant channel carries no timing
            continue
        X[:, k] = np.clip((x - med) / mad, -5, 5)
    return X


def _uniform(X: np.ndarray, ts_us: np.ndarray, fps: float):
    """Signals on a uniform grid from the first timestamp (nearest row within half a
    period, NaN elsewhere): (N, K), grid start (us)."""
    ts = np.asarray(ts_us, np.float64)
    period = 1e6 / fps
    n = int(np.floor((ts[-1] - ts[0]) / period + 0.5)) + 1
    grid = ts[0] + np.arange(n) * period
    j = np.clip(np.searchsorted(ts, grid), 1, len(ts) - 1) if len(ts) > 1 else np.zeros(n, int)
    lo = np.maximum(j - 1, 0)
    pick = np.where(np.abs(ts[lo] - grid) <= np.abs(ts[j] - grid), lo, j)
    out = X[pick].copy()
    out[np.abs(ts[pick] - grid) > period / 2] = np.nan
    return out, float(ts[0])


# ------------------------------------------------------------------- correlation

def _sensor_signals(P, ts, js, fps, cache):
    """(signals at the sensor's times, on the uniform grid, grid start) of one sensor."""
    key = ("signals", id(P), id(ts))
    if key not in cache:
        X = invariant_signals(P, ts, js)
        cache[key] = (X,) + _uniform(X, ts, fps)
    return cache[key]


def _spectra(X, nfft, cache):
    """rfft (channels along the last axis, so each transform is contiguous) of the mask,
    the zero-filled signals and their squares of X (N, K), for the masked correlation."""
    key = ("spectra", id(X), nfft)
    if key not in cache:
        m = np.isfinite(X)
        x0 = np.where(m, X, 0.0).T
        cache[key] = tuple(np.fft.rfft(v, nfft, axis=-1)
                           for v in (m.T.astype(float), x0, x0 * x0))
    return cache[key]


def lag_scores(Xa: np.ndarray, Xb: np.ndarray, min_overlap: int, cache=None, within=None):
    """Pooled masked normalised cross-correlation of two (N, K) signal sets for every
    integer lag L (a's sample i + L against b's sample i). Returns (lags, r, n).
    ``within`` (lo, hi): only lags lo <= L <= hi are scored (r NaN, n 0 elsewhere)."""
    Na, Nb = Xa.shape[0], Xb.shape[0]
    # (a shorter FFT would do for a bounded range of lags, but its rounding moves overlap
    # counts that sit on min_overlap, and with them the scan's grid: kept as it was)
    nfft = 1 << int(np.ceil(np.log2(max(Na + Nb - 1, 2))))
    cache = {} if cache is None else cache
    fma, fa, faa = _spectra(Xa, nfft, cache)
    fmb, fb, fbb = _spectra(Xb, nfft, cache)
    all_lags = np.arange(-(Nb - 1), Na)
    lags = all_lags
    if within is not None:
        lags = all_lags[(all_lags >= within[0]) & (all_lags <= within[1])]
    idx = lags % nfft

    def xc(u, v):
        """c[L] = sum_i u[i + L] v[i] at the lags (L mod nfft), (lags, K)."""
        return np.fft.irfft(u * np.conj(v), nfft, axis=-1)[:, idx].T

    n, Sa, Sb = xc(fma, fmb), xc(fa, fmb), xc(fma, fb)
    Saa, Sbb, Sab = xc(faa, fmb), xc(fma, fbb), xc(fa, fb)
    with np.errstate(invalid="ignore", divide="ignore"):
        nn = np.maximum(n, 1.0)
        cov = Sab - Sa * Sb / nn
        va = np.maximum(Saa - Sa * Sa / nn, 0.0)
        vb = np.maximum(Sbb - Sb * Sb / nn, 0.0)
        enough = n >= min_overlap
        cov = np.where(enough, cov, 0.0).sum(axis=1)
        va = np.where(enough, va, 0.0).sum(axis=1)
        vb = np.where(enough, vb, 0.0).sum(axis=1)
        r = cov / np.sqrt(va * vb)
    frames = np.round(n.max(axis=1)).astype(int) if n.ndim == 2 else np.round(n).astype(int)
    r = np.where((frames >= min_overlap) & np.isfinite(r), r, np.nan)
    if within is None:
        return lags, r, frames
    r_all, n_all = np.full(len(all_lags), np.nan), np.zeros(len(all_lags), int)
    r_all[lags - all_lags[0]], n_all[lags - all_lags[0]] = r, frames
    return all_lags, r_all, n_all


def _interp_rows(X, ts, t_query, max_gap):
    """Rows of X (N, ...) at times t_query, linear between bracketing rows no more than
    max_gap apart (NaN elsewhere or outside)."""
    ts = np.asarray(ts, np.float64)
    i1 = np.clip(np.searchsorted(ts, t_query, side="right"), 1, len(ts) - 1)
    i0 = i1 - 1
    g = ts[i1] - ts[i0]
    inside = (t_query >= ts[i0]) & (t_query <= ts[i1]) & (g <= max_gap)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(inside, (t_query - ts[i0]) / np.where(g > 0, g, 1.0), np.nan)
    shape = (-1,) + (1,) * (X.ndim - 1)
    w = w.reshape(shape)
    return (1 - w) * X[i0] + w * X[i1]


def continuous_scores(Xa, ta, Xb, tb, offsets_us, max_gap, min_overlap):
    """Pooled correlation of a's signals with b's resampled at ``ta - offset`` (b's time
    of a's sample if b's clock needs ``offset`` added), at each offset; (r, overlap)."""
    ta = np.asarray(ta, np.float64)
    fa = np.isfinite(Xa)
    r = np.full(len(offsets_us), np.nan)
    over = np.zeros(len(offsets_us), int)
    for i, o in enumerate(offsets_us):
        Yb = _interp_rows(Xb, tb, ta - o, max_gap)
        ok = fa & np.isfinite(Yb)
        n = ok.sum(axis=0)
        use = n >= min_overlap
        if not use.any():
            continue
        over[i] = int(n.max())
        nn = np.maximum(n, 1)
        x = np.where(ok, Xa, 0.0)
        y = np.where(ok, Yb, 0.0)
        x = np.where(ok, x - x.sum(0) / nn, 0.0)[:, use]
        y = np.where(ok, y - y.sum(0) / nn, 0.0)[:, use]
        cov, va, vb = float(np.sum(x * y)), float(np.sum(x * x)), float(np.sum(y * y))
        if va > 0 and vb > 0:
            r[i] = cov / np.sqrt(va * vb)
    return r, over


def _parabola_peak(x, y):
    """Vertex of the parabola through the best sample and its neighbours (x evenly spaced)."""
    i = int(np.nanargmax(y))
    if 0 < i < len(x) - 1 and np.isfinite(y[i - 1]) and np.isfinite(y[i + 1]):
        den = y[i - 1] - 2 * y[i] + y[i + 1]
        if den < 0:
            return x[i] + 0.5 * (y[i - 1] - y[i + 1]) / den * (x[1] - x[0])
    return x[i]


def _quad_min(x, y):
    """Minimum of the least-squares parabola through all finite samples (x evenly spaced
    around the best): steadier than three points when y is noisy. Falls back to the best
    sample when the fit is not convex or its vertex leaves the samples."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    f = np.isfinite(y)
    best = x[int(np.nanargmin(y))]
    if f.sum() < 4:
        return best
    a, b, _ = np.polyfit(x[f], y[f], 2)
    if not a > 0:
        return best
    v = -b / (2 * a)
    return v if x[f].min() <= v <= x[f].max() else best


# --------------------------------------------------------------------- one pair

@dataclass
class PairEstimate:
    """b's clock against a's: b's timestamps + offset_us (+ drift * (t - ref)) = a's clock."""
    a: int
    b: int
    offset_us: float = np.nan
    drift: float = 0.0
    ref_us: float = 0.0              # b's timestamp where offset_us holds
    correlation: float = np.nan
    z: float = 0.0                   # evidence of the coarse peak (Fisher z * sqrt(overlap))
    overlap: int = 0
    stages: dict = field(default_factory=dict)   # offset (us) after each stage
    mirrored: bool = False           # b fits a better with left/right swapped
    residual_m: float = np.nan       # robust residual at the final offset
    residual_recorded_m: float = np.nan   # ... at the recorded clocks
    ambiguity: float = np.inf        # loss of the best other basin / the best's (~1: ambiguous)
    second_us: float = np.nan        # that other basin's offset
    span_us: float = 0.0             # the overlap's length
    scan: object = field(default=None, repr=False)   # the residual as a function of offset

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.offset_us))


def _lag_range(g, period, max_offset_s):
    """(lo, hi) of the integer lags L whose offset g + L period is within the largest
    offset (with a lag to spare; None: no bound)."""
    if max_offset_s is None:
        return None
    m = max_offset_s * 1e6
    return int(np.floor((-m - g) / period)) - 1, int(np.ceil((m - g) / period)) + 1


def _correlation_offset(Xa, ta, Xb, tb, off, period, mo):
    """The continuous correlation's peak within a frame of ``off``."""
    d = np.linspace(-1.0, 1.0, 21) * period
    sc = continuous_scores(Xa, ta, Xb, tb, off + d, 1.6 * period, mo)[0]
    return off + (_parabola_peak(d, sc) if np.isfinite(sc).any() else 0.0)


def _min_overlap(na, nb):
    return int(min(max(MIN_OVERLAP_FRAMES, 0.25 * min(na, nb)), min(na, nb)))


def _peaks(z, k, sep):
    """Indices of the k highest local maxima of z, at least ``sep`` apart."""
    order = np.argsort(-z)
    out = []
    for i in order:
        if not np.isfinite(z[i]) or len(out) >= k:
            break
        if all(abs(int(i) - j) >= sep for j in out):
            out.append(int(i))
    return out


def estimate_pair(Pa, ta, Pb, tb, js, fps, a=0, b=1, refine=True, drift=True,
                  max_offset_s=None, near_us=None, near_s=1.0, cache=None) -> PairEstimate:
    """Offset (and drift) of b's clock against a's from the actor's skeletons.

    Pa (Fa, J, 3), ta (Fa,) us: sensor a; Pb, tb: sensor b (each at its own timestamps).
    ``refine`` False: the correlation stages only (cheap; used to choose the pairs).
    ``max_offset_s``: the largest |offset| considered (None: any with enough overlap).
    ``near_us``: only offsets within ``near_s`` of it are scanned (a pair whose offset the
    sensor graph already implies: the scan checks it, and costs a tenth).
    ``cache``: a dict shared by the pairs of one take (each sensor's signals and their
    spectra are computed once; keyed by the arrays' identity, so only for arrays that live
    as long as the dict)."""
    est = PairEstimate(a, b)
    ta = np.asarray(ta, np.float64)
    tb = np.asarray(tb, np.float64)
    if len(ta) < 3 or len(tb) < 3:
        return est
    period = 1e6 / fps
    cache = {} if cache is None else cache
    Xa, Ua, ga = _sensor_signals(Pa, ta, js, fps, cache)
    Xb, Ub, gb = _sensor_signals(Pb, tb, js, fps, cache)
    mo = _min_overlap(np.isfinite(Ua).any(1).sum(), np.isfinite(Ub).any(1).sum())
    lags, r, n = lag_scores(Ua, Ub, mo, cache, _lag_range(ga - gb, period, max_offset_s))
    # a sample of a at ga + (i + L) period is b's sample at gb + i period
    offs = ga - gb + lags * period
    if max_offset_s is not None:
        r = np.where(np.abs(offs) <= max_offset_s * 1e6, r, np.nan)
    if near_us is not None:
        r = np.where(np.abs(offs - near_us) <= near_s * 1e6, r, np.nan)
    with np.errstate(invalid="ignore"):
        z = np.arctanh(np.clip(r, -0.999, 0.999)) * np.sqrt(np.maximum(n - 3, 0))
    z = np.where(np.isfinite(z), z, -np.inf)
    if not np.isfinite(z).any():
        return est
    k = int(np.argmax(z))
    est.correlation, est.z, est.overlap = float(r[k]), float(z[k]), int(n[k])

    def off_corr():
        """2. sub-frame: the continuous correlation around the best lag (the answer
        without the residual stages, so computed only where it is the answer)."""
        est.stages["correlation"] = _correlation_offset(Xa, ta, Xb, tb, offs[k], period, mo)
        return est.stages["correlation"]

    if not refine:
        if est.correlation >= MIN_CORRELATION:
            est.offset_us, est.ref_us = off_corr(), float(tb[0])
        return est
    # 3. the rigid fit decides: the registration residual over candidate offsets (the
    # correlation's best peaks, and a coarse grid, since on slow or noisy takes the
    # invariant signals can be flat while the 3D residual still has one clear basin)
    fit = _ResidualScan(Pa, ta, Pb, tb, js, period)
    ok = np.isfinite(r)
    grid = offs[ok][::COARSE_STEP_FRAMES]
    cands = np.concatenate([grid, offs[_peaks(z, 5, 3)]])
    uniq, back = np.unique(cands, return_inverse=True)     # a peak may lie on the grid
    loss = fit.quick_screened(uniq, 2 * COARSE_STEP_FRAMES * period)[back]
    if not np.isfinite(loss).any():
        if est.correlation >= MIN_CORRELATION:
            est.offset_us, est.ref_us = off_corr(), float(tb[0])
        return est
    ib = int(np.nanargmin(loss))
    off = float(cands[ib])
    est.stages["coarse"] = off
    # a second basin nearly as good: the motion repeats (a steady walk on a circle, a
    # steady turn), and the offset is ambiguous
    far = np.abs(cands - off) > 2 * COARSE_STEP_FRAMES * period
    if far.any() and np.isfinite(loss[far]).any():
        est.ambiguity = float(np.nanmin(loss[far]) / max(loss[ib], 1e-9))
        est.second_us = float(cands[far][int(np.nanargmin(loss[far]))])
    fine = off + np.arange(-COARSE_STEP_FRAMES, COARSE_STEP_FRAMES + 1) * period
    lf = fit.loss_free_many(fine)
    off = float(fine[int(np.nanargmin(lf))])
    d = np.linspace(-REFINE_SPAN_FRAMES, REFINE_SPAN_FRAMES, 13) * period
    lf = fit.loss_many(off + d)
    if np.isfinite(lf).sum() >= 3:
        off = float(off + _quad_min(d, lf))
    est.stages["residual"] = off
    # the last step holds the rigid pose fixed (fitted at that offset): a refit per trial
    # offset absorbs part of a timing error into the pose and flattens the curve
    fit.pose = None
    fit.loss(off)
    lf = fit.window_losses(off + d, [fit.posed_rows])[0]
    if np.isfinite(lf).sum() >= 4:
        off = float(off + _quad_min(d, lf))
    est.stages["fixed_pose"] = off
    est.offset_us, est.ref_us = off, float(tb[0])
    est.mirrored = fit.mirrored
    # 4. drift on long overlaps: the local offset in windows under the take's rigid fit
    if drift:
        _estimate_drift(est, fit, ta, tb, period)
    _final_residuals(est, fit)
    est.span_us = float(max(0.0, min(ta[-1], tb[-1] + est.offset_us)
                            - max(ta[0], tb[0] + est.offset_us)))
    est.scan = fit
    return est


def _final_residuals(est, fit):
    """The pair's residual at its estimate, the better of both labelings (the chosen
    one's loss is one of the two), and at the recorded clocks (one batch without drift)."""
    if est.drift == 0.0:
        est.residual_m, est.residual_recorded_m = (float(v) for v in
                                                   fit.loss_free_many([est.offset_us, 0.0]))
    else:
        est.residual_m = fit.loss_free(est.offset_us, est.drift, est.ref_us)
        est.residual_recorded_m = fit.loss_free(0.0)


# each frame takes the better of both labelings under the one rig pose (a back view swaps
# left and right); False: one labeling for the whole take
PER_FRAME_LABELS = True
COARSE_STEP_FRAMES = 3           # the residual's coarse scan steps this many frames
QUICK_FRAMES = 60                # frames the coarse scan fits on (evenly spread) ...
QUICK_HYPOTHESES = 12            # ... and the frame proposals its consensus tries
# the coarse scan screens every candidate on half its frames, then scores on all of them
# the best few and the best few of another basin (those decide the offset's basin and its
# ambiguity): measured the same offsets and bench_clocks figures as scoring all in full
SCREEN_FRAMES = 30
SCREEN_KEEP = 3


class _ResidualScan:
    """The registration residual of b against a as a function of b's clock offset: b's
    skeleton resampled onto a's times, a consensus rigid fit, the capped mean distance.
    The label hypothesis (as reported, or left/right swapped) is chosen by the fit.

    Every trial offset costs the same as one ``rigid_loss`` on b resampled onto a's times,
    but only the rows the fit uses are resampled (which rows have both skeletons follows
    from the bracketing frames' presence), and the offsets of one step are fitted together
    (``_batch_losses``)."""

    def __init__(self, Pa, ta, Pb, tb, js, period):
        self.Pa, self.ta, self.Pb, self.tb = Pa, ta, Pb, tb
        self.gap = 1.6 * period
        self.mirror = np.asarray(js.mirror)
        self.mirrored = False
        self._pose = None
        self._frames = {}                  # offset -> per-frame loss under the fixed pose
        self._free = {}                    # (offset, drift, drift ref) -> loss_free
        self.fin_a = np.isfinite(Pa).all(-1)
        self.fin_b = np.isfinite(Pb).all(-1)
        self.na = int((self.fin_a.sum(1) >= 6).sum())
        self.nb = int((self.fin_b.sum(1) >= 6).sum())
        self.swap = self.mirror if PER_FRAME_LABELS else None
        # which joints each frame has, as bits: the rows a trial offset can use are counted
        # on these (a long take's offsets would otherwise each cost a pass over every joint)
        self.bits_a = _joint_bits(self.fin_a)
        self.bits_b = (_joint_bits(self.fin_b), _joint_bits(self.fin_b[:, self.mirror]))

    @property
    def pose(self):
        return self._pose

    @pose.setter
    def pose(self, value):
        self._pose = value
        self._frames = {}

    def _items(self, offs, drift, ref, labelings, frames) -> "_Packed":
        """The rigid_loss inputs (see ``_batch_losses``) of each offset and each labeling
        (offset-major), packed (``_Packed``); the offsets' resampling done together."""
        offs = np.asarray(offs, np.float64)
        step = max(1, BATCH_ELEMENTS // max(len(self.ta), 1))    # a long take: in chunks
        if offs.size > step:
            return _Packed.join([self._items(offs[s:s + step], drift, ref, labelings, frames)
                                 for s in range(0, offs.size, step)])
        J = self.Pb.shape[1]
        if offs.size == 0:
            return _Packed.empty(0, J)
        ts = self.tb
        tq = (self.ta[None] - offs[:, None] + drift * ref) / (1.0 + drift)      # as _b_on_a
        i1 = np.clip(np.searchsorted(ts, tq.ravel(), side="right"), 1, len(ts) - 1)
        i1 = i1.reshape(tq.shape)
        i0 = i1 - 1
        inside = (tq >= ts[i0]) & (tq <= ts[i1]) & (ts[i1] - ts[i0] <= self.gap)
        count = {m: _popcount(np.where(inside, self.bits_b[int(m)][i0]
                                       & self.bits_b[int(m)][i1] & self.bits_a,
                                       0).ravel()).reshape(tq.shape)
                 for m in set(labelings)}
        # the rows each fit uses (as _fit_rows: >= 6 joints in both, at most ``frames``
        # evenly spread; fewer than 3: no fit) and the shorter stream's unpartnered share
        expect = min(self.na, self.nb)
        spread = {m: _spread_pick(count[m] >= 6, frames) for m in count}
        # the items offset-major: item k * L + l is offset k under labeling l
        L = len(labelings)
        rows = np.stack([spread[m][0] for m in labelings], axis=1).reshape(len(offs) * L, -1)
        n = np.stack([spread[m][1] for m in labelings], axis=1).reshape(-1)
        mir = np.tile(np.array([bool(m) for m in labelings]), len(offs))
        live = np.flatnonzero(n >= 3)
        if not live.size:
            return _Packed.empty(len(n), J)
        lens = np.minimum(n[live], frames)
        # every live item's rows (its first ``lens`` entries of ``rows``), item after item
        sel = np.arange(rows.shape[1])[None] < lens[:, None]
        rr = rows[live][sel]
        kk = np.repeat(live // L, lens)
        F = self.Pb.shape[0]
        Q = _interp_rows(self.Pb.reshape(F, -1), ts, tq[kk, rr], self.gap).reshape(-1, J, 3)
        fq = inside[kk, rr, None] & self.fin_b[i0[kk, rr]] & self.fin_b[i1[kk, rr]]
        # the swapped labeling's items: b's joints permuted (a's as they are)
        m_rows = np.repeat(mir[live], lens)
        if m_rows.any():
            Q[m_rows] = Q[m_rows][:, self.mirror]
            fq[m_rows] = fq[m_rows][:, self.mirror]
        missing = np.maximum(expect - n[live], 0) / max(expect, 1)
        return _Packed(len(n), live, lens, Q, self.Pa[rr], fq, self.fin_a[rr], missing)

    def quick_many(self, offs, frames=None):
        frames = QUICK_FRAMES if frames is None else frames
        items = self._items(offs, 0.0, 0.0, (False, True), frames)
        loss, _ = _batch_losses(items, QUICK_HYPOTHESES, self.swap, poses=False)
        loss = loss.reshape(-1, 2)
        return np.nanmin(np.concatenate([loss, np.full((len(loss), 1), np.inf)], 1), axis=1)

    def quick(self, off):
        return float(self.quick_many([off])[0])

    def quick_screened(self, offs, far_us):
        """``quick_many`` where it matters: every offset screened on SCREEN_FRAMES frames,
        the SCREEN_KEEP best, and the SCREEN_KEEP best more than ``far_us`` from the best,
        scored in full; the others +inf (they would neither be the best nor the best other
        basin)."""
        offs = np.asarray(offs, float)
        if len(offs) <= 4 * SCREEN_KEEP or SCREEN_FRAMES >= QUICK_FRAMES:
            return self.quick_many(offs)
        sc = self.quick_many(offs, SCREEN_FRAMES)
        order = np.argsort(sc, kind="stable")
        order = order[np.isfinite(sc[order])]
        out = np.full(len(offs), np.inf)
        if not order.size:
            return sc
        far = order[np.abs(offs[order] - offs[order[0]]) > far_us]
        keep = np.unique(np.concatenate([order[:SCREEN_KEEP], far[:SCREEN_KEEP]]))
        out[keep] = self.quick_many(offs[keep])
        return out

    def loss_free_many(self, offs, drift=0.0, ref=0.0):
        """Best of both label hypotheses, each refitted (remembered: the take's clocks
        ask again at the pair's own and at the recorded offsets)."""
        keys = [(float(o), float(drift), float(drift * ref)) for o in offs]
        todo = [i for i, k in enumerate(keys) if k not in self._free]
        items = self._items([offs[i] for i in todo], drift, ref, (False, True),
                            MAX_REFINE_FRAMES)
        loss, _ = _batch_losses(items, CONSENSUS_HYPOTHESES, self.swap, poses=False)
        v = np.nanmin(np.concatenate([loss.reshape(-1, 2), np.full((len(todo), 1), np.inf)],
                                     1), axis=1)
        for i, x in zip(todo, v):
            self._free[keys[i]] = x if np.isfinite(x) else np.nan
        return np.array([self._free[k] for k in keys], float)

    def loss_free(self, off, drift=0.0, ref=0.0):
        return float(self.loss_free_many([off], drift, ref)[0])

    def loss(self, off, drift=0.0, ref=0.0):
        """Full fit under the better hypothesis (fixed at the first call)."""
        if self.pose is None:
            items = self._items([off], drift, ref, (False, True), MAX_REFINE_FRAMES)
            (l1, l2), (p1, p2) = _batch_losses(items, CONSENSUS_HYPOTHESES, self.swap)
            self.mirrored = bool(np.isfinite(l2) and not l1 <= l2)
            self.pose = p2 if self.mirrored else p1
            return float(l2 if self.mirrored else l1)
        return float(self.loss_many([off], drift, ref)[0])

    def loss_many(self, offs, drift=0.0, ref=0.0):
        """``loss`` at each offset in turn (the first call fixes the hypothesis)."""
        offs = list(offs)
        out = []
        if self.pose is None and offs:
            out.append(self.loss(offs.pop(0), drift, ref))
        items = self._items(offs, drift, ref, (self.mirrored,), MAX_REFINE_FRAMES)
        loss, _ = _batch_losses(items, CONSENSUS_HYPOTHESES, self.swap, poses=False)
        return np.array(out + list(loss), float)

    @property
    def posed_rows(self):
        """a's rows the fixed-pose scores use: every k-th, at most MAX_POSED_FRAMES."""
        return np.arange(0, len(self.ta), -(-len(self.ta) // MAX_POSED_FRAMES))

    def _frame_losses(self, off):
        """Per frame of a (loss, joints) of b at this offset under the fixed pose (NaN, 0
        on the rows ``posed_rows`` leaves out)."""
        key = float(off)
        if key not in self._frames:
            R, t = self.pose
            rows = self.posed_rows
            Q = _b_on_a(self.Pb, self.tb, self.ta[rows], off, 0.0, 0.0, self.gap)
            if self.mirrored:
                Q = Q[:, self.mirror]
            m, n = np.full(len(self.ta), np.nan), np.zeros(len(self.ta), int)
            m[rows], n[rows] = _frame_loss(self.Pa[rows], Q, R, t, self.swap)
            self._frames[key] = m, n
        return self._frames[key]

    def window_losses(self, offs, sels):
        """Residual over each set of a's rows in ``sels`` (rows of ``posed_rows``) under the
        take's rigid pose (no refit), at each offset: (len(sels), len(offs))."""
        out = np.full((len(sels), len(offs)), np.nan)
        if self.pose is None:
            return out
        # capped: glitches weigh a bounded amount (a truncated square was measured noisier);
        # each frame's loss depends on that frame alone, so the windows share one pass
        mn, nn = [], []
        for o in offs:
            m, n = self._frame_losses(o)
            f = np.isfinite(m) & (n > 0)
            mn.append(np.where(f, m * n, 0.0))
            nn.append(np.where(f, n, 0))
        mn, nn = np.array(mn), np.array(nn)
        for i, sel in enumerate(sels):
            num, den = mn[:, sel].sum(1), nn[:, sel].sum(1)
            with np.errstate(invalid="ignore", divide="ignore"):
                out[i] = np.where(den >= 20, num / den, np.nan)
        return out

    def window_loss(self, off, sel):
        """``window_losses`` of one offset and one set of rows."""
        return float(self.window_losses([off], [sel])[0, 0])


def _estimate_drift(est, fit, ta, tb, period):
    off = est.offset_us
    lo, hi = max(ta[0], tb[0] + off), min(ta[-1], tb[-1] + off)
    if hi - lo < DRIFT_MIN_SPAN_S * 1e6 or fit.pose is None:
        return
    win = DRIFT_WINDOW_S * 1e6
    centres = np.arange(lo + win / 2, hi - win / 2 + 1, win / 2)
    d = np.linspace(-2.0, 2.0, 17) * period
    pts = []
    sels = [np.intersect1d(np.flatnonzero((ta >= c - win / 2) & (ta < c + win / 2)),
                           fit.posed_rows, assume_unique=True) for c in centres]
    use = [i for i, sel in enumerate(sels) if sel.size >= 30]
    losses = fit.window_losses(off + d, [sels[i] for i in use])
    for w, lw in zip(use, losses):
        c = centres[w]
        if np.isfinite(lw).sum() < 5:
            continue
        i = int(np.nanargmin(lw))
        if not 0 < i < len(d) - 1:
            continue                 # no interior minimum: the window says nothing
        pts.append((c, off + _quad_min(d, lw)))
    if len(pts) < 4:
        return
    c, o = (np.array(v) for v in zip(*pts))
    x = (c - c.mean()) / 1e6
    keep = np.ones(len(c), bool)
    for _ in range(3):
        A = np.stack([np.ones(keep.sum()), x[keep]], axis=1)
        coef, *_ = np.linalg.lstsq(A, o[keep], rcond=None)
        res = o - (coef[0] + coef[1] * x)
        new = np.abs(res) <= max(0.5 * period, 3 * 1.4826 * np.median(np.abs(res[keep])))
        if new.sum() < 4 or np.array_equal(new, keep):
            break
        keep = new
    slope = coef[1] / 1e6                      # us of offset per us of take time
    n = int(keep.sum())
    sig = np.sqrt(np.sum(res[keep] ** 2) / max(n - 2, 1))
    se = sig / max(np.sqrt(np.sum((x[keep] - x[keep].mean()) ** 2)), 1e-9) / 1e6
    span = hi - lo
    est.stages["drift_windows"] = n
    # a drift is kept only where it moves the offset by a quarter frame over the overlap and
    # lies several standard errors from zero
    if abs(slope) * span >= 0.25 * period and abs(slope) > 3 * se:
        est.drift = float(slope)
        # offset at b's first timestamp: off(t) = coef0 + slope (t - mean c), t = tb0 + off
        est.offset_us = float(coef[0] + slope * (tb[0] + est.offset_us - c.mean()))
        est.ref_us = float(tb[0])
        # the offset once more, now with the drift
        dd = np.linspace(-1.0, 1.0, 9) * period
        lf = fit.loss_many(est.offset_us + dd, est.drift, est.ref_us)
        if np.isfinite(lf).sum() >= 3:
            est.offset_us = float(est.offset_us + _quad_min(dd, lf))
        est.stages["drift"] = est.offset_us


def _b_on_a(Pb, tb, ta, offset_us, drift, ref_us, max_gap):
    """b's skeleton resampled at a's times: b's timestamp of take time t solves
    t = tb + off + drift (tb - ref)."""
    tq = (np.asarray(ta, np.float64) - offset_us + drift * ref_us) / (1.0 + drift)
    F, J = Pb.shape[:2]
    return _interp_rows(Pb.reshape(F, -1), tb, tq, max_gap).reshape(len(ta), J, 3)


CONSENSUS_HYPOTHESES = 40
CONSENSUS_INLIER_M = 0.1
BATCH_ELEMENTS = 1_500_000       # joint-proposal pairs scored at once (bounds the memory)
NEAR_BLOCK = 1 << 16             # squared distances per block in _near_counts
CONSENSUS_CHUNK = 48             # fits per _consensus_batch call (see _batch_losses)


def _sorted_median(x, valid):
    """Median along axis 1 of x (B, N) over the entries ``valid``, as np.median of each
    row's valid entries (mean of the two middle values); NaN for a row without any."""
    k = valid.sum(1)
    s = np.sort(np.where(valid, x, np.inf), axis=1)
    hi = np.clip(k // 2, 0, x.shape[1] - 1)
    lo = np.clip((k - 1) // 2, 0, x.shape[1] - 1)
    r = np.arange(x.shape[0])
    with np.errstate(invalid="ignore"):
        med = (s[r, lo] + s[r, hi]) / 2.0
    return np.where(k > 0, med, np.nan)


def _near_counts(coef, Gx, tt, F: int, J: int, inlier_m: float) -> np.ndarray:
    """(B, H, F) per fit, proposal and frame the joints within ``inlier_m`` of their
    partner under the proposal: squared distances coef (B, H, 23) @ Gx (B, 23, F * J) + tt
    (B, H, 1) (see _consensus_batch)."""
    B, H = coef.shape[:2]
    close = np.zeros((B, H, F))
    # in blocks of frames (a few hundred points: numpy's stacked products of larger blocks
    # measured over ten times slower, and at this size OpenBLAS keeps them on one thread,
    # measured: no BLAS thread spins beside the image pass, see prefetch.py) and of fits
    # (bounded memory)
    fstep = max(1, 512 // J)
    # (NEAR_BLOCK: a block's squared distances stay in the core's cache for the sum and
    # the test that follow the product; each fit's product is its own, so any blocking
    # gives the same counts)
    step = max(1, NEAR_BLOCK // max(H * fstep * J, 1))
    for s in range(0, B, step):
        e = slice(s, s + step)
        for f0 in range(0, F, fstep):
            c = slice(f0 * J, min(F, f0 + fstep) * J)
            d2 = np.matmul(coef[e], Gx[e, :, c])
            d2 += tt[e]
            near = (d2 < inlier_m ** 2).view(np.uint8).reshape(d2.shape[0], H, -1, J)
            # the joints of each frame counted in uint8 (J < 256; exact): einsum's sum over
            # the last axis, measured faster than adding J slices (and a reduce, which runs
            # one short loop per frame and proposal, is slower than either)
            close[e, :, f0:f0 + fstep] = np.einsum("bhfj->bhf", near)
    return close


class _Scratch(threading.local):
    """The calling thread's buffer for the consensus fits' point sums (see ``_kept``)."""
    depth = 0
    buf = None


_scratch = _Scratch()


@contextmanager
def _kept():
    """While inside, ``_scratch_empty`` hands out one buffer kept by the thread, dropped
    when the outermost ``with`` ends. The point sums of a batch of fits are the stage's one
    array of megabytes; a new one per batch was new memory each time (the allocator gives
    the freed one back to the system), about 30,000 page faults and a tenth of the clock
    stage's CPU on a 150-frame take, as kernel time, beside the decoding threads."""
    _scratch.depth += 1
    try:
        yield
    finally:
        _scratch.depth -= 1
        if _scratch.depth == 0:
            _scratch.buf = None


def _scratch_empty(shape) -> np.ndarray:
    """np.empty(shape) (float64), a view of the kept buffer inside ``_kept``: the caller
    writes every element before reading it and drops the view before the next call."""
    n = int(np.prod(shape))
    if _scratch.depth == 0:
        return np.empty(shape)
    if _scratch.buf is None or _scratch.buf.size < n:
        _scratch.buf = None                 # the old one freed before the larger one
        _scratch.buf = np.empty(n)
    return _scratch.buf[:n].reshape(shape)


def _consensus_batch(Q, P, FQ, FP, hypotheses, swap, inlier_m=CONSENSUS_INLIER_M):
    """The robust residual of many fits at once (each as ``rigid_loss`` alone; the batch
    only shares the numpy calls). Q, P (B, F, J, 3): b's joints (on a's rows, labelled as
    fitted) and a's, zero where missing; FQ, FP (B, F, J) present (padding rows: none).
    Per fit: each of up to ``hypotheses`` frames proposes its own rigid fit, the one most
    frames agree with (median joint within inlier_m) wins, a fit on those frames, trimmed
    once; then the mean capped joint distance (per frame the better labeling when ``swap``
    is given). Returns (loss (B,) NaN where degenerate, R (B,3,3), t (B,3)).

    The fits come from sums of point products (``rigid.point_sums``): per frame once, so a
    proposal or the consensus fit is a sum over frames, and the distances of all points
    under all proposals are one matrix product."""
    M = FQ & FP                                         # both present
    B, F, J = M.shape
    N = F * J
    counts = M.sum(2)                                   # (B, F) joints per frame
    Mn = M.reshape(B, N)
    Qz = np.where(Mn[..., None], Q.reshape(B, N, 3), 0.0)
    Pz = np.where(Mn[..., None], P.reshape(B, N, 3), 0.0)
    # the sums' products, and one more row: a point missing in either skeleton is put
    # far away in the proposals' distances below
    Gx = _scratch_empty((B, N_SUMS + 1, N))
    G = point_sums(Qz, Pz, out=Gx[:, :N_SUMS])          # (B, 22, N), 0 where not M
    Gx[:, N_SUMS] = np.where(Mn, 0.0, 1e6)
    Gf = G.reshape(B, N_SUMS, F, J).sum(-1)             # per frame
    # the proposal frames: up to ``hypotheses`` of the frames with >= 6 joints, evenly
    # spread (padded with -1)
    H = hypotheses
    cand, _ = _spread_pick(counts >= 6, H)
    hv = cand >= 0
    ci = np.where(hv, cand, 0)
    bi = np.arange(B)[:, None]
    Sh = np.swapaxes(Gf, 1, 2)[bi, ci]                  # (B, H, 22)
    # (a degenerate proposal only scores badly: no degeneracy test for them)
    Rh, th, _ = kabsch_from_sums(Sh.reshape(B * H, N_SUMS),
                                 np.where(hv, counts[bi, ci], 0).reshape(-1).astype(float),
                                 check=False)
    Rh, th = Rh.reshape(B, H, 3, 3), th.reshape(B, H, 3)
    # |R q + t - p|^2 = |q|^2 + |p|^2 + |t|^2 - 2 p.Rq + 2 t.Rq - 2 t.p, linear in the sums
    coef = np.zeros((B, H, N_SUMS))
    coef[..., :9] = -2.0 * np.swapaxes(Rh, -1, -2).reshape(B, H, 9)
    coef[..., 9:12] = 2.0 * np.matmul(np.swapaxes(Rh, -1, -2), th[..., None])[..., 0]
    coef[..., 12:15] = -2.0 * th
    coef[..., 15:18] = 1.0
    coef[..., 21] = 1.0
    tt = np.einsum("bhi,bhi->bh", th, th)[..., None]
    coef = np.concatenate([coef, np.ones((B, H, 1))], axis=2)
    close = _near_counts(coef, Gx, tt, F, J, inlier_m)
    agree = (close > counts[:, None] / 2.0) & hv[..., None]
    keep = agree[np.arange(B), np.argmax(agree.sum(2), axis=1)]          # (B, F) frames
    # fewer than 3 points agreeing, or no proposal frame: one fit on every point (and,
    # without proposals, untrimmed)
    consensus = hv.any(1)
    redo = ((keep * counts).sum(1) < 3) | ~consensus
    keep[redo] = True
    n1 = (keep * counts).sum(1).astype(float)
    R, t, ok = kabsch_from_sums(np.einsum("bkf,bf->bk", Gf, keep.astype(float)), n1)
    K1 = (keep[..., None] & M).reshape(B, N)
    d = norm3(np.matmul(Qz, np.swapaxes(R, 1, 2)) + t[:, None] - Pz)
    med = _sorted_median(d, K1)
    mad = _sorted_median(np.abs(d - med[:, None]), K1)
    with np.errstate(invalid="ignore"):
        trim = K1 & (d <= (med + 3 * 1.4826 * mad + 1e-4)[:, None])
    n2 = trim.sum(1)
    retry = ok & consensus & (n2 >= 3)
    if retry.any():
        # an elementwise sum, not a matrix-vector product: OpenBLAS runs a product this
        # size on all its threads, and their spinning takes the decoding threads' cores
        # (the clock stage overlaps the image pass, see prefetch.py)
        S2 = np.einsum("bkn,bn->bk", G, trim.astype(float))[retry]
        R2, t2, ok2 = kabsch_from_sums(S2, n2[retry].astype(float))
        idx = np.flatnonzero(retry)[ok2]
        R[idx], t[idx] = R2[ok2], t2[ok2]
    X = (np.matmul(Q.reshape(B, N, 3), np.swapaxes(R, 1, 2)) + t[:, None]).reshape(Q.shape)
    dd = np.where(M, np.minimum(norm3(X - P), RESIDUAL_CAP_M), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        if swap is None:
            loss = dd.sum((1, 2)) / M.sum((1, 2))
        else:
            # per frame the better labeling under the one pose (_frame_loss), by masks
            n = counts
            m = dd.sum(2) / n
            M2 = FQ[..., swap] & FP
            d2 = np.minimum(norm3(X[..., swap, :] - P), RESIDUAL_CAP_M)
            m = np.fmin(m, np.where(M2, d2, 0.0).sum(2) / M2.sum(2))
            f = np.isfinite(m) & (n > 0)
            loss = np.where(f, m * n, 0.0).sum(1) / np.maximum(np.where(f, n, 0).sum(1), 1)
    return np.where(ok, loss, np.nan), R, t


def _frame_loss_batch(Pa, X, swap=None):
    """_frame_loss of already posed joints X (..., F, J, 3) against Pa: (loss, joints)
    per frame."""
    d = np.minimum(norm3(X - Pa), RESIDUAL_CAP_M)
    ok = np.isfinite(d)
    n = ok.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(ok, d, 0.0).sum(-1) / n
    if swap is not None:
        d2 = np.minimum(norm3(X[..., swap, :] - Pa), RESIDUAL_CAP_M)
        ok2 = np.isfinite(d2)
        with np.errstate(invalid="ignore", divide="ignore"):
            m2 = np.where(ok2, d2, 0.0).sum(-1) / ok2.sum(-1)
        m = np.fmin(m, m2)
    return m, n


def _frame_loss(Pa, Q, R, t, swap=None):
    """Per frame the mean capped joint distance of Q (posed by R, t) to Pa, the better of
    the two labelings when ``swap`` is given (a back view swaps left and right under the
    same rig pose). Returns (loss (F,), joints (F,)) with NaN/0 for frames without data."""
    return _frame_loss_batch(Pa, Q @ R.T + t, swap)


def _spread_pick(valid, m):
    """Per row of valid (B, F) bool the indices of its True entries, at most m of them
    evenly spread (as flatnonzero(row)[linspace(0, k - 1, m).astype(int)] for k > m);
    (B, m) padded with -1, and the count k (B,)."""
    B, F = valid.shape
    k = valid.sum(1)
    order = np.argsort(~valid, axis=1, kind="stable")       # each row's True entries first
    i = np.arange(m)
    with np.errstate(invalid="ignore", divide="ignore"):
        step = (k - 1.0) / (m - 1) if m > 1 else np.zeros(B)
    pos = (i[None] * step[:, None]) if m > 1 else np.zeros((B, 1))
    if m > 1:
        pos[:, -1] = k - 1                                    # linspace's exact endpoint
    pos = np.where((k > m)[:, None], pos.astype(int), i[None])
    out = np.take_along_axis(order, np.clip(pos, 0, F - 1), axis=1)
    return np.where(i[None] < np.minimum(k, m)[:, None], out, -1), k


def _joint_bits(fin):
    """(F, J) bool -> (F,) uint64, bit j set where joint j is there (J <= 64)."""
    J = fin.shape[1]
    if J > 64:
        raise ValueError("more than 64 joints")
    return (fin.astype(np.uint64) << np.arange(J, dtype=np.uint64)).sum(1, dtype=np.uint64)


def _popcount(x):
    """Set bits of each uint64 (the bit-parallel count; uint64 products wrap)."""
    x = np.asarray(x, np.uint64)
    u = np.uint64
    x = x - ((x >> u(1)) & u(0x5555555555555555))
    x = (x & u(0x3333333333333333)) + ((x >> u(2)) & u(0x3333333333333333))
    x = (x + (x >> u(4))) & u(0x0F0F0F0F0F0F0F0F)
    return ((x * u(0x0101010101010101)) >> u(56)).astype(np.int64)


def _fit_rows(joint_count, n_a, expected_b, min_joints, frames):
    """The rows a rigid fit uses (>= min_joints joints in both skeletons, given per row,
    at most ``frames`` evenly spread) and the share of the shorter stream's frames left
    without a partner; None for fewer than 3 rows."""
    rows = np.flatnonzero(joint_count >= min_joints)
    if rows.size < 3:
        return None
    # the shorter stream's frames that find no partner at this offset count as misfits
    # (the cap): a small overlap cannot win by having little to explain
    expect = min(n_a, int(expected_b)) if expected_b is not None else rows.size
    missing = max(expect - rows.size, 0) / max(expect, 1)
    if rows.size > frames:
        rows = rows[np.linspace(0, rows.size - 1, frames).astype(int)]
    return rows, missing


class _Packed:
    """The inputs of many rigid_loss fits (``_batch_losses``), packed: of ``n`` items the
    ``live`` ones (indices, the others have too little overlap), each with ``lens`` rows,
    their rows one item after another in Q (b's joints as fitted), P (a's), FQ, FP (present)
    and each live item's share of the shorter stream left unpartnered (``missing``)."""

    def __init__(self, n, live, lens, Q, P, FQ, FP, missing):
        self.n, self.live, self.lens = int(n), np.asarray(live, np.int64), np.asarray(lens)
        self.Q, self.P, self.FQ, self.FP, self.missing = Q, P, FQ, FP, np.asarray(missing)

    @classmethod
    def empty(cls, n, J):
        return cls(n, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, J, 3)),
                   np.zeros((0, J, 3)), np.zeros((0, J), bool), np.zeros((0, J), bool),
                   np.zeros(0))

    @classmethod
    def of_items(cls, items):
        """From a list of items (None, or (q, p, fq, fp, missing))."""
        live = [i for i, it in enumerate(items) if it is not None]
        if not live:
            return cls.empty(len(items), 0)
        its = [items[i] for i in live]
        return cls(len(items), live, [len(it[0]) for it in its],
                   *(np.concatenate([it[k] for it in its]) for k in range(4)),
                   [it[4] for it in its])

    @classmethod
    def join(cls, packs):
        """One pack of the packs' items in turn."""
        at = np.cumsum([0] + [p.n for p in packs])
        return cls(at[-1], np.concatenate([p.live + a for p, a in zip(packs, at)]),
                   np.concatenate([p.lens for p in packs]).astype(np.int64),
                   *(np.concatenate([getattr(p, k) for p in packs])
                     for k in ("Q", "P", "FQ", "FP")),
                   np.concatenate([p.missing for p in packs]))


def _batch_losses(items, hypotheses, swap, poses=True):
    """rigid_loss of each item (a ``_Packed``, or a list of None or (b's rows (n, J, 3),
    a's rows, b's joints present (n, J), a's joints present, missing share)), fitted
    together: (loss (n,), [(R, t) or None] per item, or None without ``poses``)."""
    pk = items if isinstance(items, _Packed) else _Packed.of_items(items)
    out = np.full(pk.n, np.nan)
    pose = [None] * pk.n if poses else None
    B = len(pk.live)
    if not B:
        return out, pose
    # each item's rows padded to the longest item's: row r of item k at k * F + r
    F = int(pk.lens.max())
    J = pk.Q.shape[1]
    start = np.cumsum(pk.lens) - pk.lens
    dst = np.arange(pk.lens.sum()) + np.repeat(np.arange(B) * F - start, pk.lens)
    Q = np.zeros((B * F, J, 3))
    P = np.zeros((B * F, J, 3))
    FQ = np.zeros((B * F, J), bool)
    FP = np.zeros((B * F, J), bool)
    Q[dst], P[dst], FQ[dst], FP[dst] = pk.Q, pk.P, pk.FQ, pk.FP
    Q, P = Q.reshape(B, F, J, 3), P.reshape(B, F, J, 3)
    FQ, FP = FQ.reshape(B, F, J), FP.reshape(B, F, J)
    # missing joints as zeros, told apart by the masks (NaN arithmetic is slow)
    Q[~FQ] = 0.0
    P[~FP] = 0.0
    # a large batch in parts of about CONSENSUS_CHUNK fits (its temporaries then stay in
    # the core's cache: measured ~8% faster on the coarse scan); every fit is computed on
    # its own, on the same padded rows, so the parts give the numbers of one batch
    parts = -(-B // CONSENSUS_CHUNK)
    cut = np.linspace(0, B, parts + 1).astype(int)
    res = [_consensus_batch(Q[a:b], P[a:b], FQ[a:b], FP[a:b], hypotheses, swap)
           for a, b in zip(cut[:-1], cut[1:])]
    loss, R, t = (np.concatenate(v) for v in zip(*res)) if parts > 1 else res[0]
    fin = np.isfinite(loss)
    miss = pk.missing
    out[pk.live[fin]] = (loss * (1 - miss) + RESIDUAL_CAP_M * miss)[fin]
    if poses:
        for k in np.flatnonzero(fin):
            pose[pk.live[k]] = (R[k], t[k])
    return out, pose


def rigid_loss(Pa, Pb_on_a, mirror=None, min_joints=6, frames=MAX_REFINE_FRAMES,
               expected_b=None, swap=None, hypotheses=CONSENSUS_HYPOTHESES):
    """Robust registration residual (m) of b's skeleton (already on a's times) against a's:
    consensus rigid fit, then the mean of per-joint distances capped at RESIDUAL_CAP_M.
    ``mirror``: joint permutation applied to b (left/right swapped). NaN: too little data.
    ``expected_b``: b's frames with a skeleton (the overlap is judged against the shorter
    stream). Returns (loss, (R, t) or None)."""
    Q = Pb_on_a if mirror is None else Pb_on_a[:, mirror]
    fin_a = np.isfinite(Pa).all(-1)
    both = fin_a & np.isfinite(Q).all(-1)
    sel = _fit_rows(both.sum(1), int((fin_a.sum(1) >= min_joints).sum()), expected_b,
                    min_joints, frames)
    if sel is None:
        return np.nan, None
    rows, missing = sel
    item = (Q[rows], Pa[rows], np.isfinite(Q[rows]).all(-1), fin_a[rows], missing)
    loss, poses = _batch_losses([item], hypotheses, swap)
    return float(loss[0]), poses[0]


# ------------------------------------------------------------------ the whole take

@dataclass
class ClockResult:
    clocks: list                      # Clock per camera
    pairs: dict                       # (a, b), a < b -> PairEstimate of b against a
    parent: list                      # camera the clock was placed from (-1: root/none)
    warnings: list = field(default_factory=list)

    def report(self, names) -> dict:
        out = {}
        for c, name in enumerate(names):
            k = self.clocks[c]
            d = k.as_dict()
            p = self.parent[c]
            if p >= 0:
                e = self.pairs.get((p, c)) or self.pairs.get((c, p))
                d["against"] = names[p]
                if e is not None:
                    d["correlation"] = _r(e.correlation)
                    d["cost_mm"] = _r(e.residual_m * 1000)
                    d["cost_recorded_mm"] = _r(e.residual_recorded_m * 1000)
            out[name] = d
        return out


def _r(x):
    x = float(x)
    return round(x, 3) if np.isfinite(x) else None


def _actor_arrays(cam):
    s = cam.skeleton
    P = s.actor_positions().astype(np.float64)
    P[~np.isfinite(P).all(-1)] = np.nan
    return P, s.timestamps_us.astype(np.float64)


def estimate_clocks(take, locked=None, mode: str = "auto", exclude=(), refine=True,
                    drift=True, max_offset_s=None) -> ClockResult:
    """Clock per camera of ``take``. ``locked``: {camera index: offset seconds} used as
    given (take.json ``time_offset_s`` and user values are passed here); ``mode`` "auto"
    estimates the others, "off" keeps their recorded clocks. ``exclude``: cameras to leave
    on their recorded clock (e.g. duplicates). ``max_offset_s``: the largest offset
    searched (None: any the overlap allows).

    Every pair of sensors is estimated; the offsets and drifts then come from a weighted
    least-squares solution over the sensor graph (a loop of three sensors averages their
    errors), pairs that disagree with it by more than a frame are dropped as wrong basins
    and named in a warning."""
    # every pair's scans and the keep checks reuse one buffer for the fits' point sums
    with _kept():
        return _estimate_clocks(take, locked, mode, exclude, refine, drift, max_offset_s)


def _estimate_clocks(take, locked, mode, exclude, refine, drift, max_offset_s) -> ClockResult:
    cams = take.cameras
    C = len(cams)
    locked = dict(locked or {})
    names = [c.name for c in cams]
    clocks = [Clock(offset_s=float(locked[c]),
                    source="file" if cams[c].time_offset_s == locked[c] else "user")
              if c in locked else Clock() for c in range(C)]
    res = ClockResult(clocks, {}, [-1] * C)
    usable = [c for c in range(C) if c not in exclude and len(cams[c].skeleton) >= 3]
    free = [c for c in usable if c not in locked]
    if mode == "off" or len(usable) < 2 or not free:
        return res
    fps, js = take.fps, take.joint_set
    period = 1e6 / fps
    arrays = {c: _actor_arrays(cams[c]) for c in usable}
    roots = [c for c in usable if c in locked] or [usable[0]]
    free = [c for c in free if c not in roots]
    _estimate_pairs(res, arrays, usable, roots, locked, names, js, fps, mode,
                    dict(refine=refine, drift=drift, max_offset_s=max_offset_s, cache={}))
    # the common time where every offset is expressed (drifts turn about it)
    tstar = float(np.median(np.concatenate([arrays[c][1] for c in usable])))
    fixed = {c: (locked.get(c, 0.0) * 1e6, 0.0) for c in roots}
    edges = dict(res.pairs)
    for _ in range(len(edges) + 1):
        sol = _solve(edges, fixed, free, tstar)
        bad = [(k, r) for k, r in sol["resid"].items() if abs(r) > period]
        if not bad:
            break
        k, r = max(bad, key=lambda kr: abs(kr[1]))
        a, b = k
        res.warnings.append(
            f"clocks: the offset between {names[a]} and {names[b]} from their skeletons "
            f"({edges[k].offset_us / 1e6:+.3f} s) disagrees by {r / 1e6:+.3f} s with the "
            "other sensors' (a loop through the sensor graph); that pair is not used")
        del edges[k]
    o, d, placed = sol["offset"], sol["drift"], sol["placed"]
    for b in free:
        if b not in placed:
            res.warnings.append(
                f"{names[b]}: its time offset could not be estimated from the skeletons (no "
                "clear common motion with another sensor); its timestamps are used as "
                f"recorded. Set it with --time-offset {names[b]}=SECONDS if the clocks "
                "differ")
            continue
        res.parent[b] = sol["parent"].get(b, -1)
        span = max(arrays[b][1][-1] - arrays[b][1][0], 0.0)
        keep = abs(o[b]) < KEEP_RECORDED_FRAMES * period and abs(d[b]) * span < 0.25 * period
        p = res.parent[b]
        e = res.pairs.get((p, b)) or res.pairs.get((b, p))
        if not keep and e is not None and e.scan is not None and p in placed:
            # the recorded clock agrees at least as well as the estimate: keep it
            o_rec, d_rec = dict(o), dict(d)
            o_rec[b] = d_rec[b] = 0.0
            l_est = e.scan.loss_free(*_relative(o, d, e, tstar))
            l_rec = e.scan.loss_free(*_relative(o_rec, d_rec, e, tstar))
            if np.isfinite(l_rec) and l_rec <= l_est:
                keep = True
            elif (np.isfinite(l_rec) and e.ambiguity < AMBIGUOUS_RATIO
                  and l_rec <= AMBIGUOUS_RATIO * l_est):
                # a repeating motion fits several offsets about equally, the recorded one
                # among them: the recorder's clock breaks the tie (moving a clock by whole
                # periods of a walk on a near-tie would be a guess)
                keep = True
                res.warnings.append(
                    f"{names[b]}: its time offset is ambiguous: the motion repeats, and "
                    f"its recorded clock fits almost as well as the best estimate "
                    f"({(o[b]) / 1e6:+.2f} s; residual ratio {l_rec / max(l_est, 1e-12):.3f})"
                    f"; the recorded clock is kept. Set it with --time-offset "
                    f"{names[b]}=SECONDS if the clocks differ")
        if e is not None and e.ambiguity < AMBIGUOUS_RATIO and not keep:
            res.warnings.append(
                f"{names[b]}: its time offset is ambiguous: the motion repeats, and "
                f"{(e.second_us - e.offset_us) / 1e6:+.2f} s from the estimate fits almost "
                f"as well (residual ratio {e.ambiguity:.2f}). Check it, or set it with "
                f"--time-offset {names[b]}=SECONDS")
        if keep:
            continue
        tb0 = float(arrays[b][1][0])
        clocks[b] = Clock(offset_s=(o[b] + d[b] * (tb0 - tstar)) / 1e6, drift=float(d[b]),
                          ref_us=int(round(tb0)), source="estimated")
    return res


def _estimate_pairs(res, arrays, usable, roots, locked, names, js, fps, mode, kw):
    """Every pair of usable sensors into ``res.pairs`` (two given offsets: only checked)."""
    # the pairs with the first root scan every offset; the others only near the offset
    # those imply (they check it, loops average it, and they cost a tenth)
    first = roots[0]
    star = {}
    for i, a in enumerate(usable):
        for b in usable[i + 1:]:
            if a in roots and b in roots and len(roots) > 1 and mode == "auto":
                # two given offsets: checked against the skeletons, never changed
                e = estimate_pair(*arrays[a], *arrays[b], js, fps, a, b,
                                  **dict(kw, drift=False),
                                  near_us=(locked[b] - locked[a]) * 1e6)
                given = (locked[b] - locked[a]) * 1e6
                if e.ok and abs(e.offset_us - given) > 2 * (1e6 / fps):
                    res.warnings.append(
                        f"clocks: the given time offsets of {names[a]} and {names[b]} differ "
                        f"by {given / 1e6:+.3f} s, their skeletons by "
                        f"{e.offset_us / 1e6:+.3f} s; used as given (check them)")
                continue
            if a in roots and b in roots:
                continue
            near = None
            if first not in (a, b) and a in star and b in star:
                near = star[b] - star[a]
            e = estimate_pair(*arrays[a], *arrays[b], js, fps, a, b, **kw, near_us=near)
            if e.ok:
                res.pairs[(a, b)] = e
                if first == a:
                    star[b] = e.offset_us
                elif first == b:
                    star[a] = -e.offset_us


AMBIGUOUS_RATIO = 1.03


def _pair_at(e: PairEstimate, tstar):
    """(offset at tstar, drift) of the pair's map t_a = t_b + m + drift (t_b - ref)."""
    return e.offset_us + e.drift * (tstar - e.ref_us), e.drift


def _solve(edges, fixed, free, tstar):
    """Weighted least squares over the sensor graph: o_b - o_a = m_ab, d_b - d_a = d_ab,
    with the fixed sensors' values held. Sensors not connected to a fixed one stay out."""
    # connectivity from the fixed sensors
    placed = set(fixed)
    parent = {}
    grow = True
    while grow:
        grow = False
        for (a, b), e in sorted(edges.items(), key=lambda kv: kv[1].residual_m):
            for x, y in ((a, b), (b, a)):
                if x in placed and y not in placed:
                    placed.add(y)
                    parent[y] = x
                    grow = True
    var = [c for c in free if c in placed]
    idx = {c: i for i, c in enumerate(var)}
    o = {c: v[0] for c, v in fixed.items()}
    d = {c: v[1] for c, v in fixed.items()}
    resid = {}
    if var:
        rows_o, rhs_o, w_o, rows_d, rhs_d, w_d = [], [], [], [], [], []
        for (a, b), e in edges.items():
            if a not in placed or b not in placed:
                continue
            m, dr = _pair_at(e, tstar)
            # weight: a sharper residual and a longer overlap count more
            w = np.sqrt(max(e.span_us, 1e6) / 1e6) / max(e.residual_m, 0.01) \
                if np.isfinite(e.residual_m) else 1.0
            row = np.zeros(len(var))
            r0 = m
            for c, sgn in ((b, 1.0), (a, -1.0)):
                if c in idx:
                    row[idx[c]] += sgn
                else:
                    r0 -= sgn * o[c]
            rows_o.append(row)
            rhs_o.append(r0)
            w_o.append(w)
            if e.span_us >= DRIFT_MIN_SPAN_S * 1e6:
                r1 = dr
                for c, sgn in ((b, 1.0), (a, -1.0)):
                    if c not in idx:
                        r1 -= sgn * d[c]
                rows_d.append(row)
                rhs_d.append(r1)
                w_d.append(w)
        W = np.asarray(w_o)
        x, *_ = np.linalg.lstsq(np.asarray(rows_o) * W[:, None], np.asarray(rhs_o) * W,
                                rcond=None)
        for c in var:
            o[c] = float(x[idx[c]])
        xd = np.zeros(len(var))
        if rows_d:
            A = np.asarray(rows_d)
            Wd = np.asarray(w_d)
            xd, *_ = np.linalg.lstsq(A * Wd[:, None], np.asarray(rhs_d) * Wd, rcond=None)
            # a sensor no drift measurement touches keeps zero drift
            seen = np.abs(A).sum(axis=0) > 0
            xd = np.where(seen, xd, 0.0)
        for c in var:
            d[c] = float(xd[idx[c]])
    for (a, b), e in edges.items():
        if a in o and b in o:
            resid[(a, b)] = _pair_at(e, tstar)[0] - (o[b] - o[a])
    return dict(offset=o, drift=d, placed=placed, parent=parent, resid=resid)


def _relative(o, d, e, tstar):
    """(offset at the pair's ref, drift, ref) of e.b's clock against e.a's under the clocks
    (o, d) expressed at tstar."""
    dr = d[e.b] - d[e.a]
    return o[e.b] - o[e.a] + dr * (e.ref_us - tstar), dr, e.ref_us


def parse_assignments(items, what: str, limit: float) -> dict:
    """["NAME=VALUE", ...] -> {name: float}; TakeError on a malformed or out-of-range item."""
    out = {}
    for it in items or ():
        name, eq, v = str(it).partition("=")
        name = name.strip()
        try:
            x = float(v)
        except ValueError:
            x = None
        if not eq or not name or x is None or not np.isfinite(x) or abs(x) > limit:
            raise TakeError(f"{what} {it!r}: expected NAME=NUMBER with |NUMBER| <= {limit:g}")
        out[name] = x
    return out
