"""Depth samples around joints and the unified-point-cloud normals (spec sections 2 and 3).

Our implementation of the spec's unified point cloud: for every (camera, frame, joint) we
gather that camera's depth points within ``normal_radius_m`` of its *own* joint estimate and
keep only their moments relative to the estimate (count, sum, sum of outer products: 10
floats). After registration the moments are moved into the world frame (a rigid map changes
moments exactly: d' = R d) and summed over the sensors whose world joint estimates agree
within the radius; the SVD plane fit of that union is the eigenvector of the smallest
eigenvalue of its scatter matrix. Whole clouds are never built and no image is needed again.
"""
from __future__ import annotations

import math

import numpy as np

from ..parallel import thread_map

# Index of the 6 unique entries of a symmetric 3x3 matrix in the moment vector (after n, sx,
# sy, sz): xx, xy, xz, yy, yz, zz.
_IU = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])
MOMENTS = 10
_GRID = 24           # samples across a neighbourhood box, at most
_U16_MAX = np.iinfo(np.uint16).max


def depth_samples(depth_mm: np.ndarray, K, joints_cam: np.ndarray, radius_m: float,
                  window_px: int):
    """One depth frame, all joints at once.

    depth_mm (H, W) uint16; K the depth Intrinsics; joints_cam (J, 3) camera space (NaN rows
    allowed). Returns (surface_z (J,) median valid depth in a window_px x window_px window at
    each joint's projection, NaN when none; moments (J, 10) of the points within radius_m of
    each joint, relative to the joint).

    Runs once per depth frame on the decoding threads, with the GIL held between numpy
    calls: few, whole-frame calls (no per-joint loop, no errstate, no copy for a layout).
    """
    J = joints_cam.shape[0]
    H, W = depth_mm.shape[:2]
    surface = np.full(J, np.nan)
    mom = np.zeros((J, MOMENTS))
    ok = np.isfinite(joints_cam).all(axis=1) & (joints_cam[:, 2] > 0.1)
    if not ok.any():
        return surface, mom
    where = np.flatnonzero(ok)
    jc = joints_cam[where]
    # K.project's arithmetic, inline: every z here is > 0.1, so none of its NaN cases
    x, y, z = jc[:, 0], jc[:, 1], jc[:, 2]
    u0 = np.rint(K.cx + K.fx * x / z).astype(np.int64)
    v0 = np.rint(K.cy - K.fy * y / z).astype(np.int64)
    # the joints' pixel range: where every window and box below lies inside the image (the
    # usual case) the clamping and the in-image masks are skipped (they would change nothing)
    span = int(u0.min()), int(u0.max()), int(v0.min()), int(v0.max())
    # Every window and box below is a square of pixel rows x columns around a joint: the
    # rows (J, n) and columns (J, n) are computed once and broadcast, and the image is read
    # through flat indices (a 2-D fancy index costs several times more)
    flat = depth_mm.reshape(-1)
    surface[where] = _window_depth(flat, H, W, u0, v0, span, window_px)
    mom[where] = _box_moments(flat, H, W, K, jc, u0, v0, span, radius_m)
    return surface, mom


