"""The pair fit's faster steps against the plain computations they replace (kept here as the
references): the refit's Kabsch and bias steps from moments, the proposals' scores from one
matrix product, the gathers and counts. Where the summation order changed the numbers agree
to rounding (1e-9 and tighter); where only the layout changed they are the same bits."""
import numpy as np
import pytest

from fusion.engine import pairwise as PW
from fusion.rigid import kabsch_cov, kabsch_frames, norm3


def _rotation(rng):
    q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    return q * np.sign(np.linalg.det(q))


def _points(rng, n):
    """Camera-space points a few metres in front of a sensor, and the same seen from
    another sensor (a = R b + t), with noise."""
    Pa = rng.normal(size=(n, 3)) * [0.3, 0.5, 0.3] + [0.2, -0.1, 2.8]
    R, t = _rotation(rng), np.array([1.5, 0.2, 0.8])
    Pb = (Pa - t) @ R + rng.normal(size=(n, 3)) * 0.01
    return Pa, Pb


# -- the references: the computations before the fast paths --------------------------------

def _kabsch_ref(src, dst):
    R, t, ok = kabsch_frames(src[None], dst[None], np.ones((1, len(src)), bool))
    return (R[0], t[0]) if ok[0] else None


def _solve_bias_ref(R, Pa, Pb, ua, ub, prior, ridge, fix_a, fix_b):
    Rub = ub @ R.T
    n = len(Pa)
    y = Pa - Pb @ R.T
    cols = []
    if fix_a is None:
        cols.append(-ua)
    else:
        y = y + fix_a * ua
    if fix_b is None:
        cols.append(Rub)
    else:
        y = y - fix_b * Rub
    k = 3 + len(cols)
    AtA = np.zeros((k, k))
    Aty = np.zeros(k)
    AtA[:3, :3] = n * np.eye(3)
    Aty[:3] = y.sum(0)
    for i, c in enumerate(cols):
        AtA[:3, 3 + i] = AtA[3 + i, :3] = c.sum(0)
        Aty[3 + i] = float(np.sum(c * y))
        for j2, c2 in enumerate(cols):
            AtA[3 + i, 3 + j2] = float(np.sum(c * c2))
        AtA[3 + i, 3 + i] += ridge * n
        Aty[3 + i] += ridge * n * prior
    x = np.linalg.solve(AtA + 1e-12 * np.eye(k), Aty)
    it = iter(x[3:])
    ba = fix_a if fix_a is not None else next(it)
    bb = fix_b if fix_b is not None else next(it)
    return x[:3], float(np.clip(ba, -0.15, 0.15)), float(np.clip(bb, -0.15, 0.15))


def _fit_rt_bias_ref(Pa, Pb, *, bias, prior, ridge, fix_a, fix_b, ba, bb, rounds=3):
    ua = Pa / norm3(Pa, keepdims=True)
    ub = Pb / norm3(Pb, keepdims=True)
    for _ in range(rounds if bias else 1):
        fit = _kabsch_ref(Pb + bb * ub, Pa + ba * ua)
        if fit is None:
            return None
        R, t = fit
        if not bias:
            break
        t, ba, bb = _solve_bias_ref(R, Pa, Pb, ua, ub, prior, ridge, fix_a, fix_b)
    return R, t, ba, bb


def _costs_ref(Rs, ts, A, X, M, cnt, min_joints, inlier_m):
    cost = np.zeros(len(Rs))
    ok_sc = cnt >= min_joints
    shp = X.shape
    Xf = X.reshape(-1, 3)
    for k0 in range(0, len(Rs), 16):
        Rk, tk = Rs[k0:k0 + 16], ts[k0:k0 + 16]
        Y = (Xf @ np.swapaxes(Rk, 1, 2)).reshape((len(Rk),) + shp)
        Y += tk[:, None, None, None]
        Y -= A[None, None]
        dist = np.sqrt(np.einsum("...i,...i->...", Y, Y))
        dist = np.where(M[None], np.minimum(dist, inlier_m), 0.0)
        fm = dist.sum(-1) / np.maximum(cnt[None], 1)
        fm = np.where(ok_sc[None], fm, np.inf)
        cost[k0:k0 + 16] = np.minimum(fm.min(1), inlier_m).mean(-1)
    return cost


def _twin_ref(Rs, ts, cost):
    order = np.argsort(cost, kind="stable")
    best = order[0]
    R, t = Rs[best], ts[best]
    for k in order[1:]:
        dR = np.degrees(np.arccos(np.clip((np.trace(Rs[k] @ R.T) - 1) / 2, -1, 1)))
        if dR > 10 or np.linalg.norm(ts[k] - t) > 0.25:
            return float(cost[k] / max(cost[best], 1e-9))
    return float("inf")


