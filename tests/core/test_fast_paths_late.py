"""The robust method's late stages on their faster paths compute exactly what the plain
versions compute: stretches of channels, frames, joints or bones side by side, the quality
figures of the joints the foot lock leaves alone computed beside it, the orientation's
plain-float tracking loop and signed lateral cue, the gap filler's interpolation at the
missing frames only, and the scores' position-only part kept per evidence. Each is checked
bit for bit against the straightforward version (kept here as the reference) or against
its own one-piece serial run."""
import importlib
import math
import threading

import numpy as np
import pytest

from fusion import parallel
from fusion.cleanup import bones as B
from fusion.cleanup import filters as FL
from fusion.cleanup import gaps as G
from fusion.cleanup import quality as Q
from fusion.cleanup.feet import leg_joints
from fusion.engine import scores as S
from fusion.joints import KINECT_V1
from fusion.rigid import norm3

# the module (fusion.engine.robust exports a function of the same name)
O = importlib.import_module("fusion.engine.robust.orientation")


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _motion(rng, T=400, J=None):
    """A smooth random motion (T, J, 3) of the Kinect v1 skeleton's size."""
    J = len(KINECT_V1) if J is None else J
    t = np.arange(T)[:, None, None] / 30.0
    return (rng.normal(size=(1, J, 3)) + 0.1 * np.sin(2 * t + rng.normal(size=(1, J, 3)))
            + 0.003 * rng.normal(size=(T, J, 3)))


def test_nested_thread_map_runs_on_the_workers_thread(monkeypatch):
    monkeypatch.setattr(parallel, "WORKERS", 2)
    seen = []

    def inner(_):
        seen.append(threading.get_ident())
    outer = parallel.thread_map(lambda i: (threading.get_ident(),
                                           parallel.thread_map(inner, range(3))), range(2))
    assert set(seen) <= {o[0] for o in outer} and len(seen) == 6
    assert parallel.split_parts(10, 3) == [(0, 5), (5, 10)]
    assert parallel.split_parts(10, 20) == [(0, 10)]
    assert parallel.run_beside(lambda: 1, lambda: 2) == [1, 2]


@pytest.mark.parametrize("cut", [1.5, np.array([0.0, 2.0, 4.0, 2.0, 6.0, 0.0])])
def test_filtfilt_in_stretches_of_channels_is_the_one_piece_filter(monkeypatch, cut):
    rng = np.random.default_rng(2)
    x = np.cumsum(rng.normal(size=(700, 6)), axis=0)
    monkeypatch.setattr(parallel, "WORKERS", 1)
    ref = FL.filtfilt(x, cut, 30.0)
    monkeypatch.setattr(parallel, "WORKERS", 4)
    monkeypatch.setattr(FL, "FFT_SPLIT", 1)                 # one channel per stretch
    assert _same(FL.filtfilt(x, cut, 30.0), ref)


@pytest.mark.parametrize("lead", [False, True])
def test_the_bone_fit_in_stretches_of_frames_is_the_one_piece_fit(monkeypatch, lead):
    """Every frame is fitted on its own; a stretch that starts on a zero-length bone (its
    direction comes from the frames before) makes the fit run in one piece."""
    rng = np.random.default_rng(4)
    js = KINECT_V1
    pos = _motion(rng, T=300)
    if lead:
        pos[150:153] = pos[150:153, :1]                     # every bone 0 long: starts
        leads = []                                          # the 2nd stretch
        B._fit_lengths(pos[150:], js.parents, B.bone_lengths(pos, js.parents), 4, leads)
        assert leads
    lengths = B.bone_lengths(pos, js.parents)
    monkeypatch.setattr(parallel, "WORKERS", 1)
    ref = B.fit_lengths(pos, js.parents, lengths)
    ref_l = B.bone_lengths(pos, js.parents, weights=rng.random((300, len(js))))
    monkeypatch.setattr(parallel, "WORKERS", 2)
    # two stretches (the second starts at frame 150), then more stretches than workers
    for split in (150, 60, 7):
        monkeypatch.setattr(B, "SPLIT_FRAMES", split)
        assert _same(B.fit_lengths(pos, js.parents, lengths), ref), split
    rng = np.random.default_rng(4)
    _motion(rng, T=300)
    w = rng.random((300, len(js)))
    assert _same(B.bone_lengths(pos, js.parents, weights=w), ref_l)


