"""Rigid and similarity fits of point sets (Kabsch / Umeyama): the one implementation the
registration, the evaluation and the tools share."""
from __future__ import annotations

import numpy as np


def norm3(v, keepdims: bool = False) -> np.ndarray:
    """|v| over a last axis of length 3: the same numbers as ``np.linalg.norm(v, axis=-1)``
    (the three squares summed in the order its reduction sums them; tests/core/test_rigid_norm.py
    checks the bits), several times faster on take-long arrays, which a reduction over a
    length-3 axis makes slow. Other shapes or dtypes go to np.linalg.norm."""
    v = np.asarray(v)
    if v.ndim < 2 or v.shape[-1] != 3 or v.dtype.kind != "f":
        return np.linalg.norm(v, axis=-1, keepdims=keepdims)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out = x * x
    out += y * y
    out += z * z
    np.sqrt(out, out=out)
    return out[..., None] if keepdims else out


def norm3_planes(a, b, out=None) -> np.ndarray:
    """norm3(a - b) for coordinate-major a, b (3, ...): the same operations, on contiguous
    coordinate planes instead of 3-strided columns (for float32 also the bits of the
    einsum norm; tests/core/test_fast_paths_middle.py checks both)."""
    d = np.subtract(a[0], b[0], out=out)
    d *= d
    t = np.subtract(a[1], b[1])
    t *= t
    d += t
    np.subtract(a[2], b[2], out=t)
    t *= t
    d += t
    return np.sqrt(d, out=d)


def finite3(v) -> np.ndarray:
    """``np.isfinite(v).all(-1)`` for a last axis of length 3, without the slow reduction
    over it (the same booleans)."""
    v = np.asarray(v)
    if v.ndim < 2 or v.shape[-1] != 3:
        return np.isfinite(v).all(-1)
    out = np.isfinite(v[..., 0])
    out &= np.isfinite(v[..., 1])
    out &= np.isfinite(v[..., 2])
    return out


def pose_inverse(m) -> np.ndarray:
    """The inverse of a 4x4 rigid pose [R t; 0 1] as [R^T -R^T t; 0 1], written out without
    LAPACK: OpenBLAS threads even a 4x4 inverse, and its idle threads then spin for a while
    and take a core from the engine's own pool. A matrix that is not rigid to 1e-9 (a
    scale, a shear, a bottom row other than 0 0 0 1, a NaN) gets np.linalg.inv."""
    m = np.asarray(m, np.float64)
    if m.shape != (4, 4):
        return np.linalg.inv(m)
    R, t = m[:3, :3], m[:3, 3]
    Rt = R.T.copy()
    # R R^T - I elementwise (no BLAS call): rigid to rounding, or the general inverse
    g = Rt[:, :, None] * Rt[:, None, :]
    g = g[0] + g[1] + g[2]
    if not (np.isfinite(m).all() and m[3, 0] == 0 and m[3, 1] == 0 and m[3, 2] == 0
            and m[3, 3] == 1 and np.abs(g - np.eye(3)).max() < 1e-9):
        return np.linalg.inv(m)
    out = np.eye(4)
    out[:3, :3] = Rt
    out[:3, 3] = -(Rt[:, 0] * t[0] + Rt[:, 1] * t[1] + Rt[:, 2] * t[2])
    return out


def kabsch(P: np.ndarray, Q: np.ndarray, w: "np.ndarray | None" = None, scale=False):
    """Weighted rigid (optionally similarity) fit of point sets P -> Q.

    P, Q: (..., N, 3); w: (..., N) weights (0 = ignore; points with a NaN are ignored too).
    Returns R (..., 3, 3), t (..., 3), s (...,) with Q ~ s R P + t; det R = +1. Leading
    dimensions are fitted one by one: every fit runs the same floating-point operations,
    whichever caller asks.
    """
    P = np.asarray(P, np.float64)
    Q = np.asarray(Q, np.float64)
    if P.ndim > 2:
        batch = P.shape[:-2]
        R, t, s = np.empty(batch + (3, 3)), np.empty(batch + (3,)), np.empty(batch)
        for i in np.ndindex(*batch):
            R[i], t[i], s[i] = kabsch(P[i], Q[i], None if w is None else w[i], scale)
        return R, t, s
    n = P.shape[0]
    w = np.ones(n) if w is None else np.asarray(w, np.float64)
    finite = np.isfinite(P).all(-1) & np.isfinite(Q).all(-1)
    if not finite.all():
        w = np.where(finite, w, 0.0)
        P, Q = np.nan_to_num(P), np.nan_to_num(Q)
    w = w / max(w.sum(), 1e-12)
    mp = w @ P
    mq = w @ Q
    a = P - mp
    b = Q - mq
    H = (a * w[:, None]).T @ b
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    D = np.diag([1.0, 1.0, d])   # the reflection fix: det R = +1 always
    R = Vt.T @ D @ U.T
    if scale:
        var = w @ (a ** 2).sum(-1)
        s = float((S[0] + S[1] + d * S[2]) / max(var, 1e-12))
    else:
        s = 1.0
    t = mq - s * (R @ mp)
    return R, t, np.asarray(s)


def degenerate(P: np.ndarray, w: "np.ndarray | None" = None) -> bool:
    """True when the points (N, 3) cannot fix a rotation: fewer than 3, or (near) collinear
    or coincident (a rank < 2 weighted covariance)."""
    P = np.asarray(P, np.float64)
    n = P.shape[0]
    if n < 3:
        return True
    w = np.ones(n) if w is None else np.asarray(w, np.float64)
    w = w / w.sum()
    a = P - w @ P
    sv = np.linalg.svd(a * np.sqrt(w)[:, None], compute_uv=False)
    return bool(sv.shape[0] < 2 or sv[1] < 1e-6 * max(sv[0], 1e-12) or sv[0] < 1e-9)


