"""The cleanup stages' faster paths compute exactly what the straightforward versions
compute (kept here as the references): the FFT filter in blocks of channels, and the
quality's, bone fit's and gap filler's passes without take-long temporaries. Checked bit
for bit."""
import numpy as np
import pytest

from fusion import parallel
from fusion.cleanup import filters as FL


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _filtfilt_reference(x, cutoff_hz, fs_hz, order=2, pad=None):
    """filtfilt's FFT path in one piece, along axis 0 of whole-take arrays."""
    x = np.asarray(x, np.float64)
    T = x.shape[0]
    shape = x.shape
    X = x.reshape(T, -1)
    fc = np.broadcast_to(np.asarray(cutoff_hz, np.float64), shape[1:]).reshape(-1)
    active = (fc > 0) & (fc < fs_hz / 2)
    out = X.copy()
    if not active.any():
        return out.reshape(shape)
    cols = np.flatnonzero(active)
    S = (order + 1) // 2
    if pad is None:
        pad = int(np.ceil(3 * fs_hz / max(fc[cols].min(), 1e-6) / np.pi)) + 3 * (2 * S + 1)
    pad = int(min(max(pad, 0), T - 1))
    Y = X[:, cols]
    if pad > 0:
        Y = np.concatenate([2 * Y[0] - Y[pad:0:-1], Y, 2 * Y[-1] - Y[-2:-pad - 2:-1]])
    n = Y.shape[0]
    trend = Y[0] + (Y[-1] - Y[0]) * np.linspace(0.0, 1.0, n)[:, None]
    R = Y - trend
    nfft = FL._fast_len(n + int(np.ceil(8 * fs_hz / max(fc[cols].min(), 1e-6))) + 16)
    f = np.fft.rfftfreq(nfft, 1.0 / fs_hz)
    gain = np.stack([FL.sos_gain2(FL.butterworth_sos(float(fc[c]), fs_hz, order), f, fs_hz)
                     for c in cols])
    F = np.fft.rfft(np.ascontiguousarray(R.T), nfft, axis=-1) * gain
    Y = np.fft.irfft(F, nfft, axis=-1)[:, :n].T + trend
    if pad > 0:
        Y = Y[pad:-pad]
    out[:, cols] = Y
    return out.reshape(shape)


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("T, cut", [
    (700, 1.5),
    (700, np.array([0.0, 2.0, 4.0, 2.0, 6.0, 0.0] * 3)),      # unfiltered channels between
    (45, np.array([3.0, 20.0, 6.0] * 6)),                     # pad cut to the take (T - 1)
    (2500, np.array([6.0] * 9 + [8.0] * 9))])
def test_filtfilt_in_blocks_of_channels_is_the_whole_take_filter(monkeypatch, workers, T, cut):
    rng = np.random.default_rng(T)
    x = np.cumsum(rng.normal(size=(T, 6, 3)), axis=0)
    c = cut if np.ndim(cut) == 0 else cut.reshape(6, 3)
    ref = _filtfilt_reference(x, c, 30.0)
    monkeypatch.setattr(parallel, "WORKERS", workers)
    for block in (1, 3, 8, 64):
        monkeypatch.setattr(FL, "FFT_BLOCK", block)
        monkeypatch.setattr(FL, "FFT_SPLIT", 1 if block == 3 else 500_000)
        assert _same(FL.filtfilt(x, c, 30.0), ref)
    # pad 0 (no reflection) and order 3 (an odd section)
    monkeypatch.setattr(FL, "FFT_BLOCK", 8)
    assert _same(FL.filtfilt(x, c, 30.0, pad=0, order=3),
                 _filtfilt_reference(x, c, 30.0, order=3, pad=0))


def _motion(rng, T, J):
    t = np.arange(T)[:, None, None] / 30.0
    return (rng.normal(size=(1, J, 3)) + 0.1 * np.sin(2 * t + rng.normal(size=(1, J, 3)))
            + 0.003 * rng.normal(size=(T, J, 3)))


def _jitter_reference(pos, fps, smooth_hz=2.0):
    pos = np.asarray(pos, np.float64)
    filled = np.where(np.isfinite(pos), pos, 0.0)
    r = filled - FL.filtfilt(filled, min(smooth_hz, 0.45 * fps), fps, order=2)
    acc = np.zeros_like(r)
    acc[1:-1] = r[2:] - 2 * r[1:-1] + r[:-2]
    out = np.linalg.norm(acc, axis=-1) * fps * fps
    return np.where(np.isfinite(pos).all(-1), out, np.nan)


