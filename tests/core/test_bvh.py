"""BVH reader (forward kinematics, channel orders, End Sites, units) on hand-made files and
the three real files, and the rig mappings to Kinect joints."""
import json

import numpy as np
import pytest

from fusion.bvh import read_bvh
from fusion.errors import TakeError
from fusion.joints import KINECT_V1, KINECT_V2

SIMPLE = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 {L} 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 {L} 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
{F0}
{F1}
{F2}
"""


def _write(tmp_path, text, name="a.bvh"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _simple(tmp_path, L=50, frames=None):
    frames = frames or ["10 100 0 0 0 0 0 0 0", "0 100 0 90 0 0 0 0 0",
                        "0 100 0 0 0 0 90 0 0"]
    t = SIMPLE.replace("{L}", str(L))
    for k, f in enumerate(frames):
        t = t.replace("{F%d}" % k, f)
    return _write(tmp_path, t)


def test_forward_kinematics_and_channel_order(tmp_path):
    b = read_bvh(_simple(tmp_path))
    assert b.names == ["Hips", "Chest", "Chest_End"] and b.n_joints == 2
    assert b.n_frames == 3 and b.frame_time == pytest.approx(1 / 30, rel=1e-4)
    pos, _ = b.fk()
    # frame 0: translated root, no rotation
    assert np.allclose(pos[0], [[10, 100, 0], [10, 150, 0], [10, 200, 0]])
    # frame 1: root Zrotation 90 turns +y into -x
    assert np.allclose(pos[1], [[0, 100, 0], [-50, 100, 0], [-100, 100, 0]], atol=1e-9)
    # frame 2: chest Xrotation 90 turns its child +y into +z
    assert np.allclose(pos[2], [[0, 100, 0], [0, 150, 0], [0, 150, 50]], atol=1e-9)


def test_rotation_order_matters(tmp_path):
    # Zrotation then Xrotation (R = Rz Rx) applied to +y
    b = read_bvh(_simple(tmp_path, frames=["0 0 0 90 90 0 0 0 0"] * 3))
    p, _ = b.fk([0])
    # Rx(90) y = z; Rz(90) z = z  -> the chest sits at +z
    assert np.allclose(p[0, 1], [0, 0, 50], atol=1e-9)


def test_units_detected_from_height(tmp_path):
    assert read_bvh(_simple(tmp_path, L=85)).unit == "cm"      # 1.7 m figure in cm
    b = read_bvh(_simple(tmp_path, L=0.85))
    assert b.unit == "m" and b.scale == 1.0
    b = read_bvh(_simple(tmp_path, L=0.001))
    assert b.unit == "scaled" and b.warnings
    assert b.figure_height_units() * b.scale == pytest.approx(1.7)


@pytest.mark.parametrize("bad,msg", [
    ("", "MOTION"),
    ("HIERARCHY\nROOT A\n{\n OFFSET 0 0\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n1\n", "number"),
    ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 1 Wrotation\n}\nMOTION\nFrames: 1\n"
     "Frame Time: 0.1\n1\n", "unknown channel"),
    ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 1 Xrotation\n}\nMOTION\nFrames: 3\n"
     "Frame Time: 0.1\n1\n2\n", "header says 3"),
    ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 2 Xrotation Yrotation\n}\nMOTION\n"
     "Frames: 2\nFrame Time: 0.1\n1 2\n3\n", "frame 1 has 1 values"),
    ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 1 Xrotation\n}\nMOTION\n"
     "Frames: 999999999999\nFrame Time: 0.1\n1\n", "frames, expected"),
    ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 1 Xrotation\n}\nMOTION\nFrames: 1\n"
     "Frame Time: 0\n1\n", "Frame Time"),
    ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 1 Xrotation\n}\nMOTION\nFrames: 1\n"
     "Frame Time: 0.1\nnan\n", "finite"),
    ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n JOINT A\n {\n OFFSET 0 1 0\n }\n}\nMOTION\n"
     "Frames: 1\nFrame Time: 0.1\n\n", "twice"),
    ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n" + " JOINT B\n {\n OFFSET 0 1 0\n" * 300,
     "deeper"),
])
def test_malformed_files_are_take_errors(tmp_path, bad, msg):
    if "MOTION" not in bad and msg == "deeper":
        bad += "\nMOTION\nFrames: 1\nFrame Time: 0.1\n\n"
    with pytest.raises(TakeError, match=msg):
        read_bvh(_write(tmp_path, bad))


def test_missing_file(tmp_path):
    with pytest.raises(TakeError, match="cannot read"):
        read_bvh(tmp_path / "nope.bvh")


REAL = [  # file, joints, frames, frame time, rig
    ("xia_neutral_01_000.bvh", 31, 327, 1 / 120, "cmu"),
    ("assimp_Boxing_Toes.bvh", 21, 3069, 0.01, "boxing"),
    ("cmu_002_01_walk.bvh", 101, 171, 1 / 60, "iclone"),
]


@pytest.mark.parametrize("name,joints,frames,dt,rig", REAL)
def test_real_files(shared_data, name, joints, frames, dt, rig):
    from fusion.sim.mapping import detect_rig, motion_from_bvh
    path = shared_data / "bvh" / name
    b = read_bvh(path)
    assert b.n_joints == joints and b.n_frames == frames
    assert b.frame_time == pytest.approx(dt, rel=1e-3)
    assert 1.3 < b.figure_height_units() * b.scale < 2.0     # a person, in metres
    assert detect_rig(b.names) == rig
    m = motion_from_bvh(path).placed()
    for js in (KINECT_V1, KINECT_V2):
        J = m.joints(js)
        assert J.shape == (frames, len(js), 3) and np.isfinite(J).all()
    J = m.joints(KINECT_V1)
    ix = KINECT_V1.index
    # y is up, the feet on the floor, the head above the shoulders above the hips
    assert abs(np.percentile(J[:, ix["FootLeft"], 1], 5)) < 0.1
    standing = J[:, ix["Head"], 1] > 1.2
    assert standing.mean() > 0.5
    s = J[standing]
    assert (s[:, ix["Head"], 1] > s[:, ix["ShoulderCenter"], 1]).all()
    assert (s[:, ix["ShoulderCenter"], 1] > s[:, ix["HipCenter"], 1]).all()
    # bones of plausible length (m): upper arm, thigh, shoulder width
    L = lambda a, b_: np.median(np.linalg.norm(J[:, ix[a]] - J[:, ix[b_]], axis=-1))
    assert 0.2 < L("ShoulderLeft", "ElbowLeft") < 0.4
    assert 0.3 < L("HipLeft", "KneeLeft") < 0.55
    assert 0.25 < L("ShoulderLeft", "ShoulderRight") < 0.5
    # the actor's left is on their left: forward = left x up points where a walk goes
    if rig != "boxing":
        travel = J[-1, ix["HipCenter"]] - J[0, ix["HipCenter"]]
        travel[1] = 0
        f = m.forward().mean(0)
        assert np.dot(travel, f) / np.linalg.norm(travel) > 0.8


def test_mixamo_prefix_and_explicit_mapping(tmp_path, shared_data):
    from fusion.sim.mapping import detect_rig, motion_from_bvh
    src = (shared_data / "bvh" / "xia_neutral_01_000.bvh").read_text()
    import re
    mixamo = re.sub(r"(ROOT|JOINT) (\w+)", r"\1 mixamorig:\2", src)
    p = _write(tmp_path, mixamo, "mixamo.bvh")
    assert detect_rig(read_bvh(p).names) == "cmu"
    a = motion_from_bvh(p).joints(KINECT_V1)
    b = motion_from_bvh(shared_data / "bvh" / "xia_neutral_01_000.bvh").joints(KINECT_V1)
    assert np.allclose(a, b)
    # an unknown rig needs a mapping file
    renamed = re.sub(r"(ROOT|JOINT) (\w+)", r"\1 bone_\2", src)
    q = _write(tmp_path, renamed, "odd.bvh")
    with pytest.raises(TakeError, match="mapping"):
        motion_from_bvh(q)
    names = dict(pelvis="Hips", neck="Neck", head="Head", shoulder_l="LeftArm",
                 shoulder_r="RightArm", elbow_l="LeftForeArm", elbow_r="RightForeArm",
                 wrist_l="LeftHand", wrist_r="RightHand", hip_l="LeftUpLeg",
                 hip_r="RightUpLeg", knee_l="LeftLeg", knee_r="RightLeg", ankle_l="LeftFoot",
                 ankle_r="RightFoot", foot_l="LeftToeBase", foot_r="RightToeBase",
                 finger_l="LeftHandIndex1", finger_r="RightHandIndex1", thumb_l="LThumb",
                 thumb_r="RThumb", head_top="Head_End")
    mp = tmp_path / "map.json"
    mp.write_text(json.dumps({k: "bone_" + v for k, v in names.items()}))
    c = motion_from_bvh(q, mapping=mp).joints(KINECT_V1)
    assert np.allclose(c, b)
    mp.write_text(json.dumps({"pelvis": "bone_Hips", "spleen": "x"}))
    with pytest.raises(TakeError, match="unknown keys"):
        motion_from_bvh(q, mapping=mp)


def test_simulate_from_bvh(tmp_path, shared_data):
    from fusion.readers import load_take
    from fusion.sim import simulate
    from fusion.evaluate import load_ground_truth
    info = simulate(tmp_path / "t", shared_data / "bvh" / "cmu_002_01_walk.bvh", sensors=2,
                    frames=500, depth=False, color=False, in_place=True, turn360=True)
    assert 80 <= info.frames < 100          # 171 frames at 60 fps: about 2.8 s at 30 fps
    assert any("instead of 500" in w for w in info.warnings)
    take = load_take(tmp_path / "t")
    gt = load_ground_truth(tmp_path / "t")
    assert gt.rig["mocap_fps"] == pytest.approx(60, rel=1e-3)
    assert gt.rig["params"]["turn360"] is True
    assert len(take.cameras[0].skeleton) >= 0.9 * info.frames   # a few dropped
    pel = gt.positions[:, 0]
    assert np.abs(pel[:, [0, 2]]).max() < 0.5        # in place, in the middle of the rig


def test_fuzzed_bvh_is_parsed_or_refused(tmp_path):
    hyp = pytest.importorskip("hypothesis")
    from hypothesis import given, settings, strategies as st
    base = _simple(tmp_path).read_text()

    @settings(max_examples=150, deadline=None, derandomize=True)
    @given(st.lists(st.tuples(st.integers(0, len(base) - 1), st.integers(0, 3),
                              st.text(alphabet="{} \n0123456789.-eEXYZrotainpsJOINTEnd:",
                                      max_size=6)), min_size=1, max_size=4))
    def check(edits):
        t = base
        for pos, cut, ins in edits:
            pos = min(pos, len(t))
            t = t[:pos] + ins + t[pos + cut:]
        p = tmp_path / "fuzz.bvh"
        p.write_text(t)
        try:
            b = read_bvh(p)
        except TakeError:
            return
        pos_, _ = b.fk()
        assert pos_.shape == (b.n_frames, len(b.names), 3)

    check()
