"""Rigid and similarity fits of point sets (Kabsch / Umeyama): the one implementation the
registration, the evaluation and the tools share."""
from __future__ import annotations

import numpy as np


def kabsch(P: np.ndarray, Q: np.ndarray, w: "np.ndarray | None" = None, scale=False):
    """Weighted rigid (optionally similarity) fit of point sets P -> Q, batched.

    P, Q: (..., N, 3); w: (..., N) weights (0 = ignore; points with a NaN are ignored too).
    Returns R (..., 3, 3), t (..., 3), s (...,) with Q ~ s R P + t; det R = +1.
    """
    P = np.asarray(P, np.float64)
    Q = np.asarray(Q, np.float64)
    if w is None:
        w = np.ones(P.shape[:-1])
    w = np.where(np.isfinite(P).all(-1) & np.isfinite(Q).all(-1), w, 0.0)
    P0 = np.nan_to_num(P)
    Q0 = np.nan_to_num(Q)
    ws = np.maximum(w.sum(-1, keepdims=True), 1e-12)
    mp = (w[..., None] * P0).sum(-2) / ws
    mq = (w[..., None] * Q0).sum(-2) / ws
    Pc, Qc = P0 - mp[..., None, :], Q0 - mq[..., None, :]
    H = np.einsum("...n,...ni,...nj->...ij", w, Pc, Qc)
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("...ij,...jk->...ik", U, Vt)))
    d = np.where(d == 0, 1.0, d)
    D = np.ones(S.shape)
    D[..., 2] = d
    R = np.einsum("...ji,...j,...kj->...ik", Vt, D, U)
    if scale:
        var = (w * (Pc ** 2).sum(-1)).sum(-1)
        s = (S * D).sum(-1) / np.maximum(var, 1e-12)
    else:
        s = np.ones(S.shape[:-1])
    t = mq - s[..., None] * np.einsum("...ij,...j->...i", R, mp)
    return R, t, s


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
