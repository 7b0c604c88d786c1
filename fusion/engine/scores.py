"""The confidence terms of the paper (spec section 2): R, O, D, F, S1 = R+O+D, S = S1+F.

Every function takes arrays shaped (C, T, J, ...) (or any leading shape) and is vectorised.
NaN in, NaN out where a sensor had no data at all for a joint in a frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..rigid import finite3, norm3
from ..take import INFERRED, TRACKED
from ..parallel import run_beside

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
    d[..., 1:, :] = norm3(positions[..., 1:, :, :] - positions[..., :-1, :, :])
    return d


def score_d(positions: np.ndarray, sigma: float, rho: float, min_motion_m: float,
            fps: float, valid: np.ndarray, d=None, dtype=np.float64) -> np.ndarray:
    """D, temporal smoothness, on (..., T, J, 3) positions in the sensor's own space.

    floor m = min_motion_m * 30 / fps (the threshold is per frame at 30 fps).
    D = 1 if d_t <= m (at rest) or d_t <= sigma * max(d_(t-1), m); 0.5 if up to
    rho * max(d_(t-1), m); else 0. Comparing with max(d_(t-1), m) makes a sudden jump from
    rest score 0 instead of 1 (ours). Where d_t is unknown (first frame, or the previous
    position missing) nothing can be judged: D = 1. Where d_t is known but d_(t-1) is not,
    d_(t-1) is taken as m.
    """
    m = float(min_motion_m) * 30.0 / float(fps)
    # d: displacements(positions) when the caller has them (they depend on the positions
    # only: a Re-fuse that changes sigma/rho reuses them)
    d = displacements(positions) if d is None else d
    # max(d_(t-1), m), m at the first frame (what fmax of a NaN previous gives)
    ref = np.empty_like(d)
    ref[..., :1, :] = m
    np.fmax(d[..., :-1, :], m, out=ref[..., 1:, :])
    # dtype: the values 0, 0.5, 1 and NaN are exact in float32 too (one pass, no cast)
    one, half, zero = (np.asarray(v, dtype) for v in (1.0, 0.5, 0.0))
    with np.errstate(invalid="ignore"):
        full = (d <= m) | (d <= sigma * ref) | np.isnan(d)
        out = np.where(full, one, np.where(d <= rho * ref, half, zero))
    return np.where(valid, out, np.asarray(np.nan, dtype))


def score_f(normals: np.ndarray, joints_world: np.ndarray, cam_centres: np.ndarray,
            valid: np.ndarray) -> np.ndarray:
    """F = max(0, n . v): n the outward unit normal (..., 3), NaN where no neighbourhood;
    v the unit vector from the joint to the sensor's centre (broadcast to joints_world).
    No usable normal: F = 0.5."""
    v = cam_centres - joints_world
    with np.errstate(invalid="ignore", divide="ignore"):
        v = v / norm3(v, keepdims=True)
        f = np.maximum(0.0, np.einsum("...k,...k->...", normals, v))
    f = np.where(np.isnan(f), F_NO_NORMAL, f)
    return np.where(valid, f, np.nan)


def combine(r, o, d, f) -> dict:
    s1 = r + o + d
    return {"R": r, "O": o, "D": d, "F": f, "S1": s1, "S": s1 + f}


# ----------------------------------------------------------------------------------------
# the scores stage: the terms that need no geometry (R, O, D, S1), and later F and S


@dataclass
class Scores:
    """The per-sensor terms in each sensor's own camera space (all (C, T, J) unless said)."""
    valid: np.ndarray        # bool: the sensor has a finite position for the joint
    available: np.ndarray    # (C, T) bool: the sensor has a skeleton in the frame
    has_depth: np.ndarray    # (C, T, 1) bool: a depth frame was decoded (O and F measured)
    R: np.ndarray            # float32, 0 / 0.5 / 1, NaN: no data
    O: np.ndarray            # float32, 1 where valid but no depth
    D: np.ndarray            # float32
    S1: np.ndarray           # float32, R + O + D: what registration trusts
    warnings: list = field(default_factory=list)


def position_terms(positions, states, surface_z, has_depth, depth_done, tol_m) -> tuple:
    """What ``measure`` reads of the evidence besides the motion terms: (valid, available,
    has_d, R, O) (R and O float32), from the positions, states and depth alone (no sigma
    or rho: a Re-fuse that changes those keeps them)."""
    P = positions
    valid = finite3(P)
    available = valid.any(axis=2)
    R = score_r(states, valid)
    has_d = has_depth[:, None, None] & depth_done[:, :, None]
    O = np.where(has_d, score_o(P[..., 2], surface_z.astype(np.float64), tol_m, valid),
                 np.where(valid, 1.0, np.nan))
    # R, O and D take the values 0, 0.5 and 1 only: float32 holds them (and their sums)
    # exactly, at half the memory of the take-long (C, T, J) arrays
    return valid, available, has_d, R.astype(np.float32), O.astype(np.float32)


def measure(positions, states, surface_z, has_depth, depth_done, fps, params,
            sensor_names, displacement=None, position_part=None) -> Scores:
    """R, O, D and S1 from the evidence arrays (no registration needed). displacement:
    displacements(positions) if the caller keeps them; position_part: position_terms of
    these arrays and params.occlusion_tol_m if the caller keeps them (read only)."""
    P = positions
    if position_part is None:
        position_part = position_terms(P, states, surface_z, has_depth, depth_done,
                                       params.occlusion_tol_m)
    valid, available, has_d, R, O = position_part
    D = score_d(P, params.sigma, params.rho, params.min_motion_m, fps, valid, displacement,
                dtype=np.float32)
    warnings = []
    if (~has_depth).any():
        missing = ", ".join(sensor_names[c] for c in np.flatnonzero(~has_depth))
        warnings.append(f"no depth stream for {missing}: O = 1 and F from the trusted "
                        "skeletons' torso normal (the actor's front) instead of the point cloud")
    return Scores(valid=valid, available=available, has_depth=has_d, R=R, O=O, D=D,
                  S1=R + O + D, warnings=warnings)


def final_terms(scores: Scores, normals, world_positions, centres, valid, sensor_has_depth,
                front) -> dict:
    """The result's terms dict (R, O, D, F, S1, S as (C, T, J) float32, NaN: no data) once
    the sensors are registered. F comes from the point-cloud normals (C, T, J, 3) where the
    sensor has depth, else from the actor's front (T, 3); valid is the registered validity."""
    C, T, J = valid.shape
    # per camera, so only the (T, J, 3) temporaries of the cameras in work are alive (the
    # cameras side by side, each into its own row: the same numbers)
    Fs = np.full((C, T, J), np.nan, np.float32)

    def one(c):
        n_c = (normals[c] if sensor_has_depth[c]
               else np.broadcast_to(front[:, None, :], (T, J, 3)))
        Fs[c] = score_f(n_c, world_positions[c], centres[c][:, None, :], valid[c])

    # the terms are kept in the result: float32 halves their memory on long takes
    def f32(a):
        # the terms are float32 already: no second copy
        return np.where(valid, a, np.nan).astype(np.float32, copy=False)
    # the cameras' F and the other terms' copies side by side (each job its own array)
    out = run_beside(*(lambda c=c: one(c) for c in range(C)),
                     *(lambda a=a: f32(a) for a in (scores.R, scores.O, scores.D)))
    return combine(*out[C:], Fs)