def test_quality_ahead_of_the_foot_lock_is_the_quality_of_the_final_motion():
    rng = np.random.default_rng(6)
    js = KINECT_V1
    T, J = 500, len(js)
    before = _motion(rng, T=T)
    moved = leg_joints(js)
    after = before.copy()
    for j in moved:                                         # the lock moves the legs only
        after[100:300, j] += 0.01 * rng.normal(size=(200, 3))
    sp = before[None] + 0.02 * rng.normal(size=(3, T, J, 3))
    sp[1, 50:80, 4] = np.nan
    contact = rng.random((T, 2)) > 0.5
    kw = dict(disagreement_m=rng.random((T, J)), contact=contact, up=np.array([0, 1.0, 0]),
              sensor_positions=sp, registration_mm=np.array([3.0, 4.0, np.nan]),
              filled=rng.random((T, J)) > 0.9)
    ref = Q.quality(after, js, 30.0, **kw)
    ahead = Q.quality_ahead(before, js, 30.0, [j for j in range(J) if j not in moved],
                            sensor_positions=sp)
    got = Q.quality(after, js, 30.0, ahead=ahead, **kw)
    assert set(got) == set(ref)
    for k in ref:
        assert _same(got[k], ref[k]), k


def _track_line_reference(phi, strength, min_strength, max_turn, gap_frames, hold_frames=4):
    T = phi.shape[0]
    psi = np.full(T, np.nan)
    seg = np.full(T, -1, np.int64)
    measured = np.isfinite(phi) & (strength >= min_strength)
    resumed = np.zeros(T, bool)
    prev = np.nan
    sid = -1
    stale = 0
    for t in range(T):
        if measured[t]:
            if not np.isfinite(prev) or stale > gap_frames:
                sid += 1
                prev = phi[t]
                stale = 0
            else:
                d = (phi[t] - prev + np.pi / 2) % np.pi - np.pi / 2
                if abs(d) <= max_turn:
                    resumed[t] = stale >= hold_frames
                    prev = prev + d
                    stale = 0
                else:
                    stale += 1
                    measured[t] = False
        else:
            stale += 1
        if np.isfinite(prev):
            psi[t] = prev
            seg[t] = sid
    first = np.flatnonzero(seg >= 0)
    if first.size:
        psi[:first[0]] = psi[first[0]]
        seg[:first[0]] = seg[first[0]]
    return psi, seg, measured, resumed


def test_the_tracking_loop_on_plain_floats_is_the_numpy_one():
    rng = np.random.default_rng(8)
    T = 3000
    # a turning line with jumps, gaps, weak stretches and wrap-arounds
    phi = np.cumsum(rng.normal(0, 0.08, T)) + np.where(rng.random(T) < 0.01, 1.2, 0.0)
    phi = (phi + np.pi / 2) % np.pi - np.pi / 2
    phi[rng.random(T) < 0.05] = np.nan
    phi[1000:1040] = np.nan
    phi[:7] = np.nan
    strength = rng.random(T)
    for args in ((0.3, math.radians(45), 15, 4), (0.1, math.radians(20), 3, 2)):
        got = O._track_line(phi, strength, *args)
        ref = _track_line_reference(phi, strength, *args)
        for a, b in zip(got, ref):
            assert _same(a, b)


def test_the_lateral_sign_along_g_signed_is_the_fronts():
    """orientation measures the lateral cue along g's left beside the sign cues and signs
    it after: the numbers (zeros' signs included) of measuring it along the front's."""
    rng = np.random.default_rng(10)
    js = KINECT_V1
    C, T = 3, 200
    Pw = rng.normal(size=(C, T, len(js), 3))
    Pw[0, 10:20, 4] = np.nan
    Pw[1, 30] = np.nan
    Pw[2, 40:45] = Pw[2, 40:45, :1]                         # left = right: a zero cue
    up = np.array([0.0, 1.0, 0.0])
    g = rng.normal(size=(T, 3))
    g[50:60] = np.nan
    g[60:62] = 0.0
    sign = np.where(rng.random(T) < 0.5, -1.0, 1.0)
    front = g * sign[:, None]
    ref = O._lateral_sign(Pw, js, np.cross(up, np.nan_to_num(front)))
    got = O._lateral_sign(Pw, js, np.cross(up, np.nan_to_num(g))) * sign[None, :] + 0.0
    assert _same(got, ref)


