"""Depth samples, moments in the world frame, unified normals and their sign."""
import numpy as np
import pytest

from fusion.take import Intrinsics
from fusion.engine import normals as N

K = Intrinsics(640, 480, 585.0, 585.0, 319.5, 239.5)


def _plane_depth(z0=2.0, slope=0.0):
    """Depth image (mm) of the plane z = z0 + slope * x (camera space)."""
    v, u = np.mgrid[0:480, 0:640].astype(float)
    # z = z0 + slope * (u - cx) z / fx  ->  z = z0 / (1 - slope (u - cx) / fx)
    z = z0 / (1.0 - slope * (u - K.cx) / K.fx)
    return np.round(z * 1000).astype(np.uint16)


def test_depth_samples_plane_normal_and_occlusion():
    depth = _plane_depth(2.0, slope=0.5)
    joints = np.array([[0.0, 0.0, 2.0], [0.0, 0.2, 2.3], [np.nan, np.nan, np.nan]])
    surf, mom = N.depth_samples(depth, K, joints, 0.08, 5)
    assert surf[0] == pytest.approx(2.0, abs=0.003)
    assert surf[1] == pytest.approx(2.0, abs=0.003)   # the plane lies 30 cm in front
    assert np.isnan(surf[2]) and mom[2, 0] == 0
    assert mom[0, 0] > 100                            # a full disc of points
    n, s, M = N.unpack(mom[:1])
    mean = s[0] / n[0]
    cov = M[0] / n[0] - np.outer(mean, mean)
    nrm = np.linalg.eigh(cov)[1][:, 0]
    expect = np.array([-0.5, 0.0, 1.0]) / np.sqrt(1.25)  # gradient of z - 0.5 x
    assert abs(abs(nrm @ expect) - 1) < 1e-3


def test_window_without_valid_depth():
    depth = np.zeros((480, 640), np.uint16)
    surf, mom = N.depth_samples(depth, K, np.array([[0.0, 0.0, 2.0]]), 0.08, 5)
    assert np.isnan(surf[0]) and mom[0, 0] == 0


def test_moments_transform_match_points():
    rng = np.random.default_rng(0)
    pts = rng.normal(scale=0.05, size=(50, 3))       # relative to a joint
    mom = np.zeros((1, 1, 1, 10))
    mom[..., 0] = len(pts)
    mom[..., 1:4] = pts.sum(0)
    o = pts.T @ pts
    mom[..., 4:] = o[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]
    a = np.radians(40)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    n, s, M = N.transform_moments(mom, R[None])
    q = pts @ R.T
    assert np.allclose(s[0, 0, 0], q.sum(0)) and np.allclose(M[0, 0, 0], q.T @ q)


def test_unified_normals_merge_agreeing_sensors_only():
    # two sensors' neighbourhoods of the same plane patch (z = 0 plane), one more sensor far
    rng = np.random.default_rng(1)
    C = 3
    P = np.array([[0, 0, 0], [0.01, 0, 0], [0.5, 0, 0]], float).reshape(C, 1, 1, 3)
    n = np.zeros((C, 1, 1)); s = np.zeros((C, 1, 1, 3)); M = np.zeros((C, 1, 1, 3, 3))
    for c in range(C):
        pts = np.c_[rng.uniform(-0.05, 0.05, (40, 2)), rng.normal(scale=1e-3, size=40)]
        if c == 2:
            pts = pts[:, [2, 1, 0]]                   # a wall facing x: would tilt the fit
        n[c], s[c], M[c] = len(pts), pts.sum(0), pts.T @ pts
    nrm, cen, cnt = N.unified_normals(n, s, M, P, 0.08, 10, np.ones((C, 1, 1), bool))
    assert cnt[0, 0, 0] == 80 and cnt[2, 0, 0] == 40
    assert abs(abs(nrm[0, 0, 0, 2]) - 1) < 1e-2
    assert abs(abs(nrm[2, 0, 0, 0]) - 1) < 1e-2
    few, _, _ = N.unified_normals(n, s, M, P, 0.08, 100, np.ones((C, 1, 1), bool))
    assert np.isnan(few).all()                        # under normal_min_points: no normal


