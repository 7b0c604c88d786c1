"""The weight of a sensor's back-facing (mirrored, relabelled) views, measured from the take.

A back-facing Kinect fits a mirrored skeleton; swapped back, it is used with a lower
weight. How much lower depends on the sensor model, which the take has to tell: a fixed
factor is right for one model and wrong for another. Per sensor, this module measures

- ``v_front``: how far the confident frontal views of a frame sit from each other (each
  one against the mean of the other frontal views of that joint-frame);
- ``v_back[c]``: how far sensor c's relabelled back views sit from the mean of the
  frontal views of the same joint-frames, less the part that is the frontal mean's own
  error;

both on **low-passed** differences: the temporal filter removes a view's frame-to-frame
scatter, so what the fused motion keeps of a view's error is its slow part and its bias.
The differences are filtered with the cleanup's own filter (its per-group cutoffs;
unfiltered when ``filter`` is none) over the joint-frames where they exist (a normalised
low-pass: the filtered difference over the filtered mask, kept where the mask's filtered
value is near 1, inside runs of data).

With independent errors, the inverse-variance weights of a frontal and a back view are in
the ratio ``v_front / v_back``. The robust average already gives a view less weight the
farther it is from the consensus (its Cauchy kernel, scale ``robust_scale_m``), and a
noisy view is farther: the mirrored factor supplies the rest,
``(v_front / v_back) * K_front / K_back`` with ``K`` the mean kernel value of the views of
each class at their distance from the frontal consensus (raw, unfiltered, as the average
sees them).

Where it cannot be measured (no frames with two confident frontal views, or too few
frames of sensor c's back views next to a frontal one) the fixed factor is used and the
caller says so.

Arrays in and out, no engine state: ``measure`` gives the figures, ``weights`` turns them
into per-sensor factors between a floor and a cap.
"""
from __future__ import annotations

import numpy as np

from ...blas import rows_matmul
from ...cleanup import filters as FL_
from ...parallel import thread_map
from ...rigid import finite3

# a joint-frame counts as confident where the sensor TRACKS it (R >= 0.75, as the weights)
TRACKED_R = 0.75
# the normalised low-pass is kept where the filtered mask is at least this (well inside a
# run of data: near a gap's edge the filter would mix in what is not there)
INSIDE = 0.9
# on a longer take the measure reads this many frames, in WINDOWS evenly spaced stretches
# (a variance needs no more, and a re-fuse that changes the filter measures again)
MAX_FRAMES = 1800
WINDOWS = 6
# the factor used is the measured ratio's upper bound at this percentile over a bootstrap
# of one-second blocks of frames (one standard error above it): a factor below the cap
# only where the take shows it clearly, not where a few frames happen to say so
UPPER_PERCENTILE = 84.0
BOOTSTRAP = 200


def _sample(T, fps):
    """(frame indices, the first frame of each stretch but the first) on a long take."""
    L = MAX_FRAMES // WINDOWS
    starts = np.linspace(0, T - L, WINDOWS).round().astype(int)
    idx = np.concatenate([np.arange(a, a + L) for a in starts])
    # a second of each later stretch's start left out: the low-pass does not run across
    # the joins (the normalised filter's mask is well under INSIDE there)
    cut = np.zeros(idx.size, bool)
    for k in range(1, WINDOWS):
        cut[k * L: k * L + int(round(fps))] = True
    return idx, cut


def _lowpass(x, m, fc, fps, order=2):
    """Normalised low-pass of x (T, J, 3) observed where m (T, J) (elsewhere anything):
    (filtered x, where it holds (T, J) bool). fc (J,) cutoffs (Hz); None: no filter."""
    if fc is None or x.shape[0] < 3:
        return np.where(m[..., None], x, 0.0), m.copy()
    xm = np.where(m[..., None], x, 0.0)
    a = FL_.filtfilt(xm, fc[:, None], fps, order=order)
    b = FL_.filtfilt(m.astype(np.float64), fc, fps, order=order)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = a / b[..., None]
    ok = m & (b >= INSIDE)
    return np.where(ok[..., None], out, 0.0), ok


def _kernel(r2, scale_m):
    return 1.0 / (1.0 + r2 / (scale_m * scale_m))