def kabsch_frames(A, B, M):
    """Per-frame rigid fits mapping A onto B, vectorised over frames (the registration fits
    every frame of a take under two label hypotheses: too many for one-by-one fits).
    A, B (F, J, 3) (NaN-free where M), M (F, J) bool. Returns R (F,3,3), t (F,3), ok (F,):
    ok False for fewer than 3 joints or a degenerate (collinear) frame."""
    w = M.astype(np.float64)
    n = w.sum(1)
    ok = n >= 3
    n = np.maximum(n, 1)
    A0 = np.where(M[..., None], A, 0.0)
    B0 = np.where(M[..., None], B, 0.0)
    ma = A0.sum(1) / n[:, None]
    mb = B0.sum(1) / n[:, None]
    a = (A0 - ma[:, None]) * w[..., None]
    b = (B0 - mb[:, None]) * w[..., None]
    H = np.einsum("fji,fjk->fik", a, b)
    U, S, Vt = np.linalg.svd(H)
    ok &= S[:, 1] > 1e-6 * np.maximum(S[:, 0], 1e-12)
    d = np.sign(np.linalg.det(np.einsum("fij,fjk->fik", np.swapaxes(Vt, 1, 2),
                                        np.swapaxes(U, 1, 2))))
    d[d == 0] = 1.0
    D = np.zeros((len(d), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.swapaxes(Vt, 1, 2) @ D @ np.swapaxes(U, 1, 2)
    t = mb - np.einsum("fij,fj->fi", R, ma)
    return R, t, ok



def kabsch_cov(H, ma, mb):
    """The rigid fit A -> B of one point set from its cross-covariance H = sum of
    (a - ma)(b - mb)^T (3, 3) and the means ma, mb (3,): the fit ``kabsch_frames`` makes of
    those points (the same SVD, reflection fix and degeneracy test), for a caller that sums
    H itself (e.g. from moments shared by several fits). Returns (R, t) or None when
    degenerate (collinear or coincident points)."""
    U, S, Vt = np.linalg.svd(H)
    if not S[1] > 1e-6 * max(S[0], 1e-12):
        return None
    V, Ut = Vt.T, U.T
    d = np.sign(np.linalg.det(V @ Ut)) or 1.0
    R = V @ np.diag([1.0, 1.0, d]) @ Ut
    return R, mb - R @ ma


# the point-pair sums a rigid fit needs (``point_sums``): q p^T (9, row-major q_i p_j),
# q (3), p (3), q q^T (6: xx yy zz xy xz yz), |p|^2 (1)
N_SUMS = 22


def point_sums(Q, P, out=None):
    """Per point pair (q -> p) the products whose sums fix a rigid fit and its residuals:
    Q, P (..., N, 3) -> (..., N_SUMS, N) (layout of ``N_SUMS``; zero rows stay zero),
    written into ``out`` if given."""
    qt = np.ascontiguousarray(np.swapaxes(Q, -1, -2))
    pt = np.ascontiguousarray(np.swapaxes(P, -1, -2))
    if out is None:
        out = np.empty(Q.shape[:-2] + (N_SUMS, Q.shape[-2]))
    for i in range(3):
        np.multiply(qt[..., i, None, :], pt, out=out[..., 3 * i:3 * i + 3, :])
    out[..., 9:12, :], out[..., 12:15, :] = qt, pt
    for k, (i, j) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
        np.multiply(qt[..., i, :], qt[..., j, :], out=out[..., 15 + k, :])
    np.einsum("...in,...in->...n", pt, pt, out=out[..., 21, :])
    return out


def kabsch_from_sums(S, n, check=True):
    """Rigid fits q -> p from summed ``point_sums`` (the same fit as ``kabsch`` on those
    points, with unit weights), vectorised: S (K, N_SUMS), n (K,) points. Returns R (K,3,3),
    t (K,3) (det R = +1) and ok (K,): False where ``degenerate`` would say so (fewer than 3
    points, collinear or coincident); None with ``check=False`` (the test skipped)."""
    nn = np.maximum(n, 1.0)[:, None]
    mq, mp = S[:, 9:12] / nn, S[:, 12:15] / nn
    H = S[:, :9].reshape(-1, 3, 3) / nn[..., None] - mq[:, :, None] * mp[:, None, :]
    U, _, Vt = np.linalg.svd(H)
    V, Ut = np.swapaxes(Vt, 1, 2), np.swapaxes(U, 1, 2)
    d = np.sign(np.linalg.det(np.matmul(V, Ut)))
    d[d == 0] = 1.0
    V[:, :, 2] *= d[:, None]                  # V diag(1, 1, d): the reflection fix
    R = np.matmul(V, Ut)
    t = mp - np.matmul(R, mq[..., None])[..., 0]
    if not check:
        return R, t, None
    # degenerate's test: the singular values of the centred points (sqrt of the
    # covariance's eigenvalues)
    qq = S[:, 15:21] / nn
    C = np.empty((len(S), 3, 3))
    for k, (i, j) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
        C[:, i, j] = C[:, j, i] = qq[:, k] - mq[:, i] * mq[:, j]
    sv = np.sqrt(np.maximum(np.linalg.eigvalsh(C)[:, ::-1], 0.0))
    ok = (n >= 3) & ~(sv[:, 1] < 1e-6 * np.maximum(sv[:, 0], 1e-12)) & ~(sv[:, 0] < 1e-9)
    return R, t, ok