def test_normal_sign_away_from_axis():
    root = np.array([0.0, 0.0, 2.0]); spine = np.array([0.0, 0.5, 2.0])
    # a patch on the front of the body (towards the camera at the origin: -z side)
    centre = np.array([[0.0, 0.2, 1.85], [0.15, 0.2, 2.0]])
    n = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])      # both pointing inwards
    out = N.orient_away_from_axis(n, centre, root, spine)
    assert np.allclose(out, [[0, 0, -1], [1, 0, 0]])
    out2 = N.orient_away_from_axis(-n, centre, root, spine)   # already outward: kept
    assert np.allclose(out2, [[0, 0, -1], [1, 0, 0]])


def test_torso_front_points_out_of_the_chest():
    from fusion.joints import KINECT_V1 as js
    p = np.zeros((len(js), 3))
    p[:, 2] = 2.0
    # actor facing the camera: the actor's left is the camera's -x (camera +x is its left)
    p[js.named("shoulder_l")] = [-0.2, 0.5, 2.0]; p[js.named("shoulder_r")] = [0.2, 0.5, 2.0]
    p[js.named("hip_l")] = [-0.1, 0.0, 2.0]; p[js.named("hip_r")] = [0.1, 0.0, 2.0]
    p[js.named("neck")] = [0, 0.5, 2.0]; p[js.named("root")] = [0, 0.0, 2.0]
    f = N.torso_front(p, js)
    assert np.allclose(f, [0, 0, -1])


def _samples_reference(depth, K, joints, radius, window):
    """depth_samples written out joint by joint and pixel by pixel (the point test in
    float32 as the function does; the sums in float64)."""
    H, W = depth.shape
    J = len(joints)
    surf, mom = np.full(J, np.nan), np.zeros((J, 10))
    ok = np.isfinite(joints).all(1) & (joints[:, 2] > 0.1)
    if not ok.any():
        return surf, mom
    r_px = radius * max(K.fx, K.fy) / joints[ok, 2]
    b = int(np.clip(np.ceil(r_px.max()), 1, 400))
    stride = max(1, int(np.ceil(2 * b / N._GRID)))
    f32 = np.float32
    for j in np.flatnonzero(ok):
        x, y, z = joints[j]
        u0, v0 = int(np.rint(K.cx + K.fx * x / z)), int(np.rint(K.cy - K.fy * y / z))
        h = window // 2
        vals = [int(depth[v, u]) for v in range(v0 - h, v0 + h + 1)
                for u in range(u0 - h, u0 + h + 1)
                if 0 <= v < H and 0 <= u < W and depth[v, u] > 0]
        if vals and 0 <= u0 < W and 0 <= v0 < H:
            surf[j] = np.median(vals) / 1000.0
        pts = []
        for v in range(v0 - b, v0 + b + 1, stride):
            for u in range(u0 - b, u0 + b + 1, stride):
                if not (0 <= v < H and 0 <= u < W) or depth[v, u] == 0:
                    continue
                d = f32(depth[v, u]) * f32(0.001)
                p = np.array([(f32(u) - f32(K.cx)) * (d / f32(K.fx)) - f32(x),
                              -(f32(v) - f32(K.cy)) * (d / f32(K.fy)) - f32(y),
                              d - f32(z)], f32)
                if p @ p <= f32(radius * radius):
                    pts.append(p.astype(float))
        if pts:
            q = np.array(pts)
            o = q.T @ q
            mom[j] = np.concatenate([[len(q)], q.sum(0),
                                     o[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]]) * stride ** 2
    return surf, mom