def _frontal(P0, front, fsum, fn, cutoffs, fps, order, scale_m):
    """The frontal views' own disagreement, each against the mean of the others: per
    joint-frame (T, J) the low-passed squared difference and its expectation's factor
    (1 + 1/k for k others: their mean has its own error), the mean kernel value of the raw
    differences, and the frames that hold one."""
    C, T, J = front.shape
    num = np.zeros((T, J))
    den = np.zeros((T, J))
    kf_sum = kf_n = 0.0
    frames = np.zeros(T, bool)
    k_o = np.maximum(fn - 1, 1)

    def one(c):
        m = front[c] & (fn >= 2)
        if not m.any():
            return None
        d = P0[c] - (fsum - P0[c]) / k_o[..., None]
        r2 = np.einsum("tjk,tjk->tj", d, d)
        lp, ok = _lowpass(d, m, cutoffs, fps, order)
        return _kernel(r2[m], scale_m).sum(), m.sum(), np.einsum("tjk,tjk->tj", lp, lp), ok
    # the sensors side by side, their sums added in sensor order (the same numbers)
    for r in thread_map(one, range(C)):
        if r is None:
            continue
        ks, kn, e2, ok = r
        kf_sum += ks
        kf_n += kn
        num += np.where(ok, e2, 0.0)
        den += np.where(ok, 1.0 + 1.0 / k_o, 0.0)
        frames |= ok.any(axis=1)
    return num, den, (kf_sum / kf_n if kf_n else np.nan), frames


def _bootstrap(T, fps):
    """(per-block sums of a (T, ...) array, (BOOTSTRAP, blocks) counts of each block in
    each replicate): one-second blocks of frames (longer than the low-passed differences
    stay correlated), a fixed seed (a fuse is repeatable)."""
    starts = np.arange(0, T, max(1, int(round(fps))))
    if not starts.size:
        return (lambda a: np.zeros((0,) + np.shape(a)[1:])), np.zeros((BOOTSTRAP, 0))
    counts = np.random.default_rng(0).multinomial(
        starts.size, np.full(starts.size, 1.0 / starts.size), size=BOOTSTRAP)
    return (lambda a: np.add.reduceat(a, starts, axis=0)), counts


# replicates per product of the bootstrap counts: (BOOTSTRAP, blocks) @ (blocks, ...) as one
# call is large enough for OpenBLAS to run it on its threads, which then spin for a while
# and take a core from the pool; in blocks of this many rows it stays on the calling thread
BOOT_ROWS = 64


def _boot(counts, x) -> np.ndarray:
    """counts @ x in blocks of BOOT_ROWS rows: the numbers of the one product. Each row's
    result is its own dot products, by the same kernel as long as every block but the last
    is a multiple of the kernel's group of rows (a multiple of 16 here: the rows left over
    at the end go through its remainder path in both); no block is one row."""
    return rows_matmul(counts, x, rows=BOOT_ROWS, fold=16)