def _bone_dev_reference(pos, parents):
    out = np.zeros(pos.shape[:2])
    for j, p in enumerate(parents):
        if p >= 0:
            L = np.linalg.norm(pos[:, j] - pos[:, p], axis=-1)
            med = np.nanmedian(L) if np.isfinite(L).any() else np.nan
            out[:, j] = np.abs(L - med) * 1000
    return out


@pytest.mark.parametrize("T", [300, 301, 1200, 1201])
@pytest.mark.parametrize("holes", [False, True])
def test_the_quality_figures_without_temporaries_are_the_expressions(T, holes):
    from fusion.cleanup import quality as Q
    from fusion.joints import KINECT_V1 as js
    rng = np.random.default_rng(T + holes)
    pos = _motion(rng, T, len(js))
    sp = pos[None] + 0.01 * rng.normal(size=(3,) + pos.shape)
    sp[1, 5:40, 3] = np.nan
    if holes:
        pos[10:20, 4] = np.nan
        pos[:, 7, 1] = np.nan                                # a bone never measured
    assert _same(Q.jitter_mps2(pos, 30.0), _jitter_reference(pos, 30.0))
    assert _same(Q.bone_dev_mm(pos, js.parents), _bone_dev_reference(pos, js.parents))
    sub = [1, 4, 9]
    ref = _bone_dev_reference(pos, js.parents)
    assert _same(Q.bone_dev_mm(pos, js.parents, joints=sub)[:, sub], ref[:, sub])
    d = np.linalg.norm(sp - pos[None], axis=-1) * 1000
    assert _same(Q._distances_mm(sp, pos), d)
    assert _same(Q._distances_mm(sp, pos, sub), d[..., sub])


def _fit_lengths_reference(pos, parents, lengths, iterations=4):
    from fusion.cleanup.bones import enforce_lengths
    from fusion.cleanup.gaps import topological_order
    x = np.ascontiguousarray(np.asarray(pos, np.float64).transpose(1, 0, 2))
    order = [j for j in topological_order(parents) if parents[j] >= 0
             and np.isfinite(lengths[j])]
    for _ in range(iterations):
        for j in order:
            p = parents[j]
            d = x[j] - x[p]
            n = np.linalg.norm(d, axis=-1, keepdims=True)
            corr = np.where(n > 1e-9, (n - lengths[j]) / np.maximum(n, 1e-9), 0.0) * d
            x[j] -= 0.5 * corr
            x[p] += 0.5 * corr
    x = np.ascontiguousarray(enforce_lengths(x.transpose(1, 0, 2), parents, lengths))
    off = np.nanmean(pos - x, axis=1, keepdims=True)
    return x + np.nan_to_num(off)


@pytest.mark.parametrize("case", ["plain", "zero_bone", "nan"])
def test_the_bone_fit_without_guards_is_the_guarded_one(monkeypatch, case):
    from fusion.cleanup import bones as B
    from fusion.joints import KINECT_V1 as js
    monkeypatch.setattr(parallel, "WORKERS", 1)
    rng = np.random.default_rng(7)
    pos = _motion(rng, 500, len(js))
    if case == "zero_bone":
        pos[100:103, 5] = pos[100:103, js.parents[5]]
    if case == "nan":
        pos[200:210, 8] = np.nan
    lengths = B.bone_lengths(np.nan_to_num(pos), js.parents)
    lengths[3] = np.nan                                     # a bone left as it is
    ref = _fit_lengths_reference(pos, js.parents, lengths)
    out = B.fit_lengths(pos, js.parents, lengths)
    assert _same(out, ref) and out.flags.c_contiguous
    # enforce_lengths keeps the memory order it is given, and its numbers
    ref = B.enforce_lengths(pos, js.parents, lengths)
    xt = np.ascontiguousarray(pos.transpose(1, 0, 2)).transpose(1, 0, 2)
    assert ref.flags.c_contiguous and _same(B.enforce_lengths(xt, js.parents, lengths), ref)


