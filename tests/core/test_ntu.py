"""NTU RGB+D .skeleton reader, checked against the real files' own numbers."""
import shutil
import time

import numpy as np
import pytest

from fusion.errors import TakeError
from fusion.joints import KINECT_V2
from fusion.readers import load_take
from fusion.readers.ntu import read_ntu_file


def _independent_parse(path):
    """A plain, line-by-line reading of the layout in shared/data/README.md."""
    lines = open(path).read().split("\n")
    i = 0
    n = int(lines[i]); i += 1
    frames = []
    for _ in range(n):
        nb = int(lines[i]); i += 1
        bodies = []
        for _ in range(nb):
            info = lines[i].split(); i += 1
            assert int(lines[i]) == 25; i += 1
            joints = [lines[i + k].split() for k in range(25)]
            i += 25
            bodies.append((int(info[0]), joints))
        frames.append(bodies)
    return frames


@pytest.fixture(scope="module")
def ntu_files(shared_data):
    files = sorted((shared_data / "ntu").glob("*.skeleton"))
    if not files:
        pytest.skip("no NTU .skeleton files in the shared data")
    return files


def test_real_files_match_their_own_numbers(ntu_files):
    for path in ntu_files:
        ref = _independent_parse(path)
        take = load_take(path)
        assert take.joint_set is KINECT_V2 and take.fps == 30.0
        cam = take.cameras[0]
        assert cam.name == "C" + path.stem[5:8]
        s = cam.skeleton
        assert len(s) == len(ref)
        ids = sorted({bid for fr in ref for bid, _ in fr})
        assert list(s.body_ids) == ids
        # timestamps: frame / 30 fps
        assert s.timestamps_us[1] == 33333 and s.timestamps_us[-1] == round((len(ref) - 1) * 1e6 / 30)
        for f in (0, len(ref) // 2, len(ref) - 1):
            assert s.present[f].sum() == len(ref[f])
            for bid, joints in ref[f]:
                b = ids.index(bid)
                for j in (0, 3, 11, 24):
                    vals = [float(v) for v in joints[j]]
                    state = int(vals[11])
                    assert s.states[f, b, j] == state
                    if state:
                        np.testing.assert_array_equal(s.positions[f, b, j], vals[0:3])
                    else:
                        assert np.isnan(s.positions[f, b, j]).all()
                    np.testing.assert_array_equal(s.depth_uv[f, b, j], vals[3:5])
                    np.testing.assert_array_equal(s.color_uv[f, b, j], vals[5:7])


def test_two_bodies_actor_is_most_tracked(ntu_files):
    path = next(p for p in ntu_files if "P008" in p.name)
    ref = _independent_parse(path)
    s = load_take(path).cameras[0].skeleton
    assert len(s.body_ids) == 2 and max(len(fr) for fr in ref) == 2
    counts = [sum(any(int(j[11]) == 2 for j in joints) for fr in ref for bid, joints in fr
                  if bid == b) for b in s.body_ids]
    assert s.actor == int(np.argmax(counts))


def test_cameras_of_one_take_and_mixing(ntu_files, tmp_path):
    src = ntu_files[0]
    a = tmp_path / src.name
    b = tmp_path / (src.name[:4] + "C002" + src.name[8:])
    shutil.copy(src, a)
    shutil.copy(src, b)
    take = load_take([a, b])
    assert [c.name for c in take.cameras] == ["C" + src.name[5:8], "C002"]
    assert take.name == src.stem[:4] + src.stem[8:]
    assert take.timeline.n_frames == len(take.cameras[0].skeleton)
    other = next(p for p in ntu_files if p.stem[8:] != src.stem[8:])
    with pytest.raises(TakeError, match="not the same take"):
        load_take([a, other])
    with pytest.raises(TakeError, match="twice"):
        load_take([a, a])


def test_huge_frame_count_fails_fast(tmp_path):
    p = tmp_path / "S001C001P001R001A001.skeleton"
    p.write_text("1000000000000\n1\n")
    t = time.perf_counter()
    with pytest.raises(TakeError, match="frame count"):
        load_take(p)
    p.write_text("99999\n0\n0\n")
    with pytest.raises(TakeError, match="claims 99999 frames"):
        load_take(p)
    assert time.perf_counter() - t < 1.0


def test_truncated_and_bad_values(ntu_files, tmp_path):
    text = ntu_files[0].read_text()
    lines = text.split("\n")
    p = tmp_path / "S001C001P001R001A001.skeleton"
    p.write_text("\n".join(lines[:200]))
    with pytest.raises(TakeError, match="ends"):
        read_ntu_file(str(p))
    bad = list(lines)
    bad[4] = bad[4].rsplit(" ", 1)[0] + " 7"           # trackingState 7 in frame 0 joint 0
    p.write_text("\n".join(bad))
    with pytest.raises(TakeError, match=r"line 5: trackingState is 7"):
        read_ntu_file(str(p))
    bad = list(lines)
    bad[5] = "nan " + bad[5].split(" ", 1)[1]
    p.write_text("\n".join(bad))
    with pytest.raises(TakeError, match="line 6"):
        read_ntu_file(str(p))
    bad = list(lines)
    bad[3] = "24"
    p.write_text("\n".join(bad))
    with pytest.raises(TakeError, match="joint count"):
        read_ntu_file(str(p))


def test_empty_frames_and_free_names(tmp_path):
    """Frames without bodies stay in the stream (camera delivered a frame, saw nobody)."""
    joint = " ".join(["0.1", "0.2", "2.5", "250", "200", "1000", "500", "1", "0", "0", "0", "2"])
    body = ["5 0 0 0 0 0 0 0 0 2", "25"] + [joint] * 25
    text = "\n".join(["3", "1", *body, "0", "1", *body]) + "\n"
    p = tmp_path / "my recording.skeleton"
    p.write_text(text)
    take = load_take(p)
    cam = take.cameras[0]
    assert cam.name == "my_recording"
    s = cam.skeleton
    assert len(s) == 3 and list(s.present[:, 0]) == [True, False, True]
    assert np.isnan(s.positions[1]).all() and (s.states[1] == 0).all()
    assert take.timeline.timing[0].dropped == 0
    np.testing.assert_array_equal(s.depth_uv[0, 0, 7], [250, 200])
    q = tmp_path / "S001C002P001R001A001.skeleton"
    q.write_text(text)
    with pytest.raises(TakeError, match="give it alone"):
        load_take([q, p])
    # a different frame rate for the timestamps
    assert load_take(p, fps=15).cameras[0].skeleton.timestamps_us[1] == 66667


def test_positions_project_onto_the_files_depth_pixels(ntu_files):
    """Our camera space and the Kinect v2 default intrinsics reproduce NTU's own depthX/Y:
    a sign or axis mistake would be off by hundreds of pixels."""
    for path in ntu_files:
        cam = load_take(path).cameras[0]
        s = cam.skeleton
        uv = cam.depth_intrinsics.project(s.positions)
        ok = (s.states == 2) & np.isfinite(uv[..., 0])
        err = np.abs(uv[ok] - s.depth_uv[ok])
        assert ok.sum() > 1000
        assert np.median(err) < 8.0, (path.name, np.median(err, axis=0))
