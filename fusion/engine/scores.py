"""The confidence terms of the paper (spec section 2): R, O, D, F, S1 = R+O+D, S = S1+F.

Every function takes arrays shaped (C, T, J, ...) (or any leading shape) and is vectorised.
NaN in, NaN out where a sensor had no data at all for a joint in a frame.
"""
from __future__ import annotations

import numpy as np

from ..take import INFERRED, TRACKED

# F when a joint has no usable neighbourhood in the unified point cloud (spec 2)
F_NO_NORMAL = 0.5


def score_r(states: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """R: 0 not tracked, 0.5 inferred, 1 tracked; NaN where the sensor has no data."""
    r = np.where(states == TRACKED, 1.0, np.where(states == INFERRED, 0.5, 0.0))
    return np.where(valid, r, np.nan)


def score_o(joint_z: np.ndarray, surface_z: np.ndarray, tol_m: float,
            valid: np.ndarray) -> np.ndarray:
    """O: 0 when the depth surface lies in front of the joint by more than ``tol_m``, else 1.

    ``surface_z`` is the robust (median) depth at the joint's projection, NaN where there was
    no valid reading or no depth stream: that counts as not occluded (O = 1).
    """
    with np.errstate(invalid="ignore"):
        occluded = surface_z < joint_z - tol_m
    return np.where(valid, np.where(occluded, 0.0, 1.0), np.nan)


def displacements(positions: np.ndarray) -> np.ndarray:
    """d_t = |p_t - p_(t-1)| along axis -3 (frames) of (..., T, J, 3); NaN at t = 0 or where
    either position is missing."""
    d = np.full(positions.shape[:-1], np.nan)
    d[..., 1:, :] = np.linalg.norm(positions[..., 1:, :, :] - positions[..., :-1, :, :], axis=-1)
    return d


def score_d(positions: np.ndarray, sigma: float, rho: float, min_motion_m: float,
            fps: float, valid: np.ndarray) -> np.ndarray:
    """D, temporal smoothness, on (..., T, J, 3) positions in the sensor's own space.

    floor m = min_motion_m * 30 / fps (the threshold is per frame at 30 fps).
    D = 1 if d_t <= m (at rest) or d_t <= sigma * max(d_(t-1), m); 0.5 if up to
    rho * max(d_(t-1), m); else 0. Comparing with max(d_(t-1), m) makes a sudden jump from
    rest score 0 instead of 1 (ours). Where d_t is unknown (first frame, or the previous
    position missing) nothing can be judged: D = 1. Where d_t is known but d_(t-1) is not,
    d_(t-1) is taken as m.
    """
    m = float(min_motion_m) * 30.0 / float(fps)
    d = displacements(positions)
    prev = np.full_like(d, np.nan)
    prev[..., 1:, :] = d[..., :-1, :]
    ref = np.fmax(prev, m)          # fmax: NaN prev -> m
    with np.errstate(invalid="ignore"):
        out = np.where(d <= m, 1.0,
                       np.where(d <= sigma * ref, 1.0,
                                np.where(d <= rho * ref, 0.5, 0.0)))
    out = np.where(np.isnan(d), 1.0, out)
    return np.where(valid, out, np.nan)


def score_f(normals: np.ndarray, joints_world: np.ndarray, cam_centres: np.ndarray,
            valid: np.ndarray) -> np.ndarray:
    """F = max(0, n . v): n the outward unit normal (..., 3), NaN where no neighbourhood;
    v the unit vector from the joint to the sensor's centre (broadcast to joints_world).
    No usable normal: F = 0.5."""
    v = cam_centres - joints_world
    with np.errstate(invalid="ignore", divide="ignore"):
        v = v / np.linalg.norm(v, axis=-1, keepdims=True)
        f = np.maximum(0.0, np.einsum("...k,...k->...", normals, v))
    f = np.where(np.isnan(f), F_NO_NORMAL, f)
    return np.where(valid, f, np.nan)


def combine(r, o, d, f) -> dict:
    s1 = r + o + d
    return {"R": r, "O": o, "D": d, "F": f, "S1": s1, "S": s1 + f}
