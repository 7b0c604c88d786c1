"""The clock scan's vectorised pieces against plain one-at-a-time references: the batched
consensus rigid fit (``rigid_loss`` / ``_ResidualScan``), the fits from point sums, the row
counts from joint bits, the shared per-frame loss of the drift windows, the cached spectra
of the lag correlation and the continuous correlation. Each must give what the plain
computation gives (to rounding), so the clock estimates do not move."""
import numpy as np
import pytest

from fusion import rigid
from fusion.engine import clocks as K
from fusion.engine import registration as G_
from fusion.joints import get_joint_set
from tests.core.clock_actor import actor_motion, drifting_pair, sensor_view

JS = get_joint_set("kinect_v1")
FPS = 30.0
PERIOD = 1e6 / FPS
CAP = K.RESIDUAL_CAP_M


# ------------------------------------------------- plain references (one fit at a time)

def _consensus_ref(src, dst, fid, n_frames, hypotheses, inlier_m=K.CONSENSUS_INLIER_M):
    counts = np.bincount(fid, minlength=n_frames)
    cand = np.flatnonzero(counts >= 6)
    if cand.size == 0:
        return G_.kabsch(src, dst)
    if cand.size > hypotheses:
        cand = cand[np.linspace(0, cand.size - 1, hypotheses).astype(int)]
    best, best_n = None, -1
    for f in cand:
        R, t, _ = rigid.kabsch(src[fid == f], dst[fid == f])
        near = np.linalg.norm(src @ R.T + t - dst, axis=1) < inlier_m
        agree = np.bincount(fid, weights=near.astype(float), minlength=n_frames) > counts / 2
        if agree.sum() > best_n:
            best, best_n = agree, agree.sum()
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


def _rigid_loss_ref(Pa, Qa, mirror=None, frames=K.MAX_REFINE_FRAMES, expected_b=None,
                    swap=None, hypotheses=K.CONSENSUS_HYPOTHESES):
    Q = Qa if mirror is None else Qa[:, mirror]
    both = np.isfinite(Pa).all(-1) & np.isfinite(Q).all(-1)
    rows = np.flatnonzero(both.sum(1) >= 6)
    if rows.size < 3:
        return np.nan, None
    expect = (min(int((np.isfinite(Pa).all(-1).sum(1) >= 6).sum()), int(expected_b))
              if expected_b is not None else rows.size)
    missing = max(expect - rows.size, 0) / max(expect, 1)
    if rows.size > frames:
        rows = rows[np.linspace(0, rows.size - 1, frames).astype(int)]
    m = both[rows]
    src, dst = Q[rows][m], Pa[rows][m]
    fid = np.broadcast_to(np.arange(rows.size)[:, None], m.shape)[m]
    fit = _consensus_ref(src, dst, fid, rows.size, hypotheses)
    if fit is None:
        return np.nan, None
    R, t = fit
    if swap is None:
        loss = float(np.mean(np.minimum(np.linalg.norm(src @ R.T + t - dst, axis=1), CAP)))
    else:
        X = Q[rows] @ R.T + t
        d1 = np.minimum(np.linalg.norm(X - Pa[rows], axis=-1), CAP)
        d2 = np.minimum(np.linalg.norm(X[:, swap] - Pa[rows], axis=-1), CAP)
        with np.errstate(invalid="ignore"):
            m1 = np.nanmean(d1, 1)
            m2 = np.nanmean(d2, 1)
        n = np.isfinite(d1).sum(1)
        mm = np.fmin(m1, m2)
        f = np.isfinite(mm) & (n > 0)
        loss = float(np.sum(mm[f] * n[f]) / max(n[f].sum(), 1))
    return loss * (1 - missing) + CAP * missing, (R, t)


def _pair(n=240, offset_s=0.23, mirror=False, seed=3, holes=0.15):
    """Two sensors' views of one actor, b's clock shifted, some joints missing."""
    f = actor_motion(n / FPS + 2, seed=seed)
    ta = np.arange(n) / FPS
    tb_true = ta + 0.4
    Pa, sa = sensor_view(f, ta, 1e6 + ta * 1e6, 1)
    Pb, sb = sensor_view(f, tb_true, 1e6 + (tb_true + offset_s) * 1e6, 2, mirror=mirror)
    rng = np.random.default_rng(seed)
    Pa[rng.random(Pa.shape[:2]) < holes] = np.nan
    Pb[rng.random(Pb.shape[:2]) < holes] = np.nan
    Pb[40:55] = np.nan                                  # a lost stretch
    return Pa, sa, Pb, sb


