"""The early (registration) stages' fast paths give the numbers of the plain code."""
import numpy as np

from fusion.engine import pairwise as PW
from fusion.engine.registration import debiased


def _skeletons(seed=3, C=4, T=300, J=25):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(C, T, J, 3)) + np.array([0.0, 0.0, 2.5])
    P[:, ::7, 3] = np.nan                     # missing joints
    P[1, 5, 4] = 0.0                          # a masked point zeroed: ray norm NaN
    return P


def _plain(P, bias):
    out = P.copy()
    for c in np.flatnonzero(bias):
        out[c] = PW.unbias(P[c], float(bias[c]))
    return out


def test_debiased_is_unbias_per_sensor_bit_for_bit():
    P = _skeletons()
    bias = np.array([0.0, 0.013, -0.004, 0.021])
    want = _plain(P, bias)
    norms = PW.ray_norms(P)
    for got in (debiased(P, bias), debiased(P, bias, norms), debiased(P, bias, lambda: norms)):
        assert got.shape == P.shape and got is not P
        np.testing.assert_array_equal(got, want)      # NaN where the plain code has NaN
        assert got.tobytes() == want.tobytes()


def test_debiased_without_bias_is_none_and_leaves_the_positions():
    P = _skeletons(T=20)
    keep = P.copy()
    assert debiased(P, np.zeros(4)) is None
    got = debiased(P, np.array([0.0, 0.0, 0.01, 0.0]))
    assert got[[0, 1, 3]].tobytes() == keep[[0, 1, 3]].tobytes()
    assert P.tobytes() == keep.tobytes()


def test_debiased_finite_is_finite3_of_the_debiased_skeletons():
    from fusion.engine.registration import _debiased_finite
    from fusion.rigid import finite3
    P = _skeletons()
    P[2, 9, 1] = [0.0, 0.0, 1e-10]            # a ray too short to move along: made NaN
    P[0, 3, 2] = [np.inf, 0.0, 1.0]
    bias = np.array([0.0, 0.013, -0.004, 0.021])
    norms = PW.ray_norms(P)
    want = finite3(debiased(P, bias, norms))
    for n in (norms, lambda: norms):
        got = _debiased_finite(finite3(P), bias, n)
        np.testing.assert_array_equal(got, want)
    assert _debiased_finite(None, bias, norms) is None
    assert _debiased_finite(finite3(P), bias, None) is None


def test_register_graph_and_pair_residuals_with_a_known_finite_mask_are_unchanged():
    from fusion.engine import graph as G
    from fusion.rigid import finite3
    rng = np.random.default_rng(7)
    T, J = 120, 20
    body = rng.normal(scale=0.3, size=(T, J, 3)) + np.array([0.0, 0.0, 2.5])
    P = np.stack([body, body @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]).T + 0.2])
    P = P + rng.normal(scale=0.004, size=P.shape)
    P[1, ::5, 2] = np.nan
    usable = np.ones(P.shape[:3], bool)
    a = G.register_graph(P, usable, None, allow_swap=False, bias=False)
    b = G.register_graph(P, usable, None, allow_swap=False, bias=False, finite=finite3(P))
    assert a.registered.all()                 # the test means something: both registered
    assert a.world_from_camera.tobytes() == b.world_from_camera.tobytes()
    W = np.where(np.isfinite(a.world_from_camera), a.world_from_camera, 0.0)
    W[~a.registered] = np.eye(4)
    res = G.pair_residuals(P, usable, W, None)
    assert res and res == G.pair_residuals(P, usable, W, None, finite=finite3(P))


def test_rows_matmul_in_blocks_is_the_one_blas_call():
    """fusion.blas.rows_matmul: x @ m (3 x 3, plain or transposed) in blocks of rows (OpenBLAS
    on the calling thread), the one call's bits; no one-row remainder."""
    from fusion import blas
    rng = np.random.default_rng(30)
    n = blas.MAT_ROWS
    for N in (1, 7, n, n + 1, n + 2, 2 * n + 1, 3 * n + 5, 100_000):
        x = rng.normal(size=(N, 3)) * 2.0
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        for m in (R, R.T, rng.normal(size=(3, 3))):
            got = blas.rows_matmul(x, m)
            assert got.shape == (N, 3) and got.tobytes() == (x @ m).tobytes()
    x = rng.normal(size=(2 * n + 3, 3))
    x[5] = np.nan
    assert np.array_equal(blas.rows_matmul(x, R.T), x @ R.T, equal_nan=True)


def test_frame_medians_are_the_stacked_products_on_long_arrays():
    """pairwise._frame_medians on arrays longer than a block: the distances of the plain
    (N, 3) @ R.T product, bit for bit."""
    rng = np.random.default_rng(31)
    H, F, J = 2, 900, 25                          # 45,000 rows: several blocks
    Pa = rng.normal(size=(F, J, 3))
    Pb_h = rng.normal(size=(H, F, J, 3))
    M_h = rng.random((H, F, J)) > 0.2
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    t = rng.normal(size=3)
    med, d = PW._frame_medians(R, t, Pa, Pb_h, M_h)
    Y = (Pb_h.reshape(-1, 3) @ R.T).reshape(Pb_h.shape) + t - Pa[None]
    from fusion.rigid import norm3
    want = norm3(Y)
    assert d.tobytes() == want.tobytes()
    ref = PW.masked_median(want, M_h)
    assert med.tobytes() == np.where(np.isfinite(ref), ref, np.inf).tobytes()


def test_proposal_costs_in_column_blocks_rank_as_the_one_product(monkeypatch):
    """_proposal_costs' product in blocks of columns (OpenBLAS on the calling thread): the
    costs of the one product to rounding (1e-12), the same ranking."""
    rng = np.random.default_rng(32)
    F, J = 300, 25
    A = rng.normal(size=(F, J, 3)) * 0.3 + np.array([0.0, 0.0, 2.5])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    X = np.stack([(A - 0.1) @ R, (A[:, ::-1] - 0.1) @ R]) + rng.normal(size=(2, F, J, 3)) * 0.02
    M = rng.random((2, F, J)) > 0.15
    cnt = M.sum(-1)
    K = 120
    Rs = np.stack([np.linalg.qr(R.T + rng.normal(size=(3, 3)) * s)[0]
                   for s in rng.random(K) * 0.05])
    ts = rng.normal(size=(K, 3)) * 0.05 + 0.1
    got = PW._proposal_costs(Rs, ts, A, X, M, cnt, 6, 0.1)
    with monkeypatch.context() as m:
        m.setattr(PW, "COST_BLOCK", 10 ** 12)          # one product
        one = PW._proposal_costs(Rs, ts, A, X, M, cnt, 6, 0.1)
    assert np.allclose(got, one, rtol=1e-12, atol=0)
    assert np.array_equal(np.argsort(got, kind="stable"), np.argsort(one, kind="stable"))