def _window_depth(flat, H, W, u0, v0, span, window_px):
    """The occlusion term's surface depth (m) at each joint's pixel (u0, v0): the median
    valid depth of the window_px x window_px window there (NaN: none, or the pixel is off
    the image). ``flat``: the (H, W) image's pixels; ``span``: the pixels' (u min, u max,
    v min, v max)."""
    umin, umax, vmin, vmax = span
    nj = len(u0)
    half = max(int(window_px) // 2, 0)
    o = np.arange(-half, half + 1)
    vr, ur = v0[:, None] + o, u0[:, None] + o
    if vmin - half >= 0 and vmax + half < H and umin - half >= 0 and umax + half < W:
        win = flat.take(vr[:, :, None] * W + ur[:, None, :]).reshape(nj, -1)
        good = win > 0
        inside = True
    else:
        inb = ((vr >= 0) & (vr < H))[:, :, None] & ((ur >= 0) & (ur < W))[:, None, :]
        win = flat.take(np.minimum(np.maximum(vr, 0), H - 1)[:, :, None] * W
                        + np.minimum(np.maximum(ur, 0), W - 1)[:, None, :]).reshape(nj, -1)
        good = inb.reshape(nj, -1) & (win > 0)
        inside = (u0 >= 0) & (u0 < W) & (v0 >= 0) & (v0 < H)
    # median of the valid pixels by sorting (invalid ones sorted to the end); nanmedian is
    # several times slower on these tiny windows. The two middle values of each row are
    # read in one gather (flat indices) and only they are made floats
    srt = np.sort(np.where(good, win, _U16_MAX), axis=1)
    k = good.sum(axis=1)
    base = np.arange(nj) * srt.shape[1]
    mid = srt.reshape(-1).take(np.concatenate([base + np.maximum(k - 1, 0) // 2,
                                               base + (np.maximum(k, 1) // 2 - (k == 0))]))
    mid = mid.astype(np.float64)
    return np.where((k > 0) & inside, (mid[:nj] + mid[nj:]) / 2000.0, np.nan)


def _box_moments(flat, H, W, K, jc, u0, v0, span, radius_m):
    """(J, 10) moments of the depth points within radius_m of each joint ``jc`` (J, 3)
    (camera space, z > 0.1, at pixel (u0, v0)), relative to the joint (see depth_samples)."""
    umin, umax, vmin, vmax = span
    nj = len(jc)
    z = jc[:, 2]
    # Neighbourhood: a pixel box that covers the sphere of radius_m at the joint's depth,
    # one common box size for all joints of the frame so the gather is one fancy index. Large
    # boxes are sampled on a grid of at most ~_GRID x _GRID pixels (a plane fit needs far fewer
    # than the thousands of pixels a close joint covers); moments are scaled by the stride^2
    # so that counts still estimate the number of depth points.
    r_px = radius_m * max(K.fx, K.fy) / z
    b = int(min(max(math.ceil(float(r_px.max())), 1), 400))
    stride = max(1, int(np.ceil(2 * b / _GRID)))
    r = np.arange(-b, b + 1, stride)
    # the box's pixels as (row, column, joint): the joint axis last, so the points of all
    # joints are rows of one (N, J, 3) array whose sum over the points is a sum over its
    # first axis (numpy adds the rows one after another, in point order)
    vr, ur = (v0[None, :] + r[:, None]), (u0[None, :] + r[:, None])        # (n, J)
    # float32 throughout: the moments are stored as float32 anyway, and the products of a
    # few hundred offsets of at most radius_m are far inside its precision; half the time
    f32 = np.float32
    if vmin - b >= 0 and vmax + int(r[-1]) < H and umin - b >= 0 and umax + int(r[-1]) < W:
        d = flat.take(vr[:, None, :] * W + ur[None, :, :]).astype(f32)
        d *= f32(0.001)
        inb = d > 0
    else:                                   # a box that leaves the image
        rin, cin = (vr >= 0) & (vr < H), (ur >= 0) & (ur < W)
        d = flat.take(np.minimum(np.maximum(vr, 0), H - 1)[:, None, :] * W
                      + np.minimum(np.maximum(ur, 0), W - 1)[None, :, :]).astype(f32)
        d *= f32(0.001)
        inb = d > 0
        inb &= rin[:, None, :] & cin[None, :, :]
    jc32 = jc.astype(f32)
    # (the products and sums below in place, each the operation the expression would do)
    dx = d / f32(K.fx)
    dy = dx if f32(K.fy) == f32(K.fx) else d / f32(K.fy)
    px = (ur.astype(f32) - f32(K.cx))[None, :, :] * dx
    px -= jc32[:, 0]
    py = -(vr.astype(f32) - f32(K.cy))[:, None, :] * dy
    py -= jc32[:, 1]
    pz = d - jc32[:, 2]
    s = px * px
    s += py * py
    s += pz * pz
    m = s <= f32(radius_m * radius_m)
    m &= inb
    N = m.shape[0] * m.shape[1]
    # the mask and the points side by side (N, J, 4): the count and the three sums are one
    # sum over the points (each still added row after row, in point order)
    P = np.empty((N, nj, 4), f32)
    mf = P[..., 0]
    mf[...] = m.reshape(N, nj)
    np.multiply(px.reshape(N, nj), mf, out=P[..., 1])
    np.multiply(py.reshape(N, nj), mf, out=P[..., 2])
    np.multiply(pz.reshape(N, nj), mf, out=P[..., 3])
    mm = np.empty((nj, MOMENTS))
    mm[:, :4] = P.sum(axis=0)
    # (J, 3, N) @ (J, N, 3): one product of a matrix with its own transpose per joint
    Pp = P[..., 1:]
    outer = np.matmul(Pp.transpose(1, 2, 0), Pp.transpose(1, 0, 2))
    mm[:, 4:] = outer.reshape(nj, 9)[:, [0, 1, 2, 4, 5, 8]]
    mm *= stride * stride
    return mm


def unpack(mom: np.ndarray):
    """(..., 10) -> n (...,), sum (..., 3), sum of outer products (..., 3, 3)."""
    return mom[..., 0], mom[..., 1:4], mom[..., 4:][..., _IU]


def transform_moments(mom: np.ndarray, R: np.ndarray):
    """Moments relative to a joint, rotated into the world frame: s' = R s, M' = R M R^T.
    mom (C, T, J, 10) float; R (C, 3, 3) or (C, T, 3, 3). Returns n, s, M in world axes."""
    n, s, M = unpack(mom.astype(np.float64))
    if R.ndim == 3:
        R = R[:, None, None]
    else:
        R = R[:, :, None]
    s2 = np.einsum("...ab,...b->...a", R, s)
    M2 = np.einsum("...ab,...bc,...dc->...ad", R, M, R)
    return n, s2, M2


def unified_normals(n, s, M, joints_world: np.ndarray, radius_m: float, min_points: int,
                    usable: np.ndarray):
    """Normal at each sensor's joint estimate from the union of all sensors' neighbourhoods
    whose estimates agree within radius_m.

    n (C,T,J), s (C,T,J,3), M (C,T,J,3,3) world-axis moments relative to each sensor's own
    world joint estimate joints_world (C,T,J,3); usable (C,T,J) bool: sensor may contribute.
    A sensor's patch joins only where its estimate and its points' centroid are both within
    radius_m of c's estimate. Returns (normals (C,T,J,3) unit, unoriented, NaN where fewer
    than min_points points;
    neighbourhood centres (C,T,J,3) world; count (C,T,J)).
    """
    C = n.shape[0]
    P = joints_world
    n = np.where(usable, n, 0.0)
    # where each sensor's gathered points lie (their centroid, world): a sensor's patch only
    # joins c's neighbourhood when that centroid is within the radius of c's joint estimate,
    # so a back sensor's points on the far side of the body (each within the radius of its
    # *own* estimate, but not of c's) do not turn c's plane fit into two parallel sheets
    with np.errstate(invalid="ignore", divide="ignore"):
        patch = P + s / np.where(n > 0, n, np.nan)[..., None]
    normal = np.empty(P.shape)
    centre = np.empty(P.shape)
    tot_n = np.zeros(n.shape)
    need = max(int(min_points), 3)

    def one(c):
        # sensor c's union and plane fit: they read the inputs and write only c's slices,
        # so the sensors run side by side (parallel.py) with the numbers of one thread
        tn = tot_n[c]
        ts = np.zeros(s.shape[1:])
        tM = np.zeros(M.shape[1:])
        for c2 in range(C):
            delta = P[c2] - P[c]                     # (T, J, 3): shift into c's frame
            with np.errstate(invalid="ignore"):
                agree = ((np.linalg.norm(delta, axis=-1) <= radius_m)
                         & (np.linalg.norm(patch[c2] - P[c], axis=-1) <= radius_m)
                         & usable[c2] & usable[c])
            if not agree.any():
                continue
            delta = np.where(agree[..., None], delta, 0.0)
            nn = np.where(agree, n[c2], 0.0)
            ss = np.where(agree[..., None], s[c2], 0.0)
            MM = np.where(agree[..., None, None], M[c2], 0.0)
            tn += nn
            ts += ss + nn[..., None] * delta
            tM += (MM + ss[..., :, None] * delta[..., None, :]
                   + delta[..., :, None] * ss[..., None, :]
                   + nn[..., None, None] * delta[..., :, None] * delta[..., None, :])
        enough = tn >= need
        safe = np.where(enough, tn, 1.0)
        mean = ts / safe[..., None]
        cov = tM / safe[..., None, None] - mean[..., :, None] * mean[..., None, :]
        cov = np.where(enough[..., None, None], cov, np.eye(3))
        _, vecs = np.linalg.eigh(cov)                # ascending eigenvalues
        normal[c] = np.where(enough[..., None], vecs[..., :, 0], np.nan)
        centre[c] = np.where(enough[..., None], P[c] + mean, np.nan)

    thread_map(one, range(C))
    return normal, centre, tot_n


def orient_away_from_axis(normals, centres, root, spine):
    """Flip normals to point away from the body's central axis (the line through root and
    spine). normals, centres (..., 3); root, spine (..., 3) broadcastable. Where the centre is
    on the axis (radial part < 1 mm) or the axis is unknown, the sign is left as is."""
    axis = spine - root
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
        rel = centres - root
        radial = rel - np.sum(rel * axis, axis=-1, keepdims=True) * axis
        dot = np.sum(normals * radial, axis=-1)
        strong = np.linalg.norm(radial, axis=-1) > 1e-3
    flip = strong & (dot < 0)
    return np.where(flip[..., None], -normals, normals)


def torso_front(positions, js) -> np.ndarray:
    """The actor's front from a skeleton (..., J, 3): (shoulder_l - shoulder_r) x up with up
    the mean of neck - root, normalised. With the Kinect's left = actor's left this points out
    of the chest. NaN where the joints are missing.

    Computed on (...) coordinate planes: the numbers of np.cross's products and differences,
    the norm's squares summed in order and each coordinate divided (tests/core/
    test_orient_chains.py checks the bits), without the (..., 3) slices of a take-long array,
    which run three elements at a time."""
    P = np.asarray(positions)
    if P.ndim == 2:                       # one skeleton: as a take of one frame
        return torso_front(P[None], js)[0]
    n = js.named
    sl, sr, hl, hr = n("shoulder_l"), n("shoulder_r"), n("hip_l"), n("hip_r")
    nk, rt = n("neck"), n("root")
    left, up = [], []
    for k in range(3):
        a = P[..., sl, k] - P[..., sr, k]
        a += P[..., hl, k] - P[..., hr, k]
        left.append(a)
        up.append(P[..., nk, k] - P[..., rt, k])
    f = np.empty(P.shape[:-2] + (3,), np.result_type(P, np.float64))
    tmp = np.empty(P.shape[:-2], f.dtype)
    for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):       # np.cross(left, up)
        np.multiply(left[i], up[j], out=f[..., k])
        np.multiply(left[j], up[i], out=tmp)
        f[..., k] -= tmp
    s = f[..., 0] * f[..., 0]
    s += f[..., 1] * f[..., 1]
    s += f[..., 2] * f[..., 2]
    np.sqrt(s, out=s)
    with np.errstate(invalid="ignore", divide="ignore"):
        for k in range(3):
            f[..., k] /= s
    return f
