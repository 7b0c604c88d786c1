"""The robust method's middle stages (resample, orientation, relabel, back-view weights,
weighted average) on their faster paths compute exactly what the plain versions compute:
blocks of frames, coordinate-major planes, the sensors' extreme values counted instead of
argmin/argmax across them. Each is checked bit for bit against the straightforward version
(kept here as the reference), NaN, infinities, unused and lone sensors included."""
import numpy as np
import pytest

from fusion.engine.robust import weighted as W
from fusion.result import SOURCE_BLEND, SOURCE_NONE
from fusion.rigid import finite3, norm3, norm3_planes


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _einsum_norm(v):
    return np.sqrt(np.einsum("...k,...k->...", v, v))


def _ref_dist_to(P0, centre, norm=_einsum_norm):
    out = np.empty(P0.shape[:-1], np.result_type(P0, centre))
    for c in range(P0.shape[0]):
        out[c] = norm(P0[c] - centre)
    return out


def _ref_robust_average(P, w, *, scale_m=0.05, reject_m=0.15, iterations=2,
                        single_share=0.999):
    """The robust average as one piece on (C, T, J, 3) arrays (the plain version)."""
    P = np.asarray(P, np.float64)
    w = np.where(finite3(P), np.asarray(w, np.float32), np.float32(0))
    C, T, J = w.shape
    P0 = P.astype(np.float32)
    np.copyto(P0, np.float32(0), where=np.isnan(P0))
    have = w > 0
    n = have.sum(axis=0)
    if C > 1:
        cost = np.zeros((C, T, J), np.float32)
        for a in range(C):
            for b in range(a + 1, C):
                d = np.minimum(_einsum_norm(P0[a] - P0[b]), 2 * reject_m)
                cost[a] += w[b] * d
                cost[b] += w[a] * d
        cost = np.where(have, cost, np.inf)
        med = np.argmin(cost, axis=0)
        centre = np.take_along_axis(P0, med[None, :, :, None], axis=0)[0]
    else:
        centre = P0[0]
    eff = w.copy()
    for _ in range(max(1, iterations)):
        r = _ref_dist_to(P0, centre)
        k = 1.0 / (1.0 + (r / scale_m) ** 2)
        eff = w * k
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
        r = _ref_dist_to(P0, centre, norm3)
        dis = np.sqrt((share * r ** 2).sum(axis=0))
    pos = np.where((n > 0)[..., None], centre.astype(np.float64), np.nan)
    dis = np.where(n > 0, dis, np.nan)
    top = np.argmax(share, axis=0)
    top_share = share.max(axis=0)
    source = np.where(n == 0, SOURCE_NONE, np.where(top_share >= single_share, top, SOURCE_BLEND))
    return pos, source.astype(np.int64), dis, share


