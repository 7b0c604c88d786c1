"""python -m fusion inspect: the summary a pipeline reads, and its errors."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from fusion.cli import main
from fusion.readers import load_take
from fusion.writer import TakeWriter

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAM_KEYS = {"name", "frames", "dropped", "first_timestamp_us", "last_timestamp_us", "bodies",
            "state_fractions", "streams"}


def _run(*args):
    return subprocess.run([sys.executable, "-m", "fusion", "inspect", *map(str, args)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)


@pytest.fixture
def small_take(tmp_path):
    folder = tmp_path / "take"
    J = 20
    with TakeWriter(folder, "kinect_v1", 30.0) as w:
        w.add_camera("north", depth_intrinsics=(16, 12, 15, 15, 7.5, 5.5), color=False)
        w.add_camera("south", depth=False, color=False)
        for f in range(10):
            t = 1_000_000 + round(f * 1e6 / 30)
            st = np.array([0] * 2 + [1] * 3 + [2] * 15)
            P = np.ones((J, 3))
            P[st == 0] = np.nan
            w.write_skeleton("north", f, t, 1, P, st)
            w.write_depth("north", f, np.zeros((12, 16), np.uint16))
            if f not in (4, 5):
                w.write_skeleton("south", f, t + 20_000, 2, P, np.full(J, 2))
                if f == 0:
                    w.write_skeleton("south", f, t + 20_000, 3, P, np.full(J, 1))
    return folder


def test_json_via_subprocess_real_ntu(shared_data):
    path = sorted((shared_data / "ntu").glob("*C003*.skeleton"))[0]
    r = _run(path, "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert {"joint_set", "fps", "timeline_frames", "cameras"} <= set(s)
    assert s["joint_set"] == "kinect_v2" and s["fps"] == 30.0
    n = int(path.read_text().split("\n", 1)[0])        # the file's own frame count
    assert s["timeline_frames"] == n
    (c,) = s["cameras"]
    assert set(c) == CAM_KEYS
    assert s["camera_details"][0]["start_offset_us"] == 0
    assert c["name"] == "C003" and c["frames"] == n and c["dropped"] == 0
    assert c["bodies"] == 2 and c["streams"] == ["skeleton"]
    assert c["first_timestamp_us"] == 0 and c["last_timestamp_us"] == round((n - 1) * 1e6 / 30)
    assert abs(sum(c["state_fractions"]) - 1) < 1e-9 and len(c["state_fractions"]) == 3
    # fractions recomputed from the file itself: every joint line's trackingState
    states = [int(float(l.split()[11])) for l in path.read_text().split("\n")
              if len(l.split()) == 12]
    want = [states.count(k) / len(states) for k in (0, 1, 2)]
    np.testing.assert_allclose(c["state_fractions"], want)


def test_text_and_json_via_main(small_take, capsys):
    assert main(["inspect", str(small_take), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    north, south = s["cameras"]
    assert s["timeline_frames"] == 11          # south's last frame is 20 ms past the grid
    assert (north["frames"], north["dropped"], north["bodies"]) == (10, 0, 1)
    assert north["streams"] == ["skeleton", "depth"]
    np.testing.assert_allclose(north["state_fractions"], [0.1, 0.15, 0.75])
    assert (south["frames"], south["dropped"], south["bodies"]) == (8, 2, 2)
    assert south["first_timestamp_us"] == 1_020_000
    # 9 body-frames x 20 joints; NaN positions are written as state 0 by the writer
    np.testing.assert_allclose(south["state_fractions"], [18 / 180, 18 / 180, 144 / 180])
    assert any("face gating is skipped" in w for w in s["warnings"])
    assert main(["inspect", str(small_take / "take.json")]) == 0
    out = capsys.readouterr().out
    assert "joint set kinect_v1" in out and "camera south: 8 frames, 2 dropped" in out
    assert "timeline 11 frames" in out


def test_bad_input_one_line_exit_2(small_take, tmp_path):
    (small_take / "take.json").write_text('{"format": 1')
    r = _run(small_take)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: ")
    assert "take.json" in r.stderr and "line 1 column" in r.stderr
    r = _run(tmp_path / "nothing.skeleton")
    assert r.returncode == 2 and "no such file" in r.stderr


def test_main_error_status(tmp_path, capsys):
    p = tmp_path / "x.skeleton"
    p.write_text("3\n")
    assert main(["inspect", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "x.skeleton" in err