# ---------------------------------------------------------------------------- tests

@pytest.mark.parametrize("mirror_b", [False, True])
def test_batched_rigid_loss_is_the_plain_one(mirror_b):
    Pa, sa, Pb, sb = _pair(mirror=mirror_b)
    mirror = np.asarray(JS.mirror)
    for off in (-0.4e6, -0.23e6 + 0.3 * PERIOD, 0.0, 0.5e6):
        Q = K._b_on_a(Pb, sb, sa, off, 0.0, 0.0, 1.6 * PERIOD)
        for mi in (None, mirror):
            for kw in (dict(), dict(expected_b=200, swap=mirror),
                       dict(frames=60, hypotheses=12, swap=mirror)):
                want, wpose = _rigid_loss_ref(Pa, Q, mi, **kw)
                got, gpose = K.rigid_loss(Pa, Q, mi, **kw)
                assert got == pytest.approx(want, abs=1e-12), (off, mi is None, kw)
                np.testing.assert_allclose(gpose[0], wpose[0], atol=1e-10)
                np.testing.assert_allclose(gpose[1], wpose[1], atol=1e-10)


def test_scan_batches_are_single_fits():
    """_ResidualScan's batches (trial offsets fitted together, rows counted on joint bits)
    give each offset what rigid_loss on b resampled onto a's times gives."""
    Pa, sa, Pb, sb = _pair(mirror=True)
    mirror = np.asarray(JS.mirror)
    scan = K._ResidualScan(Pa, sa, Pb, sb, JS, PERIOD)
    nb = int((np.isfinite(Pb).all(-1).sum(1) >= 6).sum())
    offs = -0.23e6 + np.arange(-6, 7, 3) * PERIOD + 1234.0
    quick = scan.quick_many(offs)
    free = scan.loss_free_many(offs)
    for o, q, fr in zip(offs, quick, free):
        Q = K._b_on_a(Pb, sb, sa, o, 0.0, 0.0, 1.6 * PERIOD)
        kw = dict(expected_b=nb, swap=mirror)
        ref_q = min(_rigid_loss_ref(Pa, Q, None, frames=60, hypotheses=12, **kw)[0],
                    _rigid_loss_ref(Pa, Q, mirror, frames=60, hypotheses=12, **kw)[0])
        ref_f = min(_rigid_loss_ref(Pa, Q, None, **kw)[0],
                    _rigid_loss_ref(Pa, Q, mirror, **kw)[0])
        assert q == pytest.approx(ref_q, abs=1e-12)
        assert fr == pytest.approx(ref_f, abs=1e-12)
    # a drifting clock resamples the same way
    Q = K._b_on_a(Pb, sb, sa, offs[1], 1e-3, 2e6, 1.6 * PERIOD)
    ref = min(_rigid_loss_ref(Pa, Q, None, expected_b=nb, swap=mirror)[0],
              _rigid_loss_ref(Pa, Q, mirror, expected_b=nb, swap=mirror)[0])
    assert scan.loss_free(offs[1], 1e-3, 2e6) == pytest.approx(ref, abs=1e-12)


def test_window_losses_share_one_pass_per_offset():
    Pa, sa, Pb, sb = _pair()
    scan = K._ResidualScan(Pa, sa, Pb, sb, JS, PERIOD)
    scan.loss(-0.23e6)
    R, t = scan.pose
    for off in (-0.23e6, -0.23e6 + 0.7 * PERIOD):
        for sel in (np.arange(30, 150), np.arange(100, 240), np.arange(240)):
            Q = K._b_on_a(Pb, sb, sa[sel], off, 0.0, 0.0, 1.6 * PERIOD)
            if scan.mirrored:
                Q = Q[:, scan.mirror]
            m, n = K._frame_loss(Pa[sel], Q, R, t, scan.swap)
            f = np.isfinite(m) & (n > 0)
            want = np.sum(m[f] * n[f]) / n[f].sum()
            assert scan.window_loss(off, sel) == pytest.approx(want, rel=1e-12)
    # a new pose: the shared per-frame losses are not reused
    scan.pose = None
    assert not np.isfinite(scan.window_loss(-0.23e6, np.arange(240)))


