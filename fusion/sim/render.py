"""Image ray casting of the body primitives and the room, shared by depth and colour.

Only each primitive's projected bounding box is cast; the room (floor, four walls, ceiling
of a box around the origin) is static per camera and cast once.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .body import Bodies, hit_capsule, hit_ellipsoid


@dataclass(frozen=True)
class Room:
    half_size_m: float = 3.0      # walls at x, z = +-half_size
    height_m: float = 3.0


_RAY_CACHE: dict = {}


def pixel_rays(K) -> np.ndarray:
    """(H, W, 3) unit camera-space ray directions through the pixel centres (spec's model:
    x = (u - cx) z / fx, y = -(v - cy) z / fy)."""
    key = (K.width, K.height, K.fx, K.fy, K.cx, K.cy)
    rd = _RAY_CACHE.get(key)
    if rd is None:
        u = (np.arange(K.width) - K.cx) / K.fx
        v = -(np.arange(K.height) - K.cy) / K.fy
        rd = np.empty((K.height, K.width, 3))
        rd[..., 0] = u[None, :]
        rd[..., 1] = v[:, None]
        rd[..., 2] = 1.0
        rd /= np.linalg.norm(rd, axis=-1, keepdims=True)
        if len(_RAY_CACHE) > 16:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = rd
    return rd


def room_hits(K, cam_to_world: np.ndarray, room: Room):
    """Ray parameter t (H, W) of the room's surface seen from the camera (inside the box:
    the nearest exit), the world hit points (H, W, 3), and which face was hit
    (0 floor, 1 ceiling, 2 wall -x, 3 wall +x, 4 wall -z, 5 wall +z)."""
    rd = pixel_rays(K) @ cam_to_world[:3, :3].T
    o = cam_to_world[:3, 3]
    lo = np.array([-room.half_size_m, 0.0, -room.half_size_m])
    hi = np.array([room.half_size_m, room.height_m, room.half_size_m])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = (hi - o) / rd
        t_lo = (lo - o) / rd
    t_exit = np.where(rd > 0, t_hi, np.where(rd < 0, t_lo, np.inf))   # (H, W, 3)
    axis = np.argmin(t_exit, axis=-1)
    t = np.take_along_axis(t_exit, axis[..., None], -1)[..., 0]
    sign = np.take_along_axis(rd, axis[..., None], -1)[..., 0] > 0
    face = np.select([axis == 1, axis == 0, axis == 2], [np.where(sign, 1, 0),
                     np.where(sign, 3, 2), np.where(sign, 5, 4)])
    pts = o + t[..., None] * rd
    return t, pts, face


def _bbox(K, pts, r):
    """Pixel bounding box [v0, v1) x [u0, u1) of spheres of radius r around points (n, 3),
    camera space; None when all behind the camera."""
    z = pts[:, 2]
    if (z + r).max() <= 0.05:
        return None
    if (z - r).min() <= 0.05:
        return 0, K.height, 0, K.width
    uv = K.project(pts)
    m = K.fx * r / (z - r) + 2
    u0 = int(np.floor((uv[:, 0] - m).min()))
    u1 = int(np.ceil((uv[:, 0] + m).max())) + 1
    v0 = int(np.floor((uv[:, 1] - m).min()))
    v1 = int(np.ceil((uv[:, 1] + m).max())) + 1
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, K.width), min(v1, K.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


@dataclass
class BodyRaster:
    t: np.ndarray          # (H, W) ray parameter of the nearest body surface, inf: none
    prim: np.ndarray       # (H, W) primitive id (capsules then ellipsoids), -1: none
    normal: "np.ndarray | None" = None   # (H, W, 3) camera-space unit normals
    local: "np.ndarray | None" = None    # (H, W, 3) unit-sphere coordinates on ellipsoids


def raster_bodies(K, bodies: Bodies, shading: bool = False) -> BodyRaster:
    """Z-buffer the primitives of one frame (``bodies`` in camera space, F = 1)."""
    rd_all = pixel_rays(K)
    H, W = K.height, K.width
    tb = np.full((H, W), np.inf)
    pid = np.full((H, W), -1, np.int64)
    nrm = np.zeros((H, W, 3)) if shading else None
    loc = np.zeros((H, W, 3)) if shading else None
    nc = bodies.n_caps
    for p in range(bodies.n_prims):
        if p < nc:
            a, b, r = bodies.cap_a[0, p], bodies.cap_b[0, p], float(bodies.cap_r[p])
            box = _bbox(K, np.stack([a, b]), r)
        else:
            e = p - nc
            c, Minv = bodies.ell_c[0, e], bodies.ell_Minv[0, e]
            rad = float(bodies.ell_rad[0, e])
            box = _bbox(K, c[None], rad)
        if box is None:
            continue
        v0, v1, u0, u1 = box
        rd = rd_all[v0:v1, u0:u1]
        t = hit_capsule(rd, a, b, r) if p < nc else hit_ellipsoid(rd, c, Minv)
        cur = tb[v0:v1, u0:u1]
        win = t < cur
        if not win.any():
            continue
        cur[win] = t[win]
        pid[v0:v1, u0:u1][win] = p
        if shading:
            q = rd[win] * t[win][:, None]
            if p < nc:
                ba = b - a
                s = np.clip(((q - a) @ ba) / max(ba @ ba, 1e-12), 0, 1)
                n = q - (a + s[:, None] * ba)
            else:
                lc = (q - c) @ Minv.T
                loc[v0:v1, u0:u1][win] = lc
                n = lc @ Minv            # gradient of |Minv (q - c)|^2, up to a factor
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            nrm[v0:v1, u0:u1][win] = n
    return BodyRaster(tb, pid, nrm, loc)