# -- the tests ------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kabsch_cov_is_kabsch_frames_on_one_set(seed):
    rng = np.random.default_rng(seed)
    Pa, Pb = _points(rng, 200)
    ma, mb = Pb.mean(0), Pa.mean(0)
    R, t = kabsch_cov((Pb - ma).T @ (Pa - mb), ma, mb)
    Rr, tr = _kabsch_ref(Pb, Pa)
    assert np.allclose(R, Rr, atol=1e-12) and np.allclose(t, tr, atol=1e-12)
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 0.5])
    assert kabsch_cov((line - line.mean(0)).T @ (line - line.mean(0)), line.mean(0),
                      line.mean(0)) is None
    assert _kabsch_ref(line, line) is None


@pytest.mark.parametrize("fix_a, fix_b", [(None, None), (0.03, None), (None, 0.01),
                                          (0.02, 0.04)])
def test_bias_step_from_moments_is_the_summed_normal_equations(fix_a, fix_b):
    rng = np.random.default_rng(3)
    Pa, Pb = _points(rng, 3000)
    ua = Pa / norm3(Pa, keepdims=True)
    ub = Pb / norm3(Pb, keepdims=True)
    R = _kabsch_ref(Pb, Pa)[0]
    mo = PW._Moments(Pa, Pb)
    for prior, ridge in ((0.02, 0.1), (0.0, 1.0), (0.05, 0.0)):
        t, ba, bb = mo.solve_bias(R, prior, ridge, fix_a, fix_b)
        tr, bar, bbr = _solve_bias_ref(R, Pa, Pb, ua, ub, prior, ridge, fix_a, fix_b)
        assert np.allclose(t, tr, rtol=0, atol=1e-9)
        assert abs(ba - bar) < 1e-9 and abs(bb - bbr) < 1e-9
    for ba, bb in ((0.0, 0.0), (0.03, -0.02)):
        R, t = mo.kabsch(ba, bb)
        Rr, tr = _kabsch_ref(Pb + bb * ub, Pa + ba * ua)
        assert np.allclose(R, Rr, rtol=0, atol=1e-12) and np.allclose(t, tr, rtol=0, atol=1e-11)


@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("n", [3, 40, 30000])
def test_refit_from_moments_is_the_alternating_fit(bias, n):
    rng = np.random.default_rng(n)
    Pa, Pb = _points(rng, n)
    kw = dict(bias=bias, prior=0.02, ridge=0.1, fix_a=None, fix_b=None, ba=0.02, bb=0.02)
    got = PW._fit_rt_bias(Pa, Pb, **kw)
    ref = _fit_rt_bias_ref(Pa, Pb, **kw)
    for g, r in zip(got, ref):
        assert np.allclose(g, r, rtol=0, atol=1e-9)
    assert PW._fit_rt_bias(Pa[:2], Pb[:2], **kw) is None


def _pair_data(rng, F=120, J=20, share=0.8):
    """A scored pair's arrays as _propose sees them: masked joints NaN (unbias of a zeroed
    joint), a second hypothesis with left/right swapped."""
    mirror = np.arange(J).reshape(-1, 2)[:, ::-1].ravel()
    Pa, Pb = _points(rng, F * J)
    Pa, Pb = Pa.reshape(F, J, 3), Pb.reshape(F, J, 3)
    va, vb = rng.random((F, J)) < share, rng.random((F, J)) < share
    va[:3] = False                                   # frames with too few joints
    Pb_h, M_h = PW._hypotheses(np.where(va[..., None], Pa, np.nan),
                               np.where(vb[..., None], Pb, np.nan), va, vb, mirror, True)
    return np.where(va[..., None], Pa, np.nan), Pb_h, M_h, M_h.sum(-1), mirror


