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

from dataclasses import dataclass, field

import numpy as np

from ..errors import TakeError
from ..rigid import kabsch
from ..take import Clock
from . import registration as G_

MIN_OVERLAP_FRAMES = 12          # the least overlap a lag may rest on
MIN_CORRELATION = 0.3            # a peak below this is no evidence of a lag
DRIFT_MIN_SPAN_S = 20.0          # a shorter overlap cannot tell a drift from noise
DRIFT_WINDOW_S = 8.0
KEEP_RECORDED_FRAMES = 0.5       # |offset| below this many frames (no drift): clock kept
REFINE_SPAN_FRAMES = 1.5         # the residual refinement searches +- this around step 2
RESIDUAL_CAP_M = 0.15            # a joint further off than this counts as this (robust loss)
MAX_REFINE_FRAMES = 400          # frames the residual refinement fits on (evenly spread)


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

def _xcorr(a, b, nfft):
    """c[L] = sum_i a[i + L] b[i] for L in [-(len b - 1), len a - 1], indexed L mod nfft."""
    return np.fft.irfft(np.fft.rfft(a, nfft, axis=0) * np.conj(np.fft.rfft(b, nfft, axis=0)),
                        nfft, axis=0)


def lag_scores(Xa: np.ndarray, Xb: np.ndarray, min_overlap: int):
    """Pooled masked normalised cross-correlation of two (N, K) signal sets for every
    integer lag L (a's sample i + L against b's sample i). Returns (lags, r, n)."""
    Na, Nb = Xa.shape[0], Xb.shape[0]
    nfft = 1 << int(np.ceil(np.log2(max(Na + Nb - 1, 2))))
    ma, mb = np.isfinite(Xa), np.isfinite(Xb)
    a0, b0 = np.where(ma, Xa, 0.0), np.where(mb, Xb, 0.0)
    ma, mb = ma.astype(float), mb.astype(float)
    n = _xcorr(ma, mb, nfft)
    Sa = _xcorr(a0, mb, nfft)
    Sb = _xcorr(ma, b0, nfft)
    Saa = _xcorr(a0 * a0, mb, nfft)
    Sbb = _xcorr(ma, b0 * b0, nfft)
    Sab = _xcorr(a0, b0, nfft)
    lags = np.arange(-(Nb - 1), Na)
    idx = lags % nfft
    n, Sa, Sb, Saa, Sbb, Sab = (x[idx] for x in (n, Sa, Sb, Saa, Sbb, Sab))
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
    return lags, r, frames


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