def test_the_unit_weight_median_is_the_sorted_weighted_one():
    from fusion.cleanup import bones as B
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 4, 7, 100, 101):
        x = np.round(rng.normal(size=n), 1)                 # ties
        o = np.argsort(x)
        c = np.cumsum(np.ones(n))
        assert B._wmedian(x, np.ones(n)) == float(x[o][np.searchsorted(c, 0.5 * c[-1])])
    # measured weights (0 or 1) as bone_lengths takes them
    pos = _motion(rng, 400, 5)
    w = (rng.random((400, 5)) > 0.3).astype(float)
    ref = []
    for j, p in enumerate([-1, 0, 1, 2, 1]):
        if p < 0:
            ref.append(np.nan)
            continue
        L = np.linalg.norm(pos[:, j] - pos[:, p], axis=-1)
        ok = w[:, j] > 0
        o = np.argsort(L[ok])
        c = np.cumsum(w[ok, j][o])
        ref.append(float(L[ok][o][np.searchsorted(c, 0.5 * c[-1])]))
    assert _same(B.bone_lengths(pos, [-1, 0, 1, 2, 1], weights=w), np.array(ref))
    # unweighted, with holes and a bone never measured
    pos[10:30, 2] = np.nan
    pos[:, 4] = np.nan
    ref = [np.nan]
    for j, p in list(enumerate([-1, 0, 1, 2, 1]))[1:]:
        L = np.linalg.norm(pos[:, j] - pos[:, p], axis=-1)
        L = L[np.isfinite(L)]
        ref.append(float(np.sort(L)[(L.size - 1) // 2]) if L.size else np.nan)
    assert _same(B.bone_lengths(pos, [-1, 0, 1, 2, 1]), np.array(ref))


def _anchored_reference(free, runs, radius, blend, conf, fps, up, glide_mps):
    """The piece-by-piece loop: ``_pieces`` per run, ``_gliding`` per piece."""
    from fusion.cleanup import feet as FT
    tgt = np.full((free.shape[0], 3), np.nan)
    for a0, b0 in runs:
        pieces = [p for p in FT._pieces(free, conf, a0, b0, radius)
                  if not FT._gliding(free, conf, p[0], p[1], fps, up, glide_mps, radius)]
        for k, (s0, s1, m) in enumerate(pieces):
            tgt[s0:s1] = m
            if k > 0 and pieces[k - 1][1] == s0:
                prev = pieces[k - 1][2]
                for i in range(min(blend, s1 - s0)):
                    w = (i + 1.0) / (blend + 1.0)
                    tgt[s0 + i] = prev * (1 - w) + m * w
    return tgt


def _foot_track(rng, T):
    """A foot that plants, pivots, shuffles (glides) and lifts, with sensor noise."""
    x = np.zeros((T, 3))
    v = np.zeros(3)
    for t in range(1, T):
        if rng.random() < 0.05:
            v = rng.normal(size=3) * rng.choice([0.0, 0.002, 0.01, 0.04])
            v[1] = 0.0
        x[t] = x[t - 1] + v
    return x + 0.003 * rng.normal(size=(T, 3))


@pytest.mark.parametrize("seed", range(6))
def test_all_pieces_at_once_are_the_piece_by_piece_lock_targets(monkeypatch, seed):
    from fusion.cleanup import feet as FT
    rng = np.random.default_rng(seed)
    T = 3000
    free = _foot_track(rng, T)
    conf = np.clip(rng.normal(0.8, 0.3, T), 0.0, 1.0)
    conf[rng.random(T) < 0.05] = 0.0                         # filled frames
    if seed == 5:
        conf[100:110] = np.nan                               # a run with no median
    c = rng.random(T) < 0.7
    c[:300], c[300] = True, False                            # a long run (wide padding)
    c[-2:] = False, True                                     # a one-frame run at the end
    runs = FT._runs(c)
    up = np.array([0.0, 1.0, 0.0])
    for radius, blend, glide in ((0.03, 3, 0.15), (0.01, 5, 0.05), (0.05, 0, None)):
        ref = _anchored_reference(free, runs, radius, blend, conf, 30.0, up, glide)
        assert _same(FT._anchored(free, runs, radius, blend, conf, 30.0, up, glide), ref)
    # the long runs through the plain loop (here every run over 40 frames)
    monkeypatch.setattr(FT, "LONG_RUN", 40)
    ref = _anchored_reference(free, runs, 0.02, 3, conf, 30.0, up, 0.15)
    assert _same(FT._anchored(free, runs, 0.02, 3, conf, 30.0, up, 0.15), ref)
    # every glide decision through the exact per-piece fit gives the same
    monkeypatch.setattr(FT, "GLIDE_RECHECK", 1e9)
    ref = _anchored_reference(free, runs, 0.03, 3, conf, 30.0, up, 0.15)
    assert _same(FT._anchored(free, runs, 0.03, 3, conf, 30.0, up, 0.15), ref)


def test_batched_glide_fits_are_the_per_piece_ones_without_the_recheck(monkeypatch):
    """The batched fits alone decide as ``_gliding`` (the recheck is for ties only)."""
    from fusion.cleanup import feet as FT
    rng = np.random.default_rng(11)
    T = 4000
    free = _foot_track(rng, T)
    conf = np.clip(rng.normal(0.8, 0.3, T), 0.0, 1.0)
    edges = np.sort(rng.choice(np.arange(1, T), 600, replace=False))
    spans = np.stack([np.r_[0, edges[:-1]], edges], axis=1)
    up = np.array([0.0, 1.0, 0.0])
    ref = [FT._gliding(free, conf, int(a), int(b), 30.0, up, 0.1, 0.02) for a, b in spans]
    assert any(ref) and not all(ref)
    monkeypatch.setattr(FT, "GLIDE_RECHECK", 0.0)
    assert FT._gliding_many(free, conf, spans, 30.0, up, 0.1, 0.02).tolist() == ref
    assert not FT._gliding_many(free, conf, spans, 30.0, up, None, 0.02).any()


def test_the_runs_medians_are_np_medians():
    from fusion.cleanup import feet as FT
    rng = np.random.default_rng(5)
    x = np.round(rng.random(3000), 2)
    x[40] = np.nan
    a = np.array([0, 3, 10, 35, 100, 100, 499, 600, 2999])
    b = np.array([1, 5, 17, 45, 400, 101, 500, 2600, 3000])     # widths 16 .. 2048
    ref = np.array([np.median(x[i:j]) for i, j in zip(a, b)])
    assert _same(FT._runs_median(x, a, b), ref)
    # the seeds' median spots as adaptive_contacts takes them: _median_rows's numbers
    foot = rng.normal(size=(3000, 3))
    foot[700, 1] = np.nan
    got = np.stack([FT._runs_median(foot[:, i], a, b) for i in range(3)], axis=1)
    assert _same(got, np.array([FT._median_rows(foot[i:j]) for i, j in zip(a, b)]))


def test_gap_filling_in_place_is_the_copying_one():
    from fusion.cleanup import gaps as G
    from fusion.joints import KINECT_V1 as js
    rng = np.random.default_rng(8)
    pos = _motion(rng, 300, len(js))
    pos[20:25, 3] = np.nan                                   # short: interpolated
    pos[100:200, 7] = np.nan                                 # long: from the parent
    pos[:30, 11] = np.nan                                    # the take's start
    keep = pos.copy()
    ref = G.fill_gaps(pos, js.parents, 10)
    assert _same(pos, keep)                                  # the input untouched
    mine = pos.copy()
    out = G.fill_gaps(mine, js.parents, 10, overwrite=True)
    assert out[0] is mine and all(_same(a, b) for a, b in zip(out, ref))


@pytest.mark.parametrize("C", [0, 1, 2, 3])
def test_quality_ahead_with_the_offsets_in_halves_is_the_whole_quality(monkeypatch, C):
    from fusion.cleanup import quality as Q
    from fusion.cleanup.feet import leg_joints
    from fusion.joints import KINECT_V1 as js
    monkeypatch.setattr(parallel, "WORKERS", 2)
    rng = np.random.default_rng(C)
    T, J = 400, len(js)
    before = _motion(rng, T, J)
    moved = leg_joints(js)
    after = before.copy()
    for j in moved:
        after[100:300, j] += 0.01 * rng.normal(size=(200, 3))
    sp = None if C == 0 else before[None] + 0.02 * rng.normal(size=(C, T, J, 3))
    if C:
        sp[0, 50:80, sorted(moved)[0]] = np.nan
    kw = dict(disagreement_m=rng.random((T, J)), contact=rng.random((T, 2)) > 0.5,
              up=np.array([0, 1.0, 0]), sensor_positions=sp)
    ref = Q.quality(after, js, 30.0, **kw)
    ahead = Q.quality_ahead(before, js, 30.0, [j for j in range(J) if j not in moved],
                            sensor_positions=sp)
    got = Q.quality(after, js, 30.0, ahead=ahead, **kw)
    assert set(got) == set(ref) and all(_same(got[k], ref[k]) for k in ref)