def test_fits_from_point_sums_are_kabsch():
    rng = np.random.default_rng(4)
    S, D, M = rng.normal(0, 1, (6, 30, 3)), np.empty((6, 30, 3)), rng.random((6, 30)) > 0.3
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    D[:] = (S @ q.T) * np.sign(np.linalg.det(q)) + [1.0, 2.0, 3.0]
    D += rng.normal(0, 0.01, D.shape)
    S[1, :, 2] = 0.5 * S[1, :, 0]                       # coplanar: still a rotation
    S[2] = S[2, :1] + np.linspace(0, 1, 30)[:, None] * [1.0, 2.0, 0.5]   # collinear
    M[3, 2:] = False                                    # two points
    G = rigid.point_sums(np.where(M[..., None], S, 0.0), np.where(M[..., None], D, 0.0))
    R, t, ok = rigid.kabsch_from_sums(G.sum(-1), M.sum(1).astype(float))
    for k in range(6):
        assert ok[k] == (not rigid.degenerate(S[k][M[k]])), k
        if ok[k]:
            R0, t0, _ = rigid.kabsch(S[k][M[k]], D[k][M[k]])
            np.testing.assert_allclose(R[k], R0, atol=1e-9)
            np.testing.assert_allclose(t[k], t0, atol=1e-9)


def test_joint_bits_count_the_joints():
    rng = np.random.default_rng(5)
    for J in (20, 25, 32):
        fin = rng.random((50, J)) > 0.4
        np.testing.assert_array_equal(K._popcount(K._joint_bits(fin)), fin.sum(1))
        a, b = K._joint_bits(fin[:25]), K._joint_bits(fin[25:])
        np.testing.assert_array_equal(K._popcount(a & b), (fin[:25] & fin[25:]).sum(1))


def _xcorr_ref(a, b, nfft):
    return np.fft.irfft(np.fft.rfft(a, nfft, axis=0) * np.conj(np.fft.rfft(b, nfft, axis=0)),
                        nfft, axis=0)


def test_lag_scores_from_cached_spectra():
    rng = np.random.default_rng(6)
    Xa, Xb = rng.normal(size=(120, 7)), rng.normal(size=(90, 7))
    Xa[rng.random(Xa.shape) < 0.1] = np.nan
    Xb[rng.random(Xb.shape) < 0.1] = np.nan
    cache = {}
    lags, r, n = K.lag_scores(Xa, Xb, 15, cache)
    lags2, r2, n2 = K.lag_scores(Xa, Xb, 15, cache)     # from the cache
    np.testing.assert_array_equal(r, r2)
    # the plain computation, lag by lag
    for L in (-80, -3, 0, 11, 100):
        i = int(np.flatnonzero(lags == L)[0])
        a = Xa[max(L, 0):][:len(Xb) - max(-L, 0)]
        bb = Xb[max(-L, 0):][:len(a)]
        ok = np.isfinite(a) & np.isfinite(bb)
        cov = va = vb = 0.0
        for k in range(7):
            x, y = a[ok[:, k], k], bb[ok[:, k], k]
            if ok[:, k].sum() < 15:
                continue
            x, y = x - x.mean(), y - y.mean()
            cov, va, vb = cov + x @ y, va + x @ x, vb + y @ y
        if ok.sum(0).max() >= 15:
            assert r[i] == pytest.approx(cov / np.sqrt(va * vb), abs=1e-9), L
            assert n[i] == ok.sum(0).max()


def test_continuous_scores_are_the_per_channel_correlation():
    rng = np.random.default_rng(7)
    ta = np.arange(100) * PERIOD
    tb = np.arange(100) * PERIOD + 0.3 * PERIOD
    Xa, Xb = rng.normal(size=(100, 5)), rng.normal(size=(100, 5))
    Xa[rng.random(Xa.shape) < 0.1] = np.nan
    Xb[rng.random(Xb.shape) < 0.1] = np.nan
    offs = np.array([-2.5, 0.0, 0.4, 3.0]) * PERIOD
    r, over = K.continuous_scores(Xa, ta, Xb, tb, offs, 1.6 * PERIOD, 20)
    for o, ri, ni in zip(offs, r, over):
        Yb = K._interp_rows(Xb, tb, ta - o, 1.6 * PERIOD)
        ok = np.isfinite(Xa) & np.isfinite(Yb)
        cov = va = vb = 0.0
        for k in range(5):
            if ok[:, k].sum() < 20:
                continue
            x, y = Xa[ok[:, k], k], Yb[ok[:, k], k]
            x, y = x - x.mean(), y - y.mean()
            cov, va, vb = cov + x @ y, va + x @ x, vb + y @ y
        assert ri == pytest.approx(cov / np.sqrt(va * vb), abs=1e-12)
        assert ni == ok.sum(0).max()


