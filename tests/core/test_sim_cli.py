"""`python -m fusion simulate` and the simulator's options: presets, joint sets, face images
(and the documented fallback without scikit-image), the contact sheet."""
import builtins

import numpy as np
import pytest

from fusion.cli import main
from fusion.errors import TakeError
from fusion.readers import load_take
from fusion.sim import simulate


def test_cli_writes_refuses_and_forces(tmp_path, capsys):
    out = tmp_path / "t"
    args = ["simulate", "--builtin", "boxing", "--frames", "6", "--sensors", "2",
            "--no-depth", "--no-color", "--seed", "3", "-o", str(out), "--quiet"]
    assert main(args) == 0
    assert "wrote" in capsys.readouterr().out
    take = load_take(out)
    assert len(take.cameras) == 2 and take.cameras[0].extrinsics is None
    assert main(args) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(args + ["--force", "--extrinsics", "--set", "glitch_size_m=0.1,0.2",
                        "--set", "noise_m=0.001"]) == 0
    take = load_take(out)
    assert take.calibrated                    # --extrinsics writes the true rig
    import json
    rig = json.loads((out / "ground_truth" / "rig.json").read_text())
    assert rig["sensor_model"]["glitch_size_m"] == [0.1, 0.2]
    assert rig["sensor_model"]["noise_m"] == 0.001
    assert np.allclose(take.cameras[1].extrinsics, rig["cameras"][1]["cam_to_world"])


@pytest.mark.parametrize("extra,msg", [
    (["--set", "bogus=1"], "NAME=VALUE"),
    (["--set", "noise_m=abc"], "number"),
    (["--set", "drop_rate=2"], "probability"),
    (["--sensors", "0"], "1-8"),
    (["--frames", "1"], "frames"),
])
def test_cli_bad_options_are_one_line_errors(tmp_path, capsys, extra, msg):
    rc = main(["simulate", "--builtin", "walk360", "--no-depth", "--no-color", "-o",
               str(tmp_path / "x"), "--quiet"] + extra)
    err = capsys.readouterr().err
    assert rc == 2 and msg in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def test_cli_bad_bvh(tmp_path, capsys):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT A\n{\n OFFSET 0 0\n}\nMOTION\n")
    assert main(["simulate", "--motion", str(bad), "-o", str(tmp_path / "o")]) == 2
    assert "bad.bvh" in capsys.readouterr().err


def test_other_presets_and_joint_sets(tmp_path):
    simulate(tmp_path / "v2", "walk360", sensors=1, frames=4, joint_set="kinect_v2",
             preset="kinect_v2", image_scale=0.1)
    take = load_take(tmp_path / "v2")
    cam = take.cameras[0]
    assert take.joint_set.name == "kinect_v2" and len(take.joint_set) == 25
    f = int(cam.skeleton.frames[0])
    assert cam.read_depth(f).shape == (42, 51)
    assert cam.read_color(f).shape == (108, 192, 3)
    simulate(tmp_path / "az", "boxing", sensors=2, frames=4, joint_set="azure_kinect",
             preset="azure_kinect", depth=False, color=False)
    from fusion.evaluate import load_ground_truth
    gt = load_ground_truth(tmp_path / "az")
    assert gt.positions.shape[1] == 32
    # nose in front of the head, ears either side
    ix = gt.joint_set.index
    assert (np.linalg.norm(gt.positions[:, ix["EAR_LEFT"]] - gt.positions[:, ix["EAR_RIGHT"]],
                           axis=-1) > 0.1).all()