def continuous_score(Xa, ta, Xb, tb, offset_us, max_gap, min_overlap):
    """Pooled correlation of a's signals with b's resampled at ``ta - offset`` (b's time
    of a's sample if b's clock needs ``offset`` added); (r, overlap)."""
    Yb = _interp_rows(Xb, tb, np.asarray(ta, np.float64) - offset_us, max_gap)
    ok = np.isfinite(Xa) & np.isfinite(Yb)
    n = ok.sum(axis=0)
    use = n >= min_overlap
    if not use.any():
        return np.nan, 0
    cov = va = vb = 0.0
    for k in np.flatnonzero(use):
        x, y = Xa[ok[:, k], k], Yb[ok[:, k], k]
        x = x - x.mean()
        y = y - y.mean()
        cov += float(x @ y)
        va += float(x @ x)
        vb += float(y @ y)
    if not (va > 0 and vb > 0):
        return np.nan, int(n.max())
    return cov / np.sqrt(va * vb), int(n.max())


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
                  max_offset_s=None, near_us=None, near_s=1.0) -> PairEstimate:
    """Offset (and drift) of b's clock against a's from the actor's skeletons.

    Pa (Fa, J, 3), ta (Fa,) us: sensor a; Pb, tb: sensor b (each at its own timestamps).
    ``refine`` False: the correlation stages only (cheap; used to choose the pairs).
    ``max_offset_s``: the largest |offset| considered (None: any with enough overlap).
    ``near_us``: only offsets within ``near_s`` of it are scanned (a pair whose offset the
    sensor graph already implies: the scan checks it, and costs a tenth)."""
    est = PairEstimate(a, b)
    ta = np.asarray(ta, np.float64)
    tb = np.asarray(tb, np.float64)
    if len(ta) < 3 or len(tb) < 3:
        return est
    period = 1e6 / fps
    Xa, Xb = invariant_signals(Pa, ta, js), invariant_signals(Pb, tb, js)
    Ua, ga = _uniform(Xa, ta, fps)
    Ub, gb = _uniform(Xb, tb, fps)
    mo = _min_overlap(np.isfinite(Ua).any(1).sum(), np.isfinite(Ub).any(1).sum())
    lags, r, n = lag_scores(Ua, Ub, mo)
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
    # 2. sub-frame: the continuous correlation around the best lag
    d = np.linspace(-1.0, 1.0, 21) * period
    sc = np.array([continuous_score(Xa, ta, Xb, tb, offs[k] + x, 1.6 * period, mo)[0]
                   for x in d])
    off_corr = offs[k] + (_parabola_peak(d, sc) if np.isfinite(sc).any() else 0.0)
    est.stages["correlation"] = off_corr
    if not refine:
        if est.correlation >= MIN_CORRELATION:
            est.offset_us, est.ref_us = off_corr, float(tb[0])
        return est
    # 3. the rigid fit decides: the registration residual over candidate offsets (the
    # correlation's best peaks, and a coarse grid, since on slow or noisy takes the
    # invariant signals can be flat while the 3D residual still has one clear basin)
    fit = _ResidualScan(Pa, ta, Pb, tb, js, period)
    ok = np.isfinite(r)
    grid = offs[ok][::COARSE_STEP_FRAMES]
    cands = np.concatenate([grid, offs[_peaks(z, 5, 3)]])
    loss = np.array([fit.quick(o) for o in cands])
    if not np.isfinite(loss).any():
        if est.correlation >= MIN_CORRELATION:
            est.offset_us, est.ref_us = off_corr, float(tb[0])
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
    lf = np.array([fit.loss_free(o) for o in fine])
    off = float(fine[int(np.nanargmin(lf))])
    d = np.linspace(-REFINE_SPAN_FRAMES, REFINE_SPAN_FRAMES, 13) * period
    lf = np.array([fit.loss(off + x) for x in d])
    if np.isfinite(lf).sum() >= 3:
        off = float(off + _quad_min(d, lf))
    est.stages["residual"] = off
    # the last step holds the rigid pose fixed (fitted at that offset): a refit per trial
    # offset absorbs part of a timing error into the pose and flattens the curve
    fit.pose = None
    fit.loss(off)
    allrows = np.arange(len(ta))
    lf = np.array([fit.window_loss(off + x, allrows) for x in d])
    if np.isfinite(lf).sum() >= 4:
        off = float(off + _quad_min(d, lf))
    est.stages["fixed_pose"] = off
    est.offset_us, est.ref_us = off, float(tb[0])
    est.mirrored = fit.mirrored
    # 4. drift on long overlaps: the local offset in windows under the take's rigid fit
    if drift:
        _estimate_drift(est, fit, ta, tb, period)
    est.residual_m = fit.loss(est.offset_us, est.drift, est.ref_us)
    est.residual_recorded_m = fit.loss_free(0.0)
    est.residual_m = min(est.residual_m, fit.loss_free(est.offset_us, est.drift, est.ref_us))
    est.span_us = float(max(0.0, min(ta[-1], tb[-1] + est.offset_us)
                            - max(ta[0], tb[0] + est.offset_us)))
    est.scan = fit
    return est


# each frame takes the better of both labelings under the one rig pose (a back view swaps
# left and right); False: one labeling for the whole take
PER_FRAME_LABELS = True
COARSE_STEP_FRAMES = 3           # the residual's coarse scan steps this many frames
QUICK_FRAMES = 60                # frames the coarse scan fits on (evenly spread) ...
QUICK_HYPOTHESES = 12            # ... and the frame proposals its consensus tries