def measure(Pw, valid, R, mirrored, fps, *, cutoffs=None, order=2, scale_m=0.05,
            min_frames=None) -> dict:
    """The back views' figures per sensor.

    Pw (C, T, J, 3) world positions as relabelled (NaN: none); valid (C, T, J); R (C, T, J)
    the tracking term (NaN: no data); mirrored (C, T) the sensor-frames used relabelled;
    cutoffs (J,) the temporal filter's cutoffs in Hz (None: no filter; 0: that joint
    unfiltered), order the Butterworth's; scale_m the robust
    average's kernel scale; min_frames: fewest frames of data behind each figure (default
    one second).

    Returns dict (squared distances in m^2): ``v_front`` (J,) per joint the frontal views'
    own error variance (NaN: not measured); ``front_frames`` frames with two frontal views;
    per sensor (C,): ``v_back`` (its back views', pooled over joints with the frontal one
    weighted alike), ``v_front_c`` (the frontal variance pooled over the same joints),
    ``k_back`` / ``k_front`` (mean kernel values), ``back_frames`` (frames of its back
    views next to a frontal one), ``ratio_point`` (the measured factor), ``ratio`` (its
    upper bound, one standard error above, which is used; NaN: not measured) and
    ``status`` ("measured", "no back views", "no frontal overlap")."""
    C, T, J = np.shape(valid)
    if min_frames is None:
        min_frames = int(round(fps))
    mir = np.asarray(mirrored, bool)
    valid = np.asarray(valid, bool)
    R = np.asarray(R)
    if T > MAX_FRAMES:
        idx, cut = _sample(T, fps)
        Pw, valid, R, mir = Pw[:, idx], valid[:, idx] & ~cut[None, :, None], R[:, idx], mir[:, idx]
        T = idx.size
    P = np.asarray(Pw, np.float64)
    # (NaN >= TRACKED_R is False: the same booleans as with the NaN set to 0)
    conf = valid & (R >= TRACKED_R) & finite3(P)
    front = conf & ~mir[:, :, None]
    back = conf & mir[:, :, None]
    P0 = np.where(conf[..., None], P, 0.0)
    fsum = np.where(front[..., None], P0, 0.0).sum(axis=0)          # (T, J, 3)
    fn = front.sum(axis=0)                                          # (T, J)
    num, den, k_front, front_frames = _frontal(P0, front, fsum, fn, cutoffs, fps, order,
                                               scale_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        v_front = np.where(den.sum(axis=0) > 0, num.sum(axis=0) / den.sum(axis=0), np.nan)
    blocks, counts = _bootstrap(T, fps)
    with np.errstate(invalid="ignore", divide="ignore"):
        vf_r = np.nan_to_num(_boot(counts, blocks(num)) / _boot(counts, blocks(den)))  # (BOOT, J)
    n_front = int(front_frames.sum())
    out = dict(v_front=v_front, front_frames=n_front, k_front=float(k_front),
               v_back=np.full(C, np.nan), v_front_c=np.full(C, np.nan),
               k_back=np.full(C, np.nan), back_frames=np.zeros(C, int),
               ratio=np.full(C, np.nan), ratio_point=np.full(C, np.nan),
               status=[""] * C)
    fmean = fsum / np.maximum(fn, 1)[..., None]
    inv_fn = 1.0 / np.maximum(fn, 1)

    def one(c):
        """Sensor c's back-view figures into out (the sensors side by side: each writes
        its own entries)."""
        if not back[c].any():
            out["status"][c] = "no back views"
            return
        m = back[c] & (fn >= 1)
        d = P0[c] - fmean
        lp, ok = _lowpass(d, m, cutoffs, fps, order)
        nb = int(ok.any(axis=1).sum())
        out["back_frames"][c] = nb
        if nb < min_frames or n_front < min_frames:
            out["status"][c] = "no frontal overlap"
            return
        e2 = np.einsum("tjk,tjk->tj", lp, lp)
        r2 = np.einsum("tjk,tjk->tj", d, d)
        # per joint: E|d|^2 = v_back + v_front / k (the frontal mean's own error)
        use = ok & np.isfinite(v_front)[None]
        n_j = use.sum(axis=0)
        if not n_j.any():
            out["status"][c] = "no frontal overlap"
            return
        ik = np.where(use, inv_fn, 0.0)
        vf = np.nan_to_num(v_front)
        e2u = np.where(use, e2, 0.0)
        vb = e2u.sum() - (vf * ik.sum(axis=0)).sum()
        vfc = (vf * n_j).sum()
        # the back views' own variance is at least the frontal one's share of it: a
        # difference smaller than the frontal mean's error alone is noise of the estimate
        vb = max(vb, 1e-12)
        kb = float(_kernel(r2[use], scale_m).mean())
        kcomp = k_front / kb if np.isfinite(k_front) and kb > 0 else 1.0
        out["v_back"][c] = vb / n_j.sum()
        out["v_front_c"][c] = vfc / n_j.sum()
        out["k_back"][c] = kb
        out["ratio_point"][c] = (vfc / vb) * kcomp
        # the same in each bootstrap replicate (the same blocks of frames for the frontal
        # and the back figures): the factor is its upper bound
        e2_r = _boot(counts, blocks(e2u.sum(axis=1)))
        ik_r = _boot(counts, blocks(ik))
        n_r = _boot(counts, blocks(use.astype(np.float64)))
        vb_r = np.maximum(e2_r - (vf_r * ik_r).sum(axis=1), 1e-12)
        ratio_r = (vf_r * n_r).sum(axis=1) / vb_r * kcomp
        out["ratio"][c] = float(np.percentile(ratio_r, UPPER_PERCENTILE))
        out["status"][c] = "measured"
    thread_map(one, range(C))
    return out


def where_measured(w, valid, R, mirrored, fixed: float) -> np.ndarray:
    """(C, T, J) float32 the mirrored factor per sensor and joint-frame: the measured w (C,)
    where a frontal view TRACKS the joint-frame (what the factor was measured against),
    the fixed factor where none does (there the back view's alternatives are guesses,
    inferred joints, which the measure did not compare it with)."""
    mir = np.asarray(mirrored, bool)
    # (NaN >= TRACKED_R is False: no copy with the NaN set to 0 needed)
    tracked = np.asarray(valid, bool) & (np.asarray(R, np.float32) >= TRACKED_R)
    front = (tracked & ~mir[:, :, None]).any(axis=0)
    w = np.asarray(w, np.float32)[:, None, None]
    return np.where(front[None], w, np.float32(fixed)).astype(np.float32)


def weights(meas: dict, cap: float, floor: float) -> np.ndarray:
    """(C,) the mirrored factor per sensor: the measured ratio between floor and cap; the
    cap (the fixed factor) where it was not measured."""
    r = np.asarray(meas["ratio"], np.float64)
    lo = min(floor, cap)
    return np.where(np.isfinite(r), np.clip(r, lo, cap), cap)


# a measured factor below this: the back views' slow error is more than about twice the
# frontal views' (a warning; the weight is used as measured all the same)
POOR = 0.2


def _mm(v):
    v = float(v)
    return round(1000 * np.sqrt(v), 1) if np.isfinite(v) and v >= 0 else None


def summary(meas, w, names, cap: float, floor: float) -> dict:
    """JSON-ready: the factor used per sensor and what it was measured from (distances as
    RMS mm of the low-passed differences' own parts; ``measured`` the ratio's upper bound,
    ``measured_point`` the ratio, see ``measure``)."""
    C = len(names)
    out = dict(mode="fixed" if meas is None else "measured", cap=float(cap),
               floor=float(min(floor, cap)), sensors={})
    if meas is not None:
        vf = meas["v_front"]
        out["front_frames"] = int(meas["front_frames"])
        out["front_mm"] = _mm(np.nanmean(vf)) if np.isfinite(vf).any() else None
    for c in range(C):
        s = dict(weight=float(w[c]))
        if meas is not None:
            r, rp = meas["ratio"][c], meas["ratio_point"][c]
            s.update(status=meas["status"][c],
                     measured=round(float(r), 4) if np.isfinite(r) else None,
                     measured_point=round(float(rp), 4) if np.isfinite(rp) else None,
                     back_frames=int(meas["back_frames"][c]),
                     back_mm=_mm(meas["v_back"][c]), front_mm=_mm(meas["v_front_c"][c]))
        else:
            s["status"] = "fixed"
        out["sensors"][names[c]] = s
    return out


def messages(summ: dict) -> list:
    """Warnings: back views so poor they were down-weighted hard, and sensors whose back
    views' factor could not be measured (the fixed one used)."""
    if summ["mode"] != "measured":
        return []
    out = []
    cap = summ["cap"]
    for n, s in summ["sensors"].items():
        r = s.get("measured")
        if r is not None and r < POOR:
            out.append(f"{n}: its back-facing (mirrored) views are poor: low-passed they sit "
                       f"{s['back_mm']} mm RMS from the frontal views, where frontal views "
                       f"sit {s['front_mm']} mm from each other; used with weight factor "
                       f"{s['weight']:.2f} (robust_mirrored_weight {cap:g})"
                       + (" (held at the floor, robust_inferred_weight: a tracked back "
                          "view counts no less than a guessed joint)"
                          if r < summ["floor"] else ""))
    blind = [n for n, s in summ["sensors"].items() if s["status"] == "no frontal overlap"]
    if blind:
        out.append("the weight of the back-facing (mirrored) views of " + ", ".join(blind)
                   + " could not be measured (under a second of them next to frontal views, "
                   "or of two frontal views together, e.g. a front/back pair): the fixed "
                   f"robust_mirrored_weight {cap:g} is used")
    return out