def _average_inputs(rng, C, T, J=20):
    P = rng.normal(size=(1, T, J, 3)) + 0.03 * rng.normal(size=(C, T, J, 3))
    P *= rng.choice([1.0, 1e-3, 30.0], size=(C, 1, J, 1))
    w = rng.random((C, T, J)).astype(np.float32)
    w[rng.random((C, T, J)) < 0.2] = 0
    if C > 1:
        w[1:, : T // 5] = 0                               # sensor 0 alone
        P[C - 1, T // 3: T // 2] += 1.0                    # far: rejected
    w[:, T // 5: T // 4] = 0                              # nobody
    P[rng.random((C, T, J)) < 0.05] = np.nan
    if T > 9:
        P[0, 3, 1, 2] = np.inf
        P[C - 1, 7, 2, 0] = -np.inf
        P[0, 9, 3, 1] = np.nan
    return P, w


@pytest.mark.parametrize("C", [1, 2, 3, 4])
def test_the_blocked_robust_average_is_the_one_piece_plain_one(C, monkeypatch):
    """robust_average in blocks of frames (weighted.BLOCK made small: uneven blocks and a
    last one of a frame), coordinate-major inside: the plain one-piece version's bits."""
    rng = np.random.default_rng(40 + C)
    for T, block in ((1, 1 << 16), (97, 1 << 16), (97, C * 20 * 8), (161, C * 20 * 10)):
        monkeypatch.setattr(W, "BLOCK", block)
        P, w = _average_inputs(rng, C, T)
        with np.errstate(invalid="ignore", over="ignore"):
            ref = _ref_robust_average(P, w)
            got = W.robust_average(P, w)
        for x, y in zip(ref, got):
            assert _same(x, y)
        assert got[0].flags["C_CONTIGUOUS"]


def test_the_sensors_extremes_counted_are_argmin_and_argmax():
    """_first_min/_first_max: argmin/argmax across the sensors (the first extreme, the first
    NaN where there is one) and the min/max, ties, infinities and signed zeros included."""
    rng = np.random.default_rng(5)
    for C in (1, 2, 3, 4, 6):
        x = rng.integers(0, 4, size=(C, 50, 7)).astype(np.float32)
        x[rng.random(x.shape) < 0.1] = np.inf
        x[rng.random(x.shape) < 0.1] = -np.inf
        x[rng.random(x.shape) < 0.1] = -0.0
        x[rng.random(x.shape) < 0.05] = np.nan
        for fn, arg, ext in ((W._first_min, np.argmin, np.min), (W._first_max, np.argmax, np.max)):
            i, m = fn(x)
            assert _same(i, arg(x, axis=0)) and _same(m, ext(x, axis=0))
        y = x[:, :, 0].copy()
        y[np.isnan(y)] = 1.0                               # no NaN at all
        for fn, arg in ((W._first_min, np.argmin), (W._first_max, np.argmax)):
            assert _same(fn(y)[0], arg(y, axis=0))


def test_the_coordinate_major_norm_is_norm3_and_the_float32_einsum():
    """norm3_planes on (3, ...) planes: norm3 of the (..., 3) difference, which for float32
    is the einsum's norm bit for bit (the plain robust average used the einsum)."""
    rng = np.random.default_rng(8)
    a = rng.normal(size=(5000, 3)) * rng.choice([1e-4, 1.0, 1e3], size=(5000, 1))
    b = rng.normal(size=(5000, 3))
    a[3, 1], b[4, 0], a[5, 2] = np.nan, np.inf, -np.inf
    a, b = a.astype(np.float32), b.astype(np.float32)
    with np.errstate(invalid="ignore", over="ignore"):
        ref = norm3(a - b)
        assert _same(ref, _einsum_norm(a - b))
        assert _same(norm3_planes(np.ascontiguousarray(a.T), np.ascontiguousarray(b.T)), ref)


@pytest.mark.parametrize("workers", [1, 4])
def test_the_consensus_in_blocks_of_coordinate_planes_is_the_plain_one(monkeypatch, workers):
    """orientation._consensus in blocks of frames (made small: uneven blocks, a last one of
    a frame) and stretches side by side, coordinate-major inside: the plain version's
    flips (tests/core/test_fast_paths_late.py keeps it)."""
    import importlib
    from fusion import parallel
    from fusion.joints import KINECT_V1
    from tests.core.test_fast_paths_late import _consensus_reference, _motion
    O = importlib.import_module("fusion.engine.robust.orientation")
    monkeypatch.setattr(parallel, "WORKERS", workers)
    monkeypatch.setattr(O, "CONSENSUS_SPLIT", 60)
    rng = np.random.default_rng(31)
    js = KINECT_V1
    mi = np.asarray(js.mirror)
    L = int((mi != np.arange(len(mi))).sum())
    for C, T, rows in ((2, 50, 1 << 13), (3, 201, 7 * L), (4, 181, 30 * L)):
        monkeypatch.setattr(O, "CONSENSUS_ROWS", rows)
        J = len(js)
        base = _motion(rng, T=T)
        mirrored = rng.random((C, T)) < 0.3
        Pw = base[None] + 0.02 * rng.normal(size=(C, T, J, 3))
        Pw[mirrored] = Pw[mirrored][:, mi]
        flips = rng.random((C, T)) < 0.2
        valid = rng.random((C, T, J)) > 0.1
        Pw[~valid] = np.nan
        confident = rng.random((C, T)) > 0.3
        got = O._consensus(Pw, valid, js, mirrored ^ flips, confident)
        assert _same(got, _consensus_reference(Pw, valid, js, mirrored ^ flips, confident))


def _ref_resample(P, sample_us, out_us, fps: float, max_gap: float = 1.6):
    """The plain version. P (C, T, J, 3) positions of the nearest camera frame per output slot (NaN: none);
    sample_us (C, T) that frame's timestamp (-1 or NaN: none); out_us (T,) output times.
    Returns new (C, T, J, 3) positions."""
    P = np.asarray(P, np.float64)
    out = P.copy()
    C, T, J = P.shape[:3]
    period = 1e6 / fps
    tq = np.asarray(out_us, np.float64)

    def one(c):
        s = np.asarray(sample_us[c], np.float64)
        ok = np.isfinite(s) & (s >= 0)
        if ok.sum() < 2:
            return
        # each camera frame once, in time order; all joints share the frame times, so the
        # interpolation runs on the whole skeleton at once, and a joint missing in either
        # neighbouring frame (NaN) keeps its nearest frame's value
        ts, first = np.unique(s[ok], return_index=True)
        if ts.size < 2:
            return
        frame = np.flatnonzero(ok)[first]                           # (N,) of ts
        k = np.searchsorted(ts, tq, side="right")                   # ts[k-1] <= tq < ts[k]
        kk = np.clip(k, 1, ts.size - 1)
        t0, t1 = ts[kk - 1], ts[kk]
        use = (k > 0) & (k < ts.size) & (t1 - t0 <= max_gap * period)
        w = ((tq - t0) / np.maximum(t1 - t0, 1.0))[:, None, None]
        # P[c, frame][kk - 1] (1 - w) + P[c, frame][kk] w, with fewer take-long temporaries
        v = P[c, frame[kk - 1]]
        v *= 1 - w
        v += P[c, frame[kk]] * w                                    # (T, J, 3)
        good = use[:, None] & finite3(v) & finite3(P[c])
        np.copyto(out[c], v, where=good[..., None])
    # each camera into its own row: the cameras side by side
    for c in range(C):
        one(c)
    return out


def test_the_resampled_rows_written_once_are_the_copied_and_patched_ones():
    """resample writing each camera's row once (interpolated, then the nearest frame's value
    where it cannot be): the plain version's copy-then-patch bits, with missing and
    repeated timestamps, NaN joints, an infinity, and cameras with under two frames."""
    from fusion.engine.robust.resample import resample
    rng = np.random.default_rng(17)
    C, T, J, fps = 5, 240, 20, 30.0
    P = rng.normal(size=(C, T, J, 3))
    P[rng.random((C, T, J)) < 0.05] = np.nan
    P[1, 10, 2, 1] = np.inf
    out_us = np.arange(T) * 1e6 / fps
    sample = out_us[None] + rng.uniform(-16000, 16000, size=(C, T))
    sample[rng.random((C, T)) < 0.05] = -1
    sample[0, 50:70] = np.nan
    sample[2, 100:140] = sample[2, 99]                     # one frame held: repeated times
    sample[3, :-1] = -1                                     # one frame only: kept as it is
    sample[4, 60:80] = sample[4, 60:80] + 2e5              # out of order, gaps
    for s in (sample, np.full((C, T), -1.0)):
        assert _same(resample(P, s, out_us, fps), _ref_resample(P, s, out_us, fps))


def _ref_crossfade(w, frames):
    """The cross-fade with the distances by running max/min (the plain version)."""
    w = np.asarray(w)
    if frames <= 0 or w.shape[1] == 0:
        return w.copy()
    C, T, J = w.shape
    absent = w <= 0
    big = 10 * (T + frames + 1)
    idx = np.arange(T, dtype=np.int32 if big < 2 ** 31 else np.int64)[None, :, None]
    last = np.where(absent, idx, -big)
    np.maximum.accumulate(last, axis=1, out=last)
    np.subtract(idx, last, out=last)
    nxt = np.where(absent, idx, big)[:, ::-1]
    np.minimum.accumulate(nxt, axis=1, out=nxt)
    nxt = nxt[:, ::-1]
    nxt -= idx
    dist = np.minimum(last, nxt, out=last)
    ramp = np.clip(dist / np.float32(frames + 1.0), 0.0, 1.0).astype(w.dtype, copy=False)
    others = np.clip(w.sum(axis=0, keepdims=True) - w, 0.0, 1.0)
    return w * np.maximum(ramp, (1.0 - others).astype(w.dtype, copy=False))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_crossfade_ramp_by_dilation_is_the_running_distance_one(dtype):
    """crossfade's ramp grown by dilating the absences (up to DILATE_FRAMES): the running
    max/min distances' bits, with absences at the ends, everywhere and nowhere, short and
    long ramps, a non-integer ramp length and the long-ramp path."""
    rng = np.random.default_rng(23)
    C, T, J = 3, 120, 6
    w = rng.random((C, T, J)).astype(dtype)
    w[rng.random((C, T, J)) < 0.15] = 0
    w[0, :, 0] = 0                                          # absent everywhere
    w[1, :, 1] = np.abs(w[1, :, 1]) + 0.1                   # nowhere
    w[2, :3, 2] = 0
    w[2, -2:, 2] = 0                                        # at the ends
    w[:, 40:90, 3] = rng.random((C, 50)) + 0.5              # long runs
    w[1, 60, 4] = -0.0
    for frames in (0, 1, 2, 5, 7, 16, 17, 40, 2.5, 200):
        assert _same(W.crossfade(w, frames), _ref_crossfade(w, frames)), frames
    assert _same(W.crossfade(w[:, :1], 5), _ref_crossfade(w[:, :1], 5))


def test_the_two_leg_nanmean_is_numpys():
    """orientation._nanmean2: np.nanmean over the stack of the two legs' vectors, bit for
    bit, with one or both NaN, infinities and signed zeros."""
    import importlib
    import warnings
    O = importlib.import_module("fusion.engine.robust.orientation")
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(2, 3, 200, 3))
    a[rng.random(a.shape) < 0.2] = np.nan
    b[rng.random(b.shape) < 0.2] = np.nan
    a[0, :5], b[0, :5] = np.nan, np.nan
    a[1, 5], b[1, 6], a[2, 7], b[2, 7] = np.inf, -np.inf, -0.0, np.nan
    b[1, 8], a[1, 9], b[1, 9] = -0.0, -0.0, 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref = np.nanmean(np.stack([a, b]), axis=0)
    assert _same(O._nanmean2(a, b), ref)


def _ref_sensor_weights(R, O, D, F, *, mirrored=None, registration_mm=None,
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



def test_the_sensor_weights_in_blocks_are_the_one_piece_ones(monkeypatch):
    """sensor_weights in blocks of frames (BLOCK made small): the one-piece version's bits,
    with every kind of mirrored factor (none, one, per sensor, per joint-frame), a
    registration residual or none, NaN terms and strided (joint-sliced) inputs."""
    monkeypatch.setattr(W, "BLOCK", 3 * 4 * 7)
    rng = np.random.default_rng(6)
    C, T, J = 3, 53, 8
    terms = []
    for _ in range(4):
        x = rng.uniform(-0.2, 1.2, size=(C, T, J + 2))
        x[rng.random(x.shape) < 0.1] = np.nan
        terms.append(x[:, :, 1:-1])                            # strided, float64
    terms[1] = terms[1].astype(np.float32)
    terms[2][0, 3, 2] = np.inf
    mirrored = rng.random((C, T)) < 0.4
    for mw in (0.5, np.array([0.2, 0.5, 0.9]), rng.random((C, T, J)).astype(np.float32)):
        for mir in (None, mirrored):
            for reg in (None, np.array([10.0, np.nan, 80.0])):
                kw = dict(mirrored=mir, registration_mm=reg, mirrored_weight=mw)
                assert _same(W.sensor_weights(*terms, **kw), _ref_sensor_weights(*terms, **kw))


def test_the_horizontal_part_one_coordinate_at_a_time_is_the_broadcast_one():
    """orientation._horizontal: v - (v . up) up, the broadcast expression's bits, on the
    shapes the stage uses (short and take-long rows, NaN rows)."""
    import importlib
    from fusion.blas import ROWS, rows_dot
    O = importlib.import_module("fusion.engine.robust.orientation")
    rng = np.random.default_rng(14)
    up = rng.normal(size=3)
    up /= np.linalg.norm(up)
    for shape in ((3,), (5, 3), (4, ROWS + 7, 3), (2, 0, 3)):
        v = rng.normal(size=shape)
        if v.ndim > 1 and v.shape[-2] > 3:
            v[..., 2, :] = np.nan
        assert _same(O._horizontal(v, up), v - rows_dot(v, up)[..., None] * up)


def test_the_bootstrap_products_in_blocks_of_rows_are_the_one_product():
    """backviews._boot: the bootstrap counts' products in blocks of rows (OpenBLAS kept on
    the calling thread) give the one product's bits, vectors and matrices, a last block of
    one row folded into the one before."""
    from fusion.engine.robust import backviews as BV
    rng = np.random.default_rng(2)
    for n, m in ((200, 60), (200, 120), (200, 7), (64, 60), (65, 30), (129, 7), (201, 33),
                 (3, 5)):
        counts = rng.multinomial(m, np.full(m, 1.0 / m), size=n).astype(np.int64)
        for x in (rng.normal(size=m), rng.normal(size=(m, 20)), rng.random((m, 1))):
            assert _same(BV._boot(counts, x), counts @ x)