class _ResidualScan:
    """The registration residual of b against a as a function of b's clock offset: b's
    skeleton resampled onto a's times, a consensus rigid fit, the capped mean distance.
    The label hypothesis (as reported, or left/right swapped) is chosen by the fit."""

    def __init__(self, Pa, ta, Pb, tb, js, period):
        self.Pa, self.ta, self.Pb, self.tb = Pa, ta, Pb, tb
        self.gap = 1.6 * period
        self.mirror = np.asarray(js.mirror)
        self.mirrored = False
        self.pose = None
        self.nb = int((np.isfinite(Pb).all(-1).sum(1) >= 6).sum())

    def _on_a(self, off, drift=0.0, ref=0.0):
        return _b_on_a(self.Pb, self.tb, self.ta, off, drift, ref, self.gap)

    def quick(self, off):
        Q = self._on_a(off)
        sw = self.mirror if PER_FRAME_LABELS else None
        kw = dict(frames=QUICK_FRAMES, expected_b=self.nb, swap=sw,
                  hypotheses=QUICK_HYPOTHESES)
        return np.nanmin([rigid_loss(self.Pa, Q, None, **kw)[0],
                          rigid_loss(self.Pa, Q, self.mirror, **kw)[0], np.inf])

    def loss_free(self, off, drift=0.0, ref=0.0):
        """Best of both label hypotheses, each refitted."""
        Q = self._on_a(off, drift, ref)
        sw = self.mirror if PER_FRAME_LABELS else None
        v = np.nanmin([rigid_loss(self.Pa, Q, expected_b=self.nb, swap=sw)[0],
                       rigid_loss(self.Pa, Q, self.mirror, expected_b=self.nb, swap=sw)[0],
                       np.inf])
        return v if np.isfinite(v) else np.nan

    def loss(self, off, drift=0.0, ref=0.0):
        """Full fit under the better hypothesis (fixed at the first call)."""
        Q = self._on_a(off, drift, ref)
        if self.pose is None:
            sw = self.mirror if PER_FRAME_LABELS else None
            l1, p1 = rigid_loss(self.Pa, Q, expected_b=self.nb, swap=sw)
            l2, p2 = rigid_loss(self.Pa, Q, self.mirror, expected_b=self.nb, swap=sw)
            self.mirrored = bool(np.isfinite(l2) and not l1 <= l2)
            self.pose = p2 if self.mirrored else p1
            return l2 if self.mirrored else l1
        return rigid_loss(self.Pa, Q, self.mirror if self.mirrored else None,
                          expected_b=self.nb,
                          swap=self.mirror if PER_FRAME_LABELS else None)[0]

    def window_loss(self, off, sel):
        """Residual over a's rows ``sel`` under the take's rigid pose (no refit)."""
        if self.pose is None:
            return np.nan
        R, t = self.pose
        Q = _b_on_a(self.Pb, self.tb, self.ta[sel], off, 0.0, 0.0, self.gap)
        if self.mirrored:
            Q = Q[:, self.mirror]
        # capped: glitches weigh a bounded amount (a truncated square was measured noisier)
        m, n = _frame_loss(self.Pa[sel], Q, R, t, self.mirror if PER_FRAME_LABELS else None)
        f = np.isfinite(m) & (n > 0)
        return float(np.sum(m[f] * n[f]) / n[f].sum()) if n[f].sum() >= 20 else np.nan


def _estimate_drift(est, fit, ta, tb, period):
    off = est.offset_us
    lo, hi = max(ta[0], tb[0] + off), min(ta[-1], tb[-1] + off)
    if hi - lo < DRIFT_MIN_SPAN_S * 1e6 or fit.pose is None:
        return
    win = DRIFT_WINDOW_S * 1e6
    centres = np.arange(lo + win / 2, hi - win / 2 + 1, win / 2)
    d = np.linspace(-2.0, 2.0, 17) * period
    pts = []
    for c in centres:
        sel = np.flatnonzero((ta >= c - win / 2) & (ta < c + win / 2))
        if sel.size < 30:
            continue
        lw = np.array([fit.window_loss(off + x, sel) for x in d])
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
        lf = np.array([fit.loss(est.offset_us + v, est.drift, est.ref_us) for v in dd])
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


def consensus_fit(src, dst, fid, n_frames, hypotheses=CONSENSUS_HYPOTHESES,
                  inlier_m=CONSENSUS_INLIER_M):
    """Frame-level consensus rigid fit (as registration.consensus_kabsch, the scoring
    vectorised over the proposals):
    each of up to ``hypotheses`` frames proposes its own fit, the one most frames agree
    with (median joint within inlier_m) wins, and a fit on those frames, trimmed once, is
    returned as (R, t); None when degenerate."""
    counts = np.bincount(fid, minlength=n_frames)
    cand = np.flatnonzero(counts >= 6)
    if cand.size == 0:
        fit = G_.kabsch(src, dst)
        return fit
    if cand.size > hypotheses:
        cand = cand[np.linspace(0, cand.size - 1, hypotheses).astype(int)]
    m = int(counts[cand].max())
    H = cand.size
    A = np.zeros((H, m, 3))
    B = np.zeros((H, m, 3))
    w = np.zeros((H, m))
    order = np.argsort(fid, kind="stable")
    start = np.concatenate([[0], np.cumsum(counts)])
    for h, f in enumerate(cand):
        sel = order[start[f]:start[f + 1]]
        A[h, :sel.size], B[h, :sel.size], w[h, :sel.size] = src[sel], dst[sel], 1.0
    R, t, _ = kabsch(A, B, w)                  # one fit per proposal frame
    diff = np.matmul(src[None], R.transpose(0, 2, 1)) + t[:, None] - dst
    near = np.einsum("hni,hni->hn", diff, diff) < inlier_m ** 2
    # per hypothesis and frame: joints within inlier_m (one bincount over all hypotheses)
    key = (np.arange(H)[:, None] * n_frames + fid[None]).ravel()
    close = np.bincount(key, weights=near.ravel().astype(float),
                        minlength=H * n_frames).reshape(H, n_frames)
    agree = close > counts[None] / 2.0
    best = agree[int(np.argmax(agree.sum(1)))]
    keep = best[fid]
    if keep.sum() < 3:
        keep = np.ones(len(fid), bool)
    fit = G_.kabsch(src[keep], dst[keep])
    if fit is None:
        return None
    R1, t1 = fit
    d = np.linalg.norm(src[keep] @ R1.T + t1 - dst[keep], axis=1)
    med = np.median(d)
    trim = d <= med + 3 * 1.4826 * np.median(np.abs(d - med)) + 1e-4
    if trim.sum() >= 3:
        fit2 = G_.kabsch(src[keep][trim], dst[keep][trim])
        if fit2 is not None:
            return fit2
    return fit


