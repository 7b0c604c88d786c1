"""Kabsch on known transforms, robustness, det +1, and chaining over a 360-degree turn."""
import numpy as np
import pytest

from fusion.engine import registration as G


def _rot(axis, deg):
    a = np.radians(deg)
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def test_kabsch_exact():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(20, 3))
    R0, t0 = _rot([0.2, 1, 0.1], 73), np.array([0.5, -1.0, 2.0])
    R, t = G.kabsch(src, src @ R0.T + t0)
    assert np.allclose(R, R0, atol=1e-9) and np.allclose(t, t0, atol=1e-9)


def test_kabsch_noise_and_outliers():
    rng = np.random.default_rng(2)
    src = rng.uniform(-0.5, 0.5, size=(200, 3))
    R0, t0 = _rot([0, 1, 0], 135), np.array([2.0, 0.1, 3.0])
    dst = src @ R0.T + t0 + rng.normal(scale=0.01, size=src.shape)
    dst[:20] += rng.uniform(0.2, 0.5, size=(20, 3))      # 10 % gross outliers (mirrored joints)
    plain = G.kabsch(src, dst)
    R, t, inl, rms = G.robust_kabsch(src, dst)
    err_plain = G.rotation_angle_deg(plain[0] @ R0.T)
    err = G.rotation_angle_deg(R @ R0.T)
    assert err < 1.0 and np.linalg.norm(t - t0) < 0.01
    assert err < err_plain                       # trimming helped
    assert inl[:20].sum() <= 2                   # the outliers were dropped
    assert rms < 0.03


def test_kabsch_reflection_gives_rotation():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(30, 3))
    dst = src * np.array([-1.0, 1.0, 1.0])       # a mirror: no rotation maps it exactly
    R, t = G.kabsch(src, dst)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)


def test_kabsch_degenerate():
    assert G.kabsch(np.zeros((2, 3)), np.zeros((2, 3))) is None
    line = np.outer(np.arange(5.0), [1, 2, 3])
    assert G.kabsch(line, line + 1) is None


def _ring(C=4, T=120, J=12, seed=0, noise=0.003):
    """C sensors on a circle looking at an actor who turns 360 degrees. Each sensor's view:
    camera-space joints. usable: only the two sensors nearest the actor's front see it."""
    rng = np.random.default_rng(seed)
    body = rng.uniform(-0.3, 0.3, size=(J, 3)) + np.array([0, 0.0, 0])
    W = []
    for c in range(C):
        yaw = 360.0 * c / C
        R = _rot([0, 1, 0], yaw)
        centre = R @ np.array([0, 0, -2.5])       # camera at 2.5 m, looking at the origin
        W.append(G.to_matrix(R, centre))
    W = np.array(W)
    P = np.zeros((C, T, J, 3))
    usable = np.zeros((C, T, J), bool)
    for t in range(T):
        heading = 360.0 * t / T
        Rb = _rot([0, 1, 0], heading)
        pts = body @ Rb.T + rng.normal(scale=0.05, size=3) * [1, 0, 1]
        front = Rb @ np.array([0, 0, -1.0])
        for c in range(C):
            Rc, tc = W[c][:3, :3], W[c][:3, 3]
            P[c, t] = (pts - tc) @ Rc + rng.normal(scale=noise, size=pts.shape)
            to_cam = tc / np.linalg.norm(tc)
            usable[c, t] = np.dot(front, to_cam) > 0.3   # faced: within ~72 deg
    return P, usable, W


def test_chaining_over_360_turn():
    P, usable, Wtrue = _ring()
    faced = usable.any(axis=2)
    # sensors 0 and 2 (opposite) are never faced together: no direct transform
    assert not (faced[0] & faced[2]).any()
    pairs = G.pairwise(P, usable, 3)
    assert (0, 2) not in pairs and (0, 1) in pairs and (1, 2) in pairs
    W, parent = G.chain(pairs, 4, 0)
    assert np.isfinite(W).all()
    assert parent[2] in (1, 3)                  # reached through an intermediary
    # compare with the truth expressed in sensor 0's space
    rel_true = np.linalg.inv(Wtrue[0]) @ Wtrue
    for c in range(4):
        assert G.rotation_angle_deg(W[c][:3, :3] @ rel_true[c][:3, :3].T) < 1.0
        assert np.linalg.norm(W[c][:3, 3] - rel_true[c][:3, 3]) < 0.02
    res = G.residuals_mm(P, usable, W, 3)
    assert all(v < 15 for v in res.values())


def test_unreachable_sensor_left_out():
    P, usable, _ = _ring()
    usable[3] = False
    usable[2] = False
    W, _ = G.chain(G.pairwise(P, usable, 3), 4, 0)
    assert np.isfinite(W[1]).all() and not np.isfinite(W[2]).any() and not np.isfinite(W[3]).any()


def test_per_frame_registration_is_stable():
    P, usable, _ = _ring(noise=0.002)
    W, _ = G.chain(G.pairwise(P, usable, 3), 4, 0)
    Wt = G.per_frame(P, usable, W, 3, 0)
    dt = np.linalg.norm(Wt[..., :3, 3] - W[:, None, :3, 3], axis=-1)
    ang = G.rotation_angle_deg(np.einsum("ctba,cbd->ctad", Wt[..., :3, :3], W[:, :3, :3]))
    # one Kabsch fit on 12 joints with 2 mm noise moves a camera 2.5 m away by ~1 cm: per-frame
    # poses scatter around the take-level ones by that, but never drift or jump further
    assert np.median(dt) < 0.015 and dt.max() < 0.05 and ang.max() < 2.0
    assert np.allclose(Wt[0], np.eye(4))         # the reference stays the reference


def test_residuals_ignore_what_the_fit_ignores():
    # Two sensors 1 cm apart on 200 joint observations, and 5 % mirrored-like outliers
    # 60 cm off: the residual reports the registration (about 10 mm), not the outliers.
    rng = np.random.default_rng(4)
    P = np.zeros((2, 20, 10, 3))
    P[0] = rng.normal(0, 0.3, (20, 10, 3)) + [0, 0, 2.5]
    P[1] = P[0] + [0.01, 0, 0]
    P[1, :1] += [0.6, 0, 0]                                  # one bad frame of 10 joints
    usable = np.ones((2, 20, 10), bool)
    res = G.residuals_mm(P, usable, np.stack([np.eye(4)] * 2), 3)
    assert res[(0, 1)] == pytest.approx(10.0, abs=0.5)
    d = np.linalg.norm(P[1] - P[0], axis=-1)
    assert np.sqrt(np.mean(d ** 2)) * 1000 > 100              # what a plain RMS would say
