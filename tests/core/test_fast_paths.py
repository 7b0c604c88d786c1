"""The re-fuse's faster paths compute exactly what the plain numpy they replace computes.

Each fast path (one gather instead of copy-and-swap, in-place blends, threads for the
sensor pairs and per-sensor work, ray lengths computed once) is checked bit for bit
against the straightforward version, kept here as the reference."""
import numpy as np
import pytest

from fusion import parallel
from fusion.engine.geometry import apply_transforms
from fusion.engine.pairwise import fit_pair, ray_norms, unbias
from fusion.engine.robust.orientation import relabel
from fusion.engine.robust.resample import resample
from fusion.rigid import finite3


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _rotations(rng, n):
    return np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(n)])


def test_apply_transforms_is_the_batched_einsum():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(3, 40, 7, 3))
    P[0, 3, 2] = np.nan
    W = np.tile(np.eye(4), (3, 1, 1))
    W[:, :3, :3] = _rotations(rng, 3)
    W[:, :3, 3] = rng.normal(size=(3, 3))
    ref = np.einsum("cab,ctjb->ctja", W[:, :3, :3], P) + W[:, None, None, :3, 3]
    assert _same(apply_transforms(W, P), ref)
    Wt = np.repeat(W[:, None], 40, axis=1)
    Wt[:, :, :3, 3] += rng.normal(size=(3, 40, 3)) * 0.01
    ref = np.einsum("ctab,ctjb->ctja", Wt[..., :3, :3], P) + Wt[:, :, None, :3, 3]
    assert _same(apply_transforms(Wt, P), ref)


def _relabel_reference(P, mask, mirror, *arrays):
    out = []
    for a in (P,) + arrays:
        b = a.copy()
        if mask.any():
            b[mask] = a[mask][:, mirror]
        out.append(b)
    return out[0] if not arrays else tuple(out)


@pytest.mark.parametrize("share", [0.0, 0.3, 1.0])
def test_relabel_is_copy_and_swap(share):
    rng = np.random.default_rng(1)
    mirror = np.array([0, 2, 1, 4, 3, 5])
    P = rng.normal(size=(3, 30, 6, 3))
    v = rng.random((3, 30, 6)) > 0.2
    s = rng.integers(0, 3, (3, 30, 6)).astype(np.int8)
    f = rng.random((3, 30, 6)).astype(np.float32)
    mask = rng.random((3, 30)) < share
    got = relabel(P, mask, mirror, v, s, f)
    ref = _relabel_reference(P, mask, mirror, v, s, f)
    assert all(_same(g, r) for g, r in zip(got, ref))
    assert _same(relabel(P, mask, mirror), _relabel_reference(P, mask, mirror))


def _resample_reference(P, sample_us, out_us, fps, max_gap=1.6):
    out = P.copy()
    period = 1e6 / fps
    tq = np.asarray(out_us, np.float64)
    for c in range(P.shape[0]):
        s = np.asarray(sample_us[c], np.float64)
        ok = np.isfinite(s) & (s >= 0)
        ts, first = np.unique(s[ok], return_index=True)
        Pc = P[c, np.flatnonzero(ok)[first]]
        k = np.searchsorted(ts, tq, side="right")
        kk = np.clip(k, 1, ts.size - 1)
        t0, t1 = ts[kk - 1], ts[kk]
        use = (k > 0) & (k < ts.size) & (t1 - t0 <= max_gap * period)
        w = ((tq - t0) / np.maximum(t1 - t0, 1.0))[:, None, None]
        v = Pc[kk - 1] * (1 - w) + Pc[kk] * w
        good = use[:, None] & np.isfinite(v).all(-1) & np.isfinite(P[c]).all(-1)
        out[c][good] = v[good]
    return out


