"""geometry._fronts (each sensor's torso front, sensor front, view and available frames,
sensors side by side) gives the bits of the stacked computation over all sensors."""
import numpy as np

from fusion.engine import normals as nrm
from fusion.engine.geometry import _fronts
from fusion.joints import KINECT_V1 as js
from fusion.parallel import thread_map
from fusion.rigid import finite3, norm3


def _stacked(Pw, valid, normals, centres, root):
    torso = nrm.torso_front(Pw, js)
    rn = normals[:, :, root]
    with np.errstate(invalid="ignore"):
        dot = np.sum(rn * torso, axis=-1)
        rn = np.where((dot < 0)[..., None], -rn, rn)
        good = finite3(rn) & (np.abs(dot) >= 0.5)
    sensor_front = np.where(good[..., None], rn, torso)
    with np.errstate(invalid="ignore", divide="ignore"):
        view = centres - Pw[:, :, root]
        view = view / norm3(view, keepdims=True)
    return torso, sensor_front, view, valid.any(axis=2)


def test_fronts_per_sensor_equal_the_stacked_computation():
    rng = np.random.default_rng(3)
    C, T, J = 3, 257, len(js.names)
    Pw = rng.normal(size=(C, T, J, 3)) + np.array([0.0, 1.0, 3.0])
    Pw[rng.random((C, T, J)) < 0.1] = np.nan               # missing joints
    Pw[2, 40:60] = np.nan                                   # a gap of whole frames
    valid = finite3(Pw) & (rng.random((C, T, J)) < 0.9)
    normals = rng.normal(size=(C, T, J, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    normals[rng.random((C, T, J)) < 0.3] = np.nan            # no neighbourhood
    centres = rng.normal(size=(C, T, 3))
    centres[1, 5] = Pw[1, 5, js.axis[0]]                    # a zero-length view ray
    root = js.axis[0]
    ref = _stacked(Pw, valid, normals, centres, root)
    torso, sensor_front, view = (np.full((C, T, 3), 7.0) for _ in range(3))
    available = np.zeros((C, T), bool)
    thread_map(lambda c: _fronts(c, Pw, valid, normals, centres, js, root, torso,
                                 sensor_front, view, available), range(C))
    for got, want in zip((torso, sensor_front, view, available), ref):
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)            # NaN where NaN, else the bits
    assert np.isnan(torso).any() and (~available).any()     # the masks were exercised