def test_take_estimate_does_not_depend_on_the_shared_cache():
    """The per-take cache (signals, spectra) changes nothing: a pair estimated alone gives
    the same offset as inside estimate_clocks' loop."""
    Pa, sa, Pb, sb = _pair(n=300, offset_s=0.37)
    e1 = K.estimate_pair(Pa, sa, Pb, sb, JS, FPS, max_offset_s=2)
    cache = {}
    K.estimate_pair(Pa, sa, Pb, sb, JS, FPS, max_offset_s=2, cache=cache, drift=False)
    e2 = K.estimate_pair(Pa, sa, Pb, sb, JS, FPS, max_offset_s=2, cache=cache)
    assert e1.offset_us == e2.offset_us and e1.residual_m == e2.residual_m
    assert abs(e1.offset_us / 1e6 + 0.37) < 0.25 / FPS


@pytest.mark.slow
def test_long_take_scores_every_kth_frame_as_accurately(monkeypatch):
    """A 4-minute pair with a -1000 ppm clock: the fixed-pose step and the drift windows on
    every 4th frame (MAX_POSED_FRAMES below the take) find the offset and drift the
    all-frames scan finds, and the truth."""
    Pa, sa, Pb, sb, tb_true = drifting_pair(250, 11, 7200, FPS)
    out = {}
    for cap in (10 ** 9, 1800):
        monkeypatch.setattr(K, "MAX_POSED_FRAMES", cap)
        out[cap] = K.estimate_pair(Pa, sa, Pb, sb, JS, FPS, max_offset_s=3)
    full, every4 = out[10 ** 9], out[1800]
    assert min(every4.stages["drift_windows"], full.stages["drift_windows"]) >= 20
    assert abs(every4.drift - full.drift) * 1e6 < 20, (every4.drift, full.drift)
    assert abs(every4.offset_us - full.offset_us) < 0.1 * PERIOD
    for e in (full, every4):
        assert abs(e.drift * 1e6 - 1000) < 50
        clk = K.Clock(offset_s=e.offset_us / 1e6, drift=e.drift, ref_us=int(e.ref_us))
        assert np.abs(clk.to_take_us(sb) - (1e6 + tb_true * 1e6)).max() < 0.25 * PERIOD


@pytest.mark.parametrize("na,nb,within", [(300, 280, (-20, 35)), (200, 260, (-250, -200)),
                                          (260, 200, (150, 259)), (50, 60, (-100, 100))])
def test_lag_scores_within_a_range_are_the_full_ones(na, nb, within):
    """Scoring only the lags a largest offset allows gives what scoring every lag gives
    there."""
    rng = np.random.default_rng(na + nb)
    Xa, Xb = rng.normal(size=(na, 6)), rng.normal(size=(nb, 6))
    Xa[rng.random(Xa.shape) < 0.1] = np.nan
    Xb[rng.random(Xb.shape) < 0.1] = np.nan
    lags, r, n = K.lag_scores(Xa, Xb, 12)
    lags2, r2, n2 = K.lag_scores(Xa, Xb, 12, within=within)
    np.testing.assert_array_equal(lags, lags2)
    inside = (lags >= within[0]) & (lags <= within[1])
    np.testing.assert_array_equal(r2[inside], r[inside])
    np.testing.assert_array_equal(n2[inside], n[inside])
    assert np.isnan(r2[~inside]).all() and (n2[~inside] == 0).all()


def test_batch_parts_and_blocks_give_the_numbers_of_one_batch(monkeypatch):
    """_batch_losses splits a large batch into parts (CONSENSUS_CHUNK fits) and
    _near_counts its products into blocks (NEAR_BLOCK): every fit is computed on its own,
    on the same padded rows, so any split gives exactly (bit for bit) one batch's losses."""
    Pa, sa, Pb, sb = _pair(mirror=True)
    offs = -0.23e6 + np.arange(-30, 31, 3) * PERIOD + 77.0

    def scan_all():
        s = K._ResidualScan(Pa, sa, Pb, sb, JS, PERIOD)
        return (s.quick_many(offs), s.quick_many(offs, 30), s.loss_free_many(offs[:7]),
                s.loss_many(offs[3:9]))

    monkeypatch.setattr(K, "CONSENSUS_CHUNK", 10 ** 9)
    monkeypatch.setattr(K, "NEAR_BLOCK", 10 ** 9)
    want = scan_all()
    assert np.isfinite(want[0]).sum() > 10
    for chunk, block in ((1, 1), (7, 1 << 12), (48, 1 << 16)):
        monkeypatch.setattr(K, "CONSENSUS_CHUNK", chunk)
        monkeypatch.setattr(K, "NEAR_BLOCK", block)
        for g, w in zip(scan_all(), want):
            np.testing.assert_array_equal(g, w)