def test_face_image_options_and_fallback(tmp_path, monkeypatch):
    cv2 = pytest.importorskip("cv2")
    face = np.zeros((64, 48, 3), np.uint8)
    face[:, :, 2] = 255                       # a red "face"
    p = tmp_path / "face.png"
    cv2.imwrite(str(p), face)
    kw = dict(sensors=1, frames=3, depth=False, image_scale=0.5, face_yaw_deg=0.0)
    info = simulate(tmp_path / "own", "walk360", face_image=p, **kw)
    assert not [w for w in info.warnings if "face" in w]
    take = load_take(tmp_path / "own")
    img = take.cameras[0].read_color(int(take.cameras[0].skeleton.frames[0]))
    red = (img[..., 2] > 200) & (img[..., 1] < 60) & (img[..., 0] < 60)
    assert red.sum() > 20                     # the user's image is on the head
    with pytest.raises(TakeError, match="not found"):
        simulate(tmp_path / "nf", "walk360", face_image=tmp_path / "nope.png", **kw)
    # without scikit-image and without an image: no face, and a warning says so
    real_import = builtins.__import__

    def no_skimage(name, *a, **k):
        if name == "skimage" or name.startswith("skimage."):
            raise ImportError("no skimage")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_skimage)
    info = simulate(tmp_path / "noface", "walk360", **kw)
    assert any("scikit-image" in w for w in info.warnings)
    assert "color" in load_take(tmp_path / "noface").cameras[0].streams


def test_contact_sheet(tmp_path):
    cv2 = pytest.importorskip("cv2")
    from fusion.sim.contact_sheet import main as sheet_main
    simulate(tmp_path / "t", "walk360", sensors=2, frames=4, image_scale=0.25)
    out = tmp_path / "sheet.png"
    assert sheet_main([str(tmp_path / "t"), str(out), "--moments", "2", "--width", "80"]) == 0
    img = cv2.imread(str(out))
    assert img.shape[1] == 4 * 80 + 4 and img.shape[0] >= 2 * 60
    assert sheet_main([str(tmp_path / "missing"), str(out)]) == 2


def test_cancel_leaves_nothing(tmp_path):
    from fusion.errors import Cancelled
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 3

    with pytest.raises(Cancelled):
        simulate(tmp_path / "c", "walk360", sensors=2, frames=10, image_scale=0.1,
                 color=False, cancel=cancel)
    assert list(tmp_path.iterdir()) == []


def test_bvh_notes_are_not_warnings(tmp_path, shared_data):
    info = simulate(tmp_path / "b", shared_data / "bvh" / "xia_neutral_01_000.bvh",
                    sensors=1, frames=20, depth=False, color=False)
    assert any("rig cmu" in n and "cmu_asf" in n for n in info.notes)
    assert not any("rig cmu" in w for w in info.warnings)


def test_center_option(tmp_path, capsys):
    from fusion.evaluate import load_ground_truth
    assert main(["simulate", "--builtin", "boxing", "--frames", "5", "--sensors", "1",
                 "--no-depth", "--no-color", "--center", "0.5,-0.4", "-o",
                 str(tmp_path / "c"), "--quiet"]) == 0
    pel = load_ground_truth(tmp_path / "c").positions[:, 0]
    assert np.allclose(pel[:, [0, 2]].mean(0), [0.5, -0.4], atol=0.02)
    assert main(["simulate", "--builtin", "boxing", "--center", "9,9", "-o",
                 str(tmp_path / "d")]) == 2
    assert "outside the rig" in capsys.readouterr().err


def test_face_poster_is_a_false_positive_away_from_the_head(tmp_path):
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("skimage")
    from fusion.evaluate import load_ground_truth
    # sensor 1 looks at the -z wall with the poster; the actor turns their back to it
    simulate(tmp_path / "p", "boxing", sensors=1, frames=2, depth=False, face_poster=True,
             face_yaw_deg=180.0)
    take, gt = load_take(tmp_path / "p"), load_ground_truth(tmp_path / "p")
    cam = take.cameras[0]
    img = cv2.cvtColor(cam.read_color(int(cam.skeleton.frames[0])), cv2.COLOR_BGR2GRAY)
    casc = cv2.CascadeClassifier(cv2.data.haarcascades +
                                 "haarcascade_frontalface_default.xml")
    big = cv2.resize(img, None, fx=2, fy=2)
    faces = casc.detectMultiScale(big, 1.1, 3)
    T = np.linalg.inv(gt.camera_to_world(cam.name))
    head = gt.positions[0, gt.joint_set.index["Head"]]
    u, v = cam.color_K.project(cam.depth_to_color_points(T[:3, :3] @ head + T[:3, 3]))
    far = [f for f in faces if np.hypot((f[0] + f[2] / 2) / 2 - u, (f[1] + f[3] / 2) / 2 - v) > 60]
    assert far                                    # the poster, not the head