def _consensus_reference(Pw, valid, js, mirrored, confident):
    C = Pw.shape[0]
    mi = np.asarray(js.mirror)
    lat = np.flatnonzero(mi != np.arange(len(mi)))
    where = {j: k for k, j in enumerate(lat)}
    mil = np.array([where[mi[j]] for j in lat], int)
    src = np.where(mirrored[..., None], mi[lat], lat)
    fixed = np.take_along_axis(Pw, src[..., None], axis=2)
    vfix = np.take_along_axis(valid, src, axis=2)
    use_all = confident[..., None] & vfix
    held = np.where(use_all[..., None], fixed, 0)
    out = mirrored.copy()
    for c in range(C):
        others = [o for o in range(C) if o != c]
        n = use_all[others].sum(0)
        with np.errstate(invalid="ignore"):
            ref = held[others].sum(0) / n[..., None]
        p, vc = fixed[c], vfix[c]
        ok = vc & vc[:, mil] & (n > 0) & (n[:, mil] > 0)
        d_as = np.where(ok, np.linalg.norm(p - ref, axis=-1), 0).sum(1)
        d_sw = np.where(ok, np.linalg.norm(p[:, mil] - ref, axis=-1), 0).sum(1)
        judged = ok.sum(1) >= 4
        flip_amb = judged & ~confident[c] & (d_sw < d_as)
        strong = judged & confident[c] & (d_sw < 0.5 * d_as) & (n.min(1) >= 1)
        out[c] ^= flip_amb | strong
    return out


@pytest.mark.parametrize("workers", [1, 4])
def test_the_consensus_with_one_swapped_gather_is_the_plain_one(monkeypatch, workers):
    monkeypatch.setattr(parallel, "WORKERS", workers)
    rng = np.random.default_rng(12)
    js = KINECT_V1
    C, T, J = 4, 150, len(js)
    base = _motion(rng, T=T)
    mi = np.asarray(js.mirror)
    mirrored = rng.random((C, T)) < 0.3
    Pw = base[None] + 0.02 * rng.normal(size=(C, T, J, 3))
    Pw[mirrored] = Pw[mirrored][:, mi]                      # as labelled: some swapped
    flips = rng.random((C, T)) < 0.2                         # and some judged wrongly
    valid = rng.random((C, T, J)) > 0.1
    Pw[~valid] = np.nan
    confident = rng.random((C, T)) > 0.3
    got = O._consensus(Pw, valid, js, mirrored ^ flips, confident)
    assert _same(got, _consensus_reference(Pw, valid, js, mirrored ^ flips, confident))


def _fill_long_reference(pos, parents, lengths=None):
    pos = np.array(pos, np.float64)
    T, J = pos.shape[:2]
    filled = np.zeros((T, J), bool)
    never = np.zeros(J, bool)
    have0 = np.isfinite(pos).all(axis=-1)
    lengths = np.full(J, np.nan) if lengths is None else np.asarray(lengths, float).copy()
    for j in G.topological_order(parents):
        p = parents[j]
        miss = ~np.isfinite(pos[:, j]).all(axis=-1)
        if not miss.any():
            continue
        if p < 0:
            ok = ~miss
            t = np.arange(T)
            for k in range(3):
                pos[miss, j, k] = np.interp(t[miss], t[ok], pos[ok, j, k])
            filled[miss, j] = True
            continue
        off = pos[:, j] - pos[:, p]
        ok = have0[:, j] & np.isfinite(off).all(axis=-1)
        L = lengths[j]
        if not np.isfinite(L):
            L = float(np.median(np.linalg.norm(off[ok], axis=-1))) if ok.any() else np.nan
        if not ok.any():
            never[j] = True
            pos[:, j] = pos[:, p] + np.array([0.0, -1.0, 0.0]) * (0.05 if not np.isfinite(L)
                                                                  else L)
            filled[:, j] = True
            continue
        t = np.arange(T)
        with np.errstate(invalid="ignore", divide="ignore"):
            u = off / norm3(off, keepdims=True)
        ui = np.empty((T, 3))
        for k in range(3):
            ui[:, k] = np.interp(t, t[ok], u[ok, k])
        ui = ui / np.maximum(norm3(ui, keepdims=True), 1e-9)
        pos[miss, j] = pos[miss, p] + L * ui[miss]
        filled[miss, j] = True
    return pos, filled, never


def test_gap_filling_at_the_missing_frames_only_is_the_whole_interpolation():
    rng = np.random.default_rng(14)
    js = KINECT_V1
    pos = _motion(rng, T=600)
    holes = rng.random(pos.shape[:2]) < 0.15
    holes[:40, 3] = True                                    # at the start
    holes[550:, 7] = True                                   # at the end
    holes[200:400, 0] = True                                # the root
    pos[holes] = np.nan
    pos[:, 9] = np.nan                                      # never seen
    for lengths in (None, B.bone_lengths(_motion(rng, T=50), js.parents)):
        got = G.fill_long(pos, js.parents, lengths)
        ref = _fill_long_reference(pos, js.parents, lengths)
        for a, b in zip(got, ref):
            assert _same(a, b)