def test_resample_is_the_plain_blend():
    rng = np.random.default_rng(2)
    T, fps = 60, 30.0
    out_us = np.arange(T) * 1e6 / fps
    sample = out_us[None] + rng.uniform(-15000, 15000, (2, T))
    sample[0, 10:14] = -1                                   # frames missing
    sample[1, 40] = sample[1, 39]                           # a frame used twice
    P = rng.normal(size=(2, T, 5, 3))
    P[1, 20, 3] = np.nan
    assert _same(resample(P, sample, out_us, fps), _resample_reference(P, sample, out_us, fps))


def test_unbias_with_known_ray_lengths():
    rng = np.random.default_rng(3)
    P = rng.normal(size=(50, 6, 3))
    P[4, 2] = 0.0                                           # a masked (zeroed) point
    P[7, 1] = np.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.linalg.norm(P, axis=-1, keepdims=True)
        ref = P + 0.03 * P / np.where(n > 1e-9, n, np.nan)
    assert _same(unbias(P, 0.03), ref)
    assert _same(unbias(P, 0.03, ray_norms(P)), ref)
    assert unbias(P, 0.0) is P
    assert _same(finite3(P), np.isfinite(P).all(-1))


def test_thread_map_keeps_order_and_raises():
    assert parallel.thread_map(lambda x: x * x, range(7)) == [x * x for x in range(7)]

    def bad(x):
        if x == 3:
            raise ValueError("job 3")
        return x
    with pytest.raises(ValueError, match="job 3"):
        parallel.thread_map(bad, range(6))


def _serial_and_threaded(tmp_path, monkeypatch, seed):
    """A simulated 4-sensor take's robust fusion (sigma/rho changed) computed from its
    evidence on one thread and on four, each from a copy without the evidence's cache."""
    from fusion.engine import core
    from fusion.params import FusionParams
    from fusion.readers import load_take
    from fusion.sim import simulate
    simulate(str(tmp_path), "walk360", sensors=4, frames=120, seed=seed, depth=False,
             color=False)
    ev = core.fuse(load_take(str(tmp_path))).evidence

    def run(n):
        monkeypatch.setattr(parallel, "WORKERS", n)
        e = type(ev).__new__(type(ev))
        e.__dict__.update({k: v for k, v in ev.__dict__.items() if k != "_robust_cache"})
        return core.compute(e, FusionParams(method="robust", sigma=1.3, rho=2.2))
    return run(1), run(4)


def test_fusion_on_threads_is_the_serial_one(tmp_path, monkeypatch):
    """The sensor graph's pairs and the per-sensor transforms on a pool of threads: the
    fused take, its registration and quality figures are the serial run's, bit for bit."""
    a, b = _serial_and_threaded(tmp_path, monkeypatch, seed=7)
    assert _same(a.positions, b.positions) and _same(a.world_from_camera, b.world_from_camera)
    assert a.residuals_mm == b.residuals_mm and a.registration_info == b.registration_info
    for k in a.quality:
        assert _same(a.quality[k], b.quality[k]), k


def test_a_pair_fit_is_unchanged_by_its_faster_steps():
    """fit_pair on a synthetic rig: the fit recovers the pose (the fast paths keep it
    working; the bit-level equality with the old code is checked on whole takes by
    test_refuse_cache's fresh-vs-cached chains)."""
    rng = np.random.default_rng(5)
    T, J = 200, 8
    Pa = rng.normal(size=(T, J, 3)) * 0.3 + [0, 0, 3]
    R = _rotations(rng, 1)[0]
    t = np.array([0.5, 0.1, -0.2])
    Pb = (Pa - t) @ R                                       # a = R b + t
    mirror = np.arange(J)
    f = fit_pair(Pa, Pb, mirror=mirror, bias=False)
    assert np.allclose(f.R, R, atol=1e-9) and np.allclose(f.t, t, atol=1e-9)