@pytest.mark.parametrize("seed", [0, 1])
def test_proposal_costs_are_the_transformed_distances(seed):
    rng = np.random.default_rng(seed)
    A, X, M, cnt, _ = _pair_data(rng)
    R0, t0, ok = kabsch_frames(X[0, 3:40], np.nan_to_num(A[3:40]), M[0, 3:40])
    R1, t1, ok1 = kabsch_frames(X[1, 3:40], np.nan_to_num(A[3:40]), M[1, 3:40])
    Rs = np.concatenate([R0[ok], R1[ok1], [np.eye(3)]])
    ts = np.concatenate([t0[ok], t1[ok1], [np.zeros(3)]])
    for inlier_m in (0.1, 0.03):
        got = PW._proposal_costs(Rs, ts, A, X, M, cnt, 6, inlier_m)
        ref = _costs_ref(Rs, ts, A, X, M, cnt, 6, inlier_m)
        assert np.all(np.isfinite(got))
        assert np.allclose(got, ref, rtol=1e-12, atol=1e-12)
        assert np.array_equal(np.argsort(got, kind="stable"), np.argsort(ref, kind="stable"))
    # a perfect proposal: the squared distances' rounding stays far below a millimetre
    # (the cost is then the penalty of the frames without enough joints)
    Xp = np.where(M[..., None], A[None], np.nan)
    c = PW._proposal_costs(np.eye(3)[None], np.zeros((1, 3)), A, Xp, M, cnt, 6, 0.1)[0]
    empty = (cnt < 6).all(0).mean()
    assert empty > 0 and abs(c - 0.1 * empty) < 1e-7


def test_propose_keeps_the_winner_and_the_twin_ratio():
    rng = np.random.default_rng(4)
    A, X, M, cnt, _ = _pair_data(rng, F=150)
    d = PW._Pair(np.nan_to_num(A), np.nan_to_num(X), M, cnt, np.arange(150), 6, 0.1)
    R, t, twin = PW._propose(d, A, X, 60, 300)
    sel, sc = PW._spread(d.frames, 60), PW._spread(d.frames, 300)
    props = []
    for h in range(2):
        f = sel[cnt[h, sel] >= 6]
        Rh, th, ok = kabsch_frames(X[h, f], A[f], M[h, f])
        props += [(Rh[i], th[i]) for i in np.flatnonzero(ok)]
    Rs, ts = np.stack([p[0] for p in props]), np.stack([p[1] for p in props])
    cost = _costs_ref(Rs, ts, A[sc], X[:, sc], M[:, sc], cnt[:, sc], 6, 0.1)
    best = np.argsort(cost, kind="stable")[0]
    assert np.array_equal(R, Rs[best]) and np.array_equal(t, ts[best])
    assert twin == pytest.approx(_twin_ref(Rs, ts, cost), rel=1e-9)


def test_counts_medians_and_gathers_are_the_plain_ones():
    rng = np.random.default_rng(5)
    M = rng.random((2, 300, 20)) < 0.6
    M[0, :4] = False
    assert np.array_equal(PW._count(M), M.sum(-1)) and PW._count(M).dtype == np.intp
    d = rng.random((2, 300, 20))
    with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning):
        ref = np.nanmedian(np.where(M, d, np.nan), axis=-1)
    assert np.array_equal(PW.masked_median(d, M, PW._count(M)), ref, equal_nan=True)
    assert np.array_equal(PW.masked_median(d, M), ref, equal_nan=True)
    # _select's flat-index gather is the three-axis one
    A, X, Mh, cnt, _ = _pair_data(rng, F=60)
    pair = PW._Pair(np.nan_to_num(A), np.nan_to_num(X), Mh, cnt, np.arange(60), 6, 0.1)
    h = rng.integers(0, 2, 60)
    m = rng.random(60) * 0.08
    dj = np.where(Mh[h, np.arange(60)], rng.random((60, 20)) * 0.05, np.nan)
    src, dst, good = PW._select(pair, h, m, dj, 0.06)
    fsel, hsel = pair.frames[good], h[good]
    Mj = pair.M_h[hsel, fsel]
    dd = dj[good]
    v = dd[Mj]
    medj = np.median(v)
    Mj &= dd <= max(medj + 3.0 * 1.4826 * np.median(np.abs(v - medj)), 0.01)
    fi, ji = np.nonzero(Mj)
    assert np.array_equal(src, pair.Pb_h[hsel[fi], fsel[fi], ji])
    assert np.array_equal(dst, pair.Pa0[fsel[fi], ji])


def test_hypotheses_take_checks_the_mirror_indices():
    rng = np.random.default_rng(6)
    Pb = rng.normal(size=(5, 4, 3))
    v = np.ones((5, 4), bool)
    mirror = np.array([1, 0, 3, 2])
    Pb_h, M_h = PW._hypotheses(Pb, Pb, v, v, mirror, True)
    assert np.array_equal(Pb_h[1], Pb[:, mirror]) and M_h.all()
    with pytest.raises(IndexError):
        PW._hypotheses(Pb, Pb, v, v, np.array([1, 0, 4, 2]), True)
    with pytest.raises(IndexError):
        PW._hypotheses(Pb, Pb, v, v, np.array([1, 0, -1, 2]), True)