def test_packed_items_are_the_listed_ones():
    """The scan's packed items (_Packed from _ResidualScan._items) and the same items
    listed one by one (rigid_loss's input form) fit to the same losses and poses."""
    Pa, sa, Pb, sb = _pair(mirror=True)
    scan = K._ResidualScan(Pa, sa, Pb, sb, JS, PERIOD)
    offs = -0.23e6 + np.arange(-9, 10, 3) * PERIOD
    pk = scan._items(offs, 0.0, 0.0, (False, True), 60)
    at = np.concatenate([[0], np.cumsum(pk.lens)])
    listed = [None] * pk.n
    for j, i in enumerate(pk.live):
        s = slice(at[j], at[j + 1])
        listed[i] = (pk.Q[s], pk.P[s], pk.FQ[s], pk.FP[s], pk.missing[j])
    a, pa = K._batch_losses(pk, 12, scan.swap)
    b, pb = K._batch_losses(listed, 12, scan.swap)
    np.testing.assert_array_equal(a, b)
    for x, y in zip(pa, pb):
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x[0], y[0])
            np.testing.assert_array_equal(x[1], y[1])
    # a long take's offsets in chunks (BATCH_ELEMENTS): joined packs, one batch
    joined = K._Packed.join([scan._items(offs[:3], 0.0, 0.0, (False, True), 60),
                             scan._items(offs[3:], 0.0, 0.0, (False, True), 60)])
    np.testing.assert_array_equal(K._batch_losses(joined, 12, scan.swap)[0], a)


def test_kept_buffer_gives_the_numbers_of_new_arrays():
    """Inside ``_kept`` the fits' point sums reuse one buffer (grown when a batch needs
    more, reused by smaller ones): every scan gives bit for bit what new arrays give, and
    the buffer is dropped when the outermost ``with`` (estimate_clocks') ends."""
    Pa, sa, Pb, sb = _pair(mirror=True)
    offs = -0.23e6 + np.arange(-30, 31, 3) * PERIOD + 77.0

    def scan_all():
        s = K._ResidualScan(Pa, sa, Pb, sb, JS, PERIOD)
        # small batches, a large one, small ones again (reused, then grown buffers)
        return (s.quick_many(offs[:2], 30), s.loss_free_many(offs[:7]),
                s.quick_many(offs), s.quick_many(offs[:3], 30), s.loss_many(offs[3:9]))

    assert K._scratch.depth == 0 and K._scratch.buf is None
    want = scan_all()
    with K._kept():
        with K._kept():
            got = scan_all()
            assert K._scratch.buf is not None
        assert K._scratch.buf is not None            # kept until the outermost ends
        got2 = scan_all()
    assert K._scratch.depth == 0 and K._scratch.buf is None
    for g, g2, w in zip(got, got2, want):
        np.testing.assert_array_equal(g, w)
        np.testing.assert_array_equal(g2, w)
    # a failing stage drops it too
    with pytest.raises(RuntimeError):
        with K._kept():
            scan_all()
            raise RuntimeError("stop")
    assert K._scratch.depth == 0 and K._scratch.buf is None


def test_estimate_clocks_keeps_the_buffer_for_its_scans_only(monkeypatch):
    """estimate_clocks runs its scans inside ``_kept`` and leaves no buffer behind."""
    seen = []
    orig = K._consensus_batch

    def spy(*a, **k):
        seen.append(K._scratch.depth)
        return orig(*a, **k)

    monkeypatch.setattr(K, "_consensus_batch", spy)
    from fusion.sim import simulate
    from fusion.readers import load_take
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        simulate(d, "walk360", sensors=2, seed=4, frames=90, force=True, depth=False,
                 color=False)
        res = K.estimate_clocks(load_take(d))
    assert seen and all(s == 1 for s in seen)
    assert K._scratch.depth == 0 and K._scratch.buf is None
    assert len(res.clocks) == 2
