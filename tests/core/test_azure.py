"""Azure Kinect body tracking JSON (offline_processor output) reader."""
import json

import numpy as np
import pytest

from fusion.errors import TakeError
from fusion.joints import AZURE_KINECT
from fusion.readers import load_take

J = 32


def offline_doc(n=5, t0=1_000_000, bodies=(1,), conf=True, seed=0, drop=(), calib=None):
    """A document shaped like offline_processor's output (plus optional confidences)."""
    rng = np.random.default_rng(seed)
    frames, truth = [], {}
    for f in range(n):
        if f in drop:
            continue
        bl = []
        for b in bodies:
            P = rng.normal(0, 300, (J, 3)) + (0, 0, 2500)
            c = rng.integers(0, 4, J).tolist()
            body = {"body_id": b, "joint_positions": P.tolist(),
                    "joint_orientations": [[1, 0, 0, 0]] * J}
            if conf:
                body["joint_confidences"] = c
            bl.append(body)
            truth[(f, b)] = (P, c)
        frames.append({"timestamp_usec": t0 + f * 33333, "frame_id": f,
                       "num_bodies": len(bl), "bodies": bl})
    doc = {"k4abt_sdk_version": "1.1.2", "source_file": "x.mkv",
           "joint_names": list(AZURE_KINECT.names), "bone_list": [], "frames": frames}
    if calib is not None:
        doc["camera_calibration"] = calib
    return doc, truth


def _write(path, doc):
    path.write_text(json.dumps(doc, indent=4))
    return path


def test_axes_units_and_confidences(tmp_path):
    doc, truth = offline_doc(bodies=(1, 2))
    p = _write(tmp_path / "master.json", doc)
    take = load_take(p)
    assert take.joint_set is AZURE_KINECT and take.fps == 30.0
    cam = take.cameras[0]
    assert cam.name == "master" and cam.streams == ["skeleton"]
    s = cam.skeleton
    assert list(s.body_ids) == [1, 2] and len(s) == 5
    assert list(s.timestamps_us) == [1_000_000 + f * 33333 for f in range(5)]
    for (f, b), (P, c) in truth.items():
        bi = list(s.body_ids).index(b)
        want_state = np.array([0, 1, 2, 2])[c]
        np.testing.assert_array_equal(s.states[f, bi], want_state)
        conv = np.stack([-P[:, 0] / 1000, -P[:, 1] / 1000, P[:, 2] / 1000], axis=1)
        ok = want_state > 0
        np.testing.assert_allclose(s.positions[f, bi][ok], conv[ok], rtol=0, atol=1e-12)
        assert np.isnan(s.positions[f, bi][~ok]).all()
    # default intrinsics (no calibration in the file), with a warning
    assert (cam.depth_intrinsics.width, cam.depth_intrinsics.fx) == (640, 504.0)
    assert any("no camera_calibration" in w for w in take.warnings)


def test_no_confidences_means_tracked_and_calibration(tmp_path):
    calib = {"depth_camera": {"resolution_width": 512, "resolution_height": 512,
                              "intrinsics": {"parameters": {"fx": 251.1, "fy": 251.2,
                                                            "cx": 255.5, "cy": 256.5}}}}
    doc, _ = offline_doc(conf=False, calib=calib)
    take = load_take(_write(tmp_path / "d.json", doc))
    s = take.cameras[0].skeleton
    assert (s.states == 2).all()
    K = take.cameras[0].depth_intrinsics
    assert (K.width, K.height, K.fx, K.fy, K.cx, K.cy) == (512, 512, 251.1, 251.2, 255.5, 256.5)
    doc["camera_calibration"] = {"depth_camera": {"width": 640, "height": 576, "fx": 1,
                                                  "fy": 1, "cx": 2, "cy": 3}}
    assert load_take(_write(tmp_path / "d.json", doc)).cameras[0].depth_intrinsics.cx == 2
    doc["camera_calibration"] = {"depth_camera": {"width": 640, "height": 576, "fx": -1,
                                                  "fy": 1, "cx": 2, "cy": 3}}
    with pytest.raises(TakeError, match="fx"):
        load_take(_write(tmp_path / "d.json", doc))


