"""fuse on hand-built takes without images: empty, all missing, tiny, mixed lengths."""
import numpy as np
import pytest

from fusion.take import Take, Camera, SkeletonStream, Intrinsics
from fusion.joints import KINECT_V1 as js
from fusion.engine import fuse, refuse, build_report
from fusion.params import FusionParams

K = Intrinsics(640, 480, 585.0, 585.0, 319.5, 239.5)


def _stream(F, seed=0, nan=False, shift=0.0):
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=0.3, size=(F, 1, 20, 3)) + [shift, 0, 2.5]
    st = np.full((F, 1, 20), 2, np.int8)
    if nan:
        p[:] = np.nan
        st[:] = 0
    return SkeletonStream(np.arange(F), 1_000_000 + np.arange(F) * 33_333,
                          np.zeros(1, np.int64), p, st, np.ones((F, 1), bool))


@pytest.mark.parametrize("F,nan", [(0, False), (1, False), (5, True), (5, False), (40, False)])
def test_tiny_takes(F, nan):
    take = Take("x", js, 30.0, [Camera("a", _stream(F, 1, nan), K),
                                Camera("b", _stream(F, 1, nan, 0.01), K)])
    res = fuse(take, FusionParams(method="paper"))
    assert res.positions.shape == (take.timeline.n_frames, 20, 3)
    assert any("no colour" in w for w in res.warnings) or F == 0
    rob = fuse(take)                                    # the robust default copes too
    assert rob.positions.shape == res.positions.shape
    if not nan and F:
        assert np.isfinite(rob.positions).all()
    rep = build_report(res)
    assert rep["frames"] == take.timeline.n_frames
    if nan:
        assert np.isnan(res.positions).all() and (res.source == -1).all()
    refuse(res, FusionParams(sigma=1.5))


def test_same_skeletons_register_to_identity():
    # one skeleton seen from another place (a rigid copy with 2 mm of sensor noise: an
    # exact copy is a copying mistake, below) registers to that place
    import dataclasses
    from fusion.engine.registration import rotation_angle_deg
    a = np.radians(30.0)
    R0 = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    t0 = np.array([1.0, 0.1, 0.5])
    s = _stream(40, 2)
    noise = np.random.default_rng(5).normal(scale=0.002, size=s.positions.shape)
    moved = dataclasses.replace(s, positions=(s.positions - t0) @ R0 + noise)  # R0^T (a - t0)
    take = Take("x", js, 30.0, [Camera("a", s, K), Camera("b", moved, K)])
    res = fuse(take, FusionParams(registration_bias=False))
    W = res.world_from_camera[1]
    assert rotation_angle_deg(W[:3, :3] @ R0.T) < 0.2 and np.allclose(W[:3, 3], t0, atol=0.005)
    assert res.residuals_mm["a->b"] < 6
    # the very same stream twice is a copying mistake, not a second sensor
    take = Take("x", js, 30.0, [Camera("a", s, K), Camera("b", _stream(40, 2), K)])
    res = fuse(take)
    # refused before registration (fusion.engine.duplicates) or by it
    assert "b" not in res.sensor_names or \
        res.registration_info["state"][1] in ("refused", "unreachable")
    assert any("same stream" in w for w in res.warnings)