@pytest.mark.parametrize("radius,window", [(0.08, 5), (0.25, 3)])
def test_depth_samples_match_pixel_by_pixel(radius, window):
    # a bumpy surface with holes, joints near it, one at each image border (its box and
    # window partly outside), one missing, one behind the camera; the larger radius needs
    # a sampling stride
    rng = np.random.default_rng(3)
    v, u = np.mgrid[0:480, 0:640].astype(float)
    z = 2.0 + 0.02 * np.sin(u / 17.0) * np.cos(v / 23.0) + 0.002 * rng.normal(size=u.shape)
    depth = np.round(z * 1000).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.05] = 0
    pix = np.array([[320, 240], [100, 60], [2, 200], [637, 300], [400, 1], [500, 478]], float)
    zj = 2.02 + 0.005 * np.arange(len(pix))
    joints = np.stack([(pix[:, 0] - K.cx) * zj / K.fx, -(pix[:, 1] - K.cy) * zj / K.fy, zj], 1)
    joints = np.concatenate([joints, [[np.nan, 0, 2], [0, 0, -1.0]]])
    surf, mom = N.depth_samples(depth, K, joints, radius, window)
    ref_s, ref_m = _samples_reference(depth, K, joints, radius, window)
    assert np.array_equal(np.isnan(surf), np.isnan(ref_s))
    assert np.allclose(surf, ref_s, equal_nan=True, atol=1e-9)
    assert (ref_m[:6, 0] > 0).all()               # every placed joint found points
    # float32 sums of thousands of points: compared on the scale of their terms
    scale = ref_m[:, :1] * radius ** np.array([0, 1, 1, 1, 2, 2, 2, 2, 2, 2])
    assert np.all(np.abs(mom - ref_m) <= 1e-5 * scale)
    assert np.array_equal(mom[:, 0], ref_m[:, 0])


def test_unified_normals_same_on_one_thread_and_several(monkeypatch):
    # the sensors' unions run side by side (parallel.thread_map): the numbers must not
    # depend on how many threads run them
    from fusion import parallel
    rng = np.random.default_rng(7)
    C, T, J = 4, 30, 5
    P = rng.normal(scale=0.02, size=(C, T, J, 3)) + rng.normal(size=(1, T, J, 3))
    P[1, 3:6] = np.nan
    pts = rng.normal(scale=0.03, size=(C, T, J, 60, 3))
    n = np.full((C, T, J), 60.0)
    s = pts.sum(3)
    M = np.einsum("ctjni,ctjnk->ctjik", pts, pts)
    usable = rng.random((C, T, J)) < 0.8
    monkeypatch.setattr(parallel, "WORKERS", 1)
    one = N.unified_normals(n, s, M, P, 0.08, 10, usable)
    monkeypatch.setattr(parallel, "WORKERS", 4)
    many = N.unified_normals(n, s, M, P, 0.08, 10, usable)
    for a, b in zip(one, many):
        assert np.array_equal(a, b, equal_nan=True)
    assert np.isfinite(one[0]).any() and np.isnan(one[0]).any()


def test_depth_samples_inside_path_equals_border_path():
    # joints whose windows and boxes all lie inside the image take the unclamped path; the
    # same joints sampled together with one at the border (the clamped path, the same box
    # size: the border joint is further away) give the same bits, and the pixel-by-pixel
    # reference agrees with both
    rng = np.random.default_rng(5)
    v, u = np.mgrid[0:480, 0:640].astype(float)
    z = 2.0 + 0.03 * np.sin(u / 11.0) * np.cos(v / 19.0) + 0.002 * rng.normal(size=u.shape)
    depth = np.round(z * 1000).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.05] = 0
    pix = np.array([[320, 240], [150, 100], [500, 380], [200, 420]], float)
    zj = 2.01 + 0.004 * np.arange(len(pix))
    inner = np.stack([(pix[:, 0] - K.cx) * zj / K.fx, -(pix[:, 1] - K.cy) * zj / K.fy, zj], 1)
    edge = np.array([[(1 - K.cx) * 3.0 / K.fx, 0.0, 3.0]])        # at column 1, 3 m away
    for radius, window in [(0.08, 5), (0.25, 3)]:
        s1, m1 = N.depth_samples(depth, K, inner, radius, window)
        s2, m2 = N.depth_samples(depth, K, np.concatenate([inner, edge]), radius, window)
        assert np.array_equal(s1, s2[:4]) and np.array_equal(m1, m2[:4])
        ref_s, ref_m = _samples_reference(depth, K, inner, radius, window)
        assert np.allclose(s1, ref_s, atol=1e-9)
        scale = ref_m[:, :1] * radius ** np.array([0, 1, 1, 1, 2, 2, 2, 2, 2, 2])
        assert np.all(np.abs(m1 - ref_m) <= 1e-5 * scale)