def test_several_devices_one_take_names_sanitised(tmp_path):
    a, _ = offline_doc(t0=1_000_000, seed=1)
    b, _ = offline_doc(t0=1_010_000, seed=2, drop=(2,))
    pa = _write(tmp_path / "sub 1.json", a)
    pb = _write(tmp_path / "sub_1.json", b)
    take = load_take([pa, pb])
    assert [c.name for c in take.cameras] == ["sub_1", "sub_1_2"]
    tl = take.timeline
    assert tl.timing[1].start_offset_us == 10_000 and tl.timing[1].dropped == 1
    assert tl.timing[1].frames == 4
    with pytest.raises(TakeError, match="twice"):
        load_take([pa, pa])


BAD = [
    ("no frames", lambda d: d.pop("frames"), "frames"),
    ("frames not list", lambda d: d.update(frames={}), "list"),
    ("no timestamp", lambda d: d["frames"][1].pop("timestamp_usec"), r"frames\[1\]"),
    ("ts back", lambda d: d["frames"][2].update(timestamp_usec=5), "not after"),
    ("ts float", lambda d: d["frames"][2].update(timestamp_usec=1.5), "integer"),
    ("joint count", lambda d: d["frames"][0]["bodies"][0]["joint_positions"].pop(), "32"),
    ("xyz count", lambda d: d["frames"][0]["bodies"][0]["joint_positions"][3].pop(), "finite"),
    ("xyz str", lambda d: d["frames"][0]["bodies"][0]["joint_positions"][3].__setitem__(0, "a"),
     "finite"),
    ("xyz huge", lambda d: d["frames"][0]["bodies"][0]["joint_positions"][3].__setitem__(0, 1e300),
     "1 km"),
    ("conf 4", lambda d: d["frames"][0]["bodies"][0]["joint_confidences"].__setitem__(0, 4),
     "0..3"),
    ("body id", lambda d: d["frames"][0]["bodies"][0].update(body_id="x"), "body_id"),
    ("dup body", lambda d: d["frames"][0]["bodies"].append(d["frames"][0]["bodies"][0]),
     "twice"),
    ("body not obj", lambda d: d["frames"][0]["bodies"].__setitem__(0, 3), "object"),
    ("frame_id back", lambda d: d["frames"][3].update(frame_id=0), "frame_id"),
    ("top list", lambda d: d.clear() or d.update(x=1), "frames"),
]


@pytest.mark.parametrize("label,mutate,match", BAD, ids=[b[0] for b in BAD])
def test_bad_documents(tmp_path, label, mutate, match):
    doc, _ = offline_doc()
    mutate(doc)
    with pytest.raises(TakeError, match=match) as e:
        load_take(_write(tmp_path / "dev.json", doc))
    assert "dev.json" in str(e.value)


def test_json_errors_and_size(tmp_path, monkeypatch):
    p = tmp_path / "dev.json"
    p.write_text('{"frames": [\n  {"timestamp_usec": 1,\n   "bodies": [}]}')
    with pytest.raises(TakeError, match="line 3 column"):
        load_take(p)
    p.write_text('{"frames": [{"timestamp_usec": Infinity}]}')
    with pytest.raises(TakeError, match="Infinity"):
        load_take(p)
    import fusion.readers.azure as az
    monkeypatch.setattr(az, "MAX_JSON_BYTES", 100)
    doc, _ = offline_doc()
    with pytest.raises(TakeError, match="more than the 100 bytes"):
        load_take(_write(p, doc))
    with pytest.raises(TakeError, match="mix"):
        load_take([p, tmp_path / "x.skeleton"]) if (tmp_path / "x.skeleton").write_text("0") else None