def _crossfade_reference(w, frames):
    C, T, J = w.shape
    absent = w <= 0
    idx = np.arange(T)[None, :, None]
    big = 10 * (T + frames + 1)
    last = np.maximum.accumulate(np.where(absent, idx, -big), axis=1)
    nxt = np.minimum.accumulate(np.where(absent, idx, big)[:, ::-1], axis=1)[:, ::-1]
    dist = np.minimum(idx - last, nxt - idx)
    ramp = np.clip(dist / np.float32(frames + 1.0), 0.0, 1.0).astype(w.dtype, copy=False)
    others = np.clip(w.sum(axis=0, keepdims=True) - w, 0.0, 1.0)
    return w * np.maximum(ramp, (1.0 - others).astype(w.dtype, copy=False))


@pytest.mark.parametrize("frames", [1, 3, 8])
def test_crossfade_is_the_plain_ramp(frames):
    from fusion.engine.robust.weighted import crossfade
    rng = np.random.default_rng(frames)
    w = (rng.random((4, 300, 5)) * (rng.random((4, 300, 5)) > 0.2)).astype(np.float32)
    w[1, :, 2] = 0                                          # never seen
    w[2, :40] = 0                                           # starts late
    assert _same(crossfade(w, frames), _crossfade_reference(w, frames))


@pytest.mark.parametrize("n, channels", [(1000, 60), (4097, 7), (18432, 3)])
def test_fft_along_the_last_axis_of_the_transpose_is_along_axis_0(n, channels):
    """What filters.filtfilt relies on: each channel's (inverse) transform is the same
    numbers whichever axis the channels lie along."""
    rng = np.random.default_rng(n)
    R = rng.normal(size=(n - 40, channels))
    a = np.fft.rfft(R, n, axis=0)
    b = np.fft.rfft(np.ascontiguousarray(R.T), n, axis=-1)
    assert _same(a, np.ascontiguousarray(b.T))
    g = rng.random(a.shape[0])
    assert _same(np.fft.irfft(a * g[:, None], n, axis=0),
                 np.ascontiguousarray(np.fft.irfft(b * g[None], n, axis=-1).T))


def test_the_average_casts_positions_as_nan_to_num_did():
    rng = np.random.default_rng(9)
    P = rng.normal(size=(50, 3))
    P[3, 1], P[5, 0], P[6, 2] = np.nan, np.inf, -np.inf
    P0 = P.astype(np.float32)
    np.copyto(P0, np.float32(0), where=np.isnan(P0))
    with np.errstate(over="ignore"):                        # the old path's cast of 1.8e308
        ref = np.nan_to_num(P).astype(np.float32)
    assert _same(P0, ref)


def test_long_take_stages_split_over_frames_are_the_one_piece_ones(tmp_path, monkeypatch):
    """The robust average on stretches of frames (robust.pipeline.SPLIT_FRAMES, made small
    here so a short take splits into three) and the quality's parts side by side: the
    average, the fused take and its quality figures are the one-piece serial run's, bit for
    bit, NaNs and unused sensors included."""
    from fusion.engine.robust import pipeline
    from fusion.engine.robust.weighted import robust_average
    monkeypatch.setattr(pipeline, "SPLIT_FRAMES", 40)
    rng = np.random.default_rng(3)
    P = rng.normal(size=(4, 130, 20, 3))
    P[1, 5:60, 3] = np.nan
    w = rng.random((4, 130, 20)).astype(np.float32)
    w[2, 20:90] = 0
    monkeypatch.setattr(parallel, "WORKERS", 4)
    assert len(pipeline._frame_parts(130)) == 3
    for x, y in zip(pipeline._robust_average(P, w, scale_m=0.05, reject_m=0.15),
                    robust_average(P, w, scale_m=0.05, reject_m=0.15)):
        assert x.shape == y.shape and _same(x, y)
    a, b = _serial_and_threaded(tmp_path, monkeypatch, seed=8)
    assert _same(a.positions, b.positions) and np.array_equal(a.source, b.source)
    assert np.array_equal(a.contact, b.contact)
    for k in a.quality:
        assert _same(a.quality[k], b.quality[k]), k