def test_d_in_float32_and_the_kept_position_terms_are_the_plain_scores():
    rng = np.random.default_rng(16)
    C, T, J = 2, 120, 5
    P = np.cumsum(rng.normal(0, 0.01, (C, T, J, 3)), axis=1)
    P[0, 20:25, 1] = np.nan
    P[1, 60, :] = P[1, 59, :]                               # at rest
    valid = np.isfinite(P).all(-1)
    d64 = S.score_d(P, 1.2, 2.0, 0.005, 30.0, valid)
    assert _same(S.score_d(P, 1.2, 2.0, 0.005, 30.0, valid, dtype=np.float32),
                 d64.astype(np.float32))

    class Params:
        sigma, rho, min_motion_m, occlusion_tol_m = 1.2, 2.0, 0.005, 0.1
    states = rng.integers(0, 3, (C, T, J)).astype(np.int8)
    surface = (P[..., 2] + rng.normal(0, 0.2, (C, T, J))).astype(np.float32)
    has_depth, done = np.array([True, False]), rng.random((C, T)) > 0.1
    args = (P, states, surface, has_depth, done, 30.0, Params, ["a", "b"])
    plain = S.measure(*args)
    part = S.position_terms(P, states, surface, has_depth, done, Params.occlusion_tol_m)
    kept = S.measure(*args, position_part=part)
    for k in ("valid", "available", "has_depth", "R", "O", "D", "S1"):
        assert _same(getattr(kept, k), getattr(plain, k)), k


def test_a_contact_runs_median_on_plain_floats_is_np_median():
    from fusion.cleanup.feet import _median_rows
    rng = np.random.default_rng(18)
    for n in list(range(1, 12)) + [37, 100, 101]:
        for _ in range(20):
            x = rng.normal(size=(n, 3)) * 10 ** rng.uniform(-3, 3)
            if n > 3:
                x[1] = x[0]                                 # ties
            if rng.random() < 0.2:
                x[rng.integers(n), 1] = np.nan              # numpy's NaN rule
            assert _same(_median_rows(x), np.median(x, axis=0))


def test_rows_dot_in_blocks_is_the_one_blas_call():
    """fusion.blas.rows_dot: x @ u in blocks of rows (OpenBLAS on the calling thread), the
    one call's bits, one-row remainders (another kernel) avoided."""
    from fusion import blas
    rng = np.random.default_rng(20)
    for T in (1, 5, blas.ROWS, blas.ROWS + 1, blas.ROWS + 2, 2 * blas.ROWS + 1, 9000):
        P = rng.normal(size=(3, T, 4, 3))
        u = rng.normal(size=3)
        for x in (P[0, :, 0], P[:, :, 2], np.ascontiguousarray(P[1, :, 1]), P[1], P):
            assert _same(blas.rows_dot(x, u), x @ u)


def test_the_robust_average_source_is_the_one_of_the_share_at_argmax():
    """robust_average's source reads the largest share with share.max (no gather): the
    labels are those of the share at argmax, the sensor or blend or none, with sole
    sensors, ties, unused sensors and a NaN position included."""
    from fusion.engine.robust.weighted import robust_average
    from fusion.result import SOURCE_BLEND, SOURCE_NONE
    rng = np.random.default_rng(21)
    C, T, J = 4, 300, 20
    P = rng.normal(size=(C, T, J, 3)) * 0.02
    w = rng.random((C, T, J)).astype(np.float32)
    w[1:, :60] = 0                                     # sensor 0 alone
    w[:, 60:80] = 0                                    # nobody
    w[2, 80:120] = w[3, 80:120] = 0.5                  # ties
    w[0, 80:120] = w[1, 80:120] = 0
    P[3, 120:130, 5] = np.nan
    P[2, 130:140] = P[0, 130:140] + 1.0                # far: rejected
    pos, source, dis, share = robust_average(P, w)
    top = np.argmax(share, axis=0)
    top_share = np.take_along_axis(share, top[None], axis=0)[0]
    n = (np.where(np.isfinite(P).all(-1), w, 0) > 0).sum(axis=0)
    ref = np.where(n == 0, SOURCE_NONE, np.where(top_share >= 0.999, top, SOURCE_BLEND))
    assert np.array_equal(source, ref)
    assert (source[:60] == 0).all() and (source[60:80] == SOURCE_NONE).all()
    assert (source[80:120] == SOURCE_BLEND).all()
