"""The geometry stage: the registered sensors' skeletons in the world frame, the sensor
centres, the unified point-cloud normals (spec 2's F) and each sensor's idea of the actor's
front and of the direction to itself. Plain arrays in, one ``Geometry`` out."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rigid import finite3, norm3
from . import normals as nrm
from ..parallel import thread_map
from .registration import Registration

# The normals work on blocks of frames so their temporaries stay small on long takes.
BLOCK = 256


@dataclass
class Geometry:
    """World-frame arrays of the registered sensors (NaN for unregistered ones)."""
    positions: np.ndarray     # (C, T, J, 3) world positions
    valid: np.ndarray         # (C, T, J) bool: finite and the sensor registered
    available: np.ndarray     # (C, T) bool: a registered skeleton in the frame
    centres: np.ndarray       # (C, T, 3) sensor centres
    normals: np.ndarray       # (C, T, J, 3) float32 unified normals, NaN: none
    torso: np.ndarray         # (C, T, 3) each skeleton's torso front
    sensor_front: np.ndarray  # (C, T, 3) root normal signed by the torso (else the torso)
    view: np.ndarray          # (C, T, 3) unit vectors from the actor's root to the sensor


def apply_transforms(W, P):
    """W (C,4,4) or (C,T,4,4); P (C,T,J,3) -> world points."""
    # per sensor into one output, the sensors side by side: the numbers of the one batched
    # einsum (tests/core/test_engine_small.py), without its take-long temporaries
    out = np.empty(P.shape, np.result_type(W, P))

    def one(c):
        if W.ndim == 3:
            np.einsum("ab,tjb->tja", W[c, :3, :3], P[c], out=out[c])
            out[c] += W[c, None, None, :3, 3]
        else:
            np.einsum("tab,tjb->tja", W[c, :, :3, :3], P[c], out=out[c])
            out[c] += W[c, :, None, :3, 3]
    thread_map(one, range(P.shape[0]))
    return out


def geometry(reg: Registration, positions, valid, has_depth, moments, sensor_has_depth,
             params, js) -> Geometry:
    """World positions, sensor centres, unified normals, each sensor's front and view.
    has_depth (C, T, 1) bool per frame, sensor_has_depth (C,) per sensor."""
    P = positions
    C, T, J = P.shape[:3]
    W, Wt, reach = reg.world_from_camera, reg.world_from_camera_t, reg.reach
    Wsafe = np.where(reach[:, None, None], W, np.eye(4))
    Wuse = Wsafe if Wt is None else np.where(reach[:, None, None, None], Wt, np.eye(4))
    Pw = apply_transforms(Wuse, P)
    Pw[~reach] = np.nan
    valid = valid & reach[:, None, None]
    centres = (Wuse[:, :3, 3][:, None, :].repeat(T, axis=1) if Wt is None
               else Wuse[:, :, :3, 3])                                # (C, T, 3)
    root, top = js.axis[0], js.axis[-1]
    normals = np.full((C, T, J, 3), np.nan, np.float32)   # unit vectors: float32 is plenty
    if sensor_has_depth.any():
        contrib = valid & has_depth
        for a in range(0, T, BLOCK):
            b = min(T, a + BLOCK)
            Rm = Wuse[:, :3, :3] if Wt is None else Wuse[:, a:b, :3, :3]
            n, s, M = nrm.transform_moments(moments[:, a:b], Rm)
            un, cen, _ = nrm.unified_normals(n, s, M, Pw[:, a:b], params.normal_radius_m,
                                             params.normal_min_points, contrib[:, a:b])
            normals[:, a:b] = nrm.orient_away_from_axis(
                un, cen, Pw[:, a:b, root][:, :, None], Pw[:, a:b, top][:, :, None])
    # each sensor's idea of the actor's front: its root normal, signed by its torso normal
    # (and the torso normal itself where the root has no usable neighbourhood or the plane
    # fit is more than 60 degrees off the torso's); and its view of the actor
    torso, sensor_front, view = (np.empty((C, T, 3)) for _ in range(3))
    available = np.empty((C, T), bool)
    # per sensor, the sensors side by side: every step is per frame (the numbers of the
    # stacked computation), and the gathers of a few joints from the take-long positions
    # are the stage's longest serial stretch otherwise
    thread_map(lambda c: _fronts(c, Pw, valid, normals, centres, js, root, torso,
                                 sensor_front, view, available), range(C))
    return Geometry(positions=Pw, valid=valid, available=available, centres=centres,
                    normals=normals, torso=torso, sensor_front=sensor_front, view=view)


def _fronts(c, Pw, valid, normals, centres, js, root, torso, sensor_front, view, available):
    """Sensor c's torso front, sensor front, view and available frames, into the outputs."""
    torso[c] = tc = nrm.torso_front(Pw[c], js)                        # (T, 3)
    rn = normals[c, :, root]
    with np.errstate(invalid="ignore"):
        dot = np.sum(rn * tc, axis=-1)
        rn = np.where((dot < 0)[..., None], -rn, rn)
        good = finite3(rn) & (np.abs(dot) >= 0.5)
    sensor_front[c] = np.where(good[..., None], rn, tc)
    with np.errstate(invalid="ignore", divide="ignore"):
        v = centres[c] - Pw[c, :, root]
        view[c] = v / norm3(v, keepdims=True)
    available[c] = valid[c].any(axis=1)
