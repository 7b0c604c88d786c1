"""Take format v1: writer round trip, validation of take.json and skeleton.csv, images."""
import json
import os
import struct
import zlib

import numpy as np
import pytest

from fusion.errors import TakeError
from fusion.joints import KINECT_V1, KINECT_V2
from fusion.readers import load_take
from fusion.take import Intrinsics
from fusion.writer import TakeWriter

K_SMALL = Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)


def _rng_pose(rng, J):
    p = rng.normal(0, 0.3, (J, 3)) + (0, 0, 2.5)
    s = rng.integers(0, 3, J)
    p[s == 0] = np.nan
    return p, s


def write_sample(folder, rng=None, n=12, cams=("north", "east"), images=True):
    """A small take: 2 cameras, 2 bodies in some frames, a dropped frame, depth + colour."""
    rng = rng or np.random.default_rng(0)
    J = len(KINECT_V1)
    truth = {}
    with TakeWriter(folder, "kinect_v1", 30.0) as w:
        for ci, c in enumerate(cams):
            T = np.eye(4)
            T[:3, 3] = (ci, 0.5, -1)
            w.add_camera(c, depth_intrinsics=K_SMALL, extrinsics=T,
                         depth=images, color=images, color_ext=".png")
        for ci, c in enumerate(cams):
            rows = []
            for f in range(n):
                if ci == 1 and f == 5:
                    continue   # dropped frame
                ts = 1_000_000 + round(f * 1e6 / 30) + ci * 7000
                for body in ((3, 9) if f % 4 == 0 else (3,)):
                    p, s = _rng_pose(rng, J)
                    w.write_skeleton(c, f, ts, body, p, s)
                    rows.append((f, ts, body, p, s))
                if images:
                    w.write_depth(c, f, rng.integers(0, 5000, (24, 32)).astype(np.uint16))
                    w.write_color(c, f, rng.integers(0, 255, (24, 32, 3)).astype(np.uint8))
            truth[c] = rows
    return truth


def test_writer_round_trip_exact(tmp_path):
    truth = write_sample(tmp_path / "t")
    take = load_take(tmp_path / "t")
    assert take.joint_set is KINECT_V1 and take.fps == 30.0
    assert [c.name for c in take.cameras] == ["north", "east"]
    for cam in take.cameras:
        rows = truth[cam.name]
        s = cam.skeleton
        assert list(s.body_ids) == [3, 9]
        frames = sorted({r[0] for r in rows})
        assert list(s.frames) == frames
        for f, ts, body, p, st in rows:
            i = frames.index(f)
            b = list(s.body_ids).index(body)
            assert s.timestamps_us[i] == ts
            assert s.present[i, b]
            np.testing.assert_array_equal(s.positions[i, b], p)   # exact, NaN included
            np.testing.assert_array_equal(s.states[i, b], st)
        # body 9 only in frames 0, 4, 8: absent elsewhere
        assert s.present[:, 1].sum() == 3
        assert np.isnan(s.positions[~s.present[:, 1], 1]).all()
        assert cam.streams == ["skeleton", "depth", "color"]
        assert cam.extrinsics is not None and cam.depth_intrinsics == K_SMALL
    assert take.cameras[1].extrinsics[0, 3] == 1.0


def test_writer_images_round_trip(tmp_path):
    folder = tmp_path / "t"
    with TakeWriter(folder, "kinect_v1", 30.0) as w:
        w.add_camera("a", depth_intrinsics=K_SMALL, color_ext=".png")
        P = np.zeros((20, 3)) + (0, 0, 2)
        w.write_skeleton("a", 0, 0, 0, P, np.full(20, 2))
        d = np.arange(24 * 32, dtype=np.uint16).reshape(24, 32) * 7
        c = np.random.default_rng(1).integers(0, 255, (24, 32, 3)).astype(np.uint8)
        w.write_depth("a", 0, d)
        w.write_color("a", 0, c)
    take = load_take(folder / "take.json")
    cam = take.camera("a")
    np.testing.assert_array_equal(cam.read_depth(0), d)
    np.testing.assert_array_equal(cam.read_color(0), c)   # PNG: lossless
    with pytest.raises(TakeError, match="missing"):
        cam.read_depth(1)


def test_writer_refuses_bad_calls(tmp_path):
    w = TakeWriter(tmp_path / "t", "kinect_v1", 30)
    w.add_camera("a", depth=False, color=False)
    P, S = np.zeros((20, 3)), np.full(20, 2)
    w.write_skeleton("a", 1, 100, 0, P, S)
    with pytest.raises(TakeError, match="non-decreasing"):
        w.write_skeleton("a", 0, 200, 0, P, S)
    with pytest.raises(TakeError, match="not after"):
        w.write_skeleton("a", 2, 100, 0, P, S)
    with pytest.raises(TakeError, match="differs"):
        w.write_skeleton("a", 1, 101, 1, P, S)
    with pytest.raises(TakeError, match="twice"):
        w.write_skeleton("a", 1, 100, 0, P, S)
    with pytest.raises(TakeError, match=r"\(20, 3\)"):
        w.write_skeleton("a", 3, 300, 0, P[:5], S)
    with pytest.raises(TakeError, match="no camera"):
        w.write_skeleton("b", 3, 300, 0, P, S)
    with pytest.raises(TakeError, match="depth=False"):
        w.write_depth("a", 1, np.zeros((480, 640), np.uint16))
    with pytest.raises(TakeError, match="invalid"):
        w.add_camera("bad name")
    with pytest.raises(TakeError, match="rigid|orthonormal"):
        w.add_camera("c", extrinsics=np.diag([2.0, 1, 1, 1]))
    w.close()
    m = json.loads((tmp_path / "t" / "take.json").read_text())
    assert "depth" not in m["cameras"][0] and "color" not in m["cameras"][0]


def test_writer_no_manifest_after_exception(tmp_path):
    with pytest.raises(RuntimeError):
        with TakeWriter(tmp_path / "t", "kinect_v1", 30) as w:
            w.add_camera("a")
            raise RuntimeError("simulator failed")
    assert not (tmp_path / "t" / "take.json").exists()