def _frame_loss(Pa, Q, R, t, swap=None):
    """Per frame the mean capped joint distance of Q (posed by R, t) to Pa, the better of
    the two labelings when ``swap`` is given (a back view swaps left and right under the
    same rig pose). Returns (loss (F,), joints (F,)) with NaN/0 for frames without data."""
    X = Q @ R.T + t
    d = np.minimum(np.linalg.norm(X - Pa, axis=-1), RESIDUAL_CAP_M)
    ok = np.isfinite(d)
    n = ok.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(ok, d, 0.0).sum(1) / n
    if swap is not None:
        d2 = np.minimum(np.linalg.norm(X[:, swap] - Pa, axis=-1), RESIDUAL_CAP_M)
        ok2 = np.isfinite(d2)
        with np.errstate(invalid="ignore", divide="ignore"):
            m2 = np.where(ok2, d2, 0.0).sum(1) / ok2.sum(1)
        m = np.fmin(m, m2)
    return m, n


def rigid_loss(Pa, Pb_on_a, mirror=None, min_joints=6, frames=MAX_REFINE_FRAMES,
               expected_b=None, swap=None, hypotheses=CONSENSUS_HYPOTHESES):
    """Robust registration residual (m) of b's skeleton (already on a's times) against a's:
    consensus rigid fit, then the mean of per-joint distances capped at RESIDUAL_CAP_M.
    ``mirror``: joint permutation applied to b (left/right swapped). NaN: too little data.
    ``expected_b``: b's frames with a skeleton (the overlap is judged against the shorter
    stream). Returns (loss, (R, t) or None)."""
    Q = Pb_on_a if mirror is None else Pb_on_a[:, mirror]
    both = np.isfinite(Pa).all(-1) & np.isfinite(Q).all(-1)
    rows = np.flatnonzero(both.sum(1) >= min_joints)
    if rows.size < 3:
        return np.nan, None
    # the shorter stream's frames that find no partner at this offset count as misfits
    # (the cap): a small overlap cannot win by having little to explain
    expect = min(int((np.isfinite(Pa).all(-1).sum(1) >= min_joints).sum()),
                 int(expected_b)) if expected_b is not None else rows.size
    missing = max(expect - rows.size, 0) / max(expect, 1)
    if rows.size > frames:
        rows = rows[np.linspace(0, rows.size - 1, frames).astype(int)]
    m = both[rows]
    src, dst = Q[rows][m], Pa[rows][m]
    fid = np.broadcast_to(np.arange(rows.size)[:, None], m.shape)[m]
    fit = consensus_fit(src, dst, fid, rows.size, hypotheses)
    if fit is None:
        return np.nan, None
    R, t = fit
    if swap is None:
        d = np.linalg.norm(src @ R.T + t - dst, axis=1)
        loss = float(np.mean(np.minimum(d, RESIDUAL_CAP_M)))
    else:
        # per frame the better labeling under the one pose, weighted by its joints
        m, n = _frame_loss(Pa[rows], Q[rows], R, t, swap)
        f = np.isfinite(m) & (n > 0)
        loss = float(np.sum(m[f] * n[f]) / max(n[f].sum(), 1))
    return loss * (1 - missing) + RESIDUAL_CAP_M * missing, (R, t)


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
                    dict(refine=refine, drift=drift, max_offset_s=max_offset_s))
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
