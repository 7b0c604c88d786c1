"""Simulator: takes read back through the take reader, are deterministic, and their
skeleton streams relate to the ground truth the way the sensor model says."""
import os

import numpy as np
import pytest

from fusion.errors import TakeError
from fusion.readers import load_take
from fusion.sim import simulate
from fusion.take import TRACKED


@pytest.fixture(scope="module")
def small_take(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "take"
    info = simulate(out, "walk360", sensors=2, frames=20, seed=3, color=False,
                    image_scale=0.25)
    return out, info


def test_take_reads_back(small_take):
    out, info = small_take
    take = load_take(out)
    assert take.joint_set.name == "kinect_v1"
    assert [c.name for c in take.cameras] == ["cam1", "cam2"]
    for c in take.cameras:
        assert "depth" in c.streams
        assert c.extrinsics is None          # the fusion must register the rig itself
        assert 15 <= len(c.skeleton) <= 20
        d = c.read_depth(int(c.skeleton.frames[0]))
        assert d.dtype == np.uint16 and d.shape == (120, 160)
        assert (d > 0).mean() > 0.2
    for f in ("joints.csv", "rig.json", "cam1_frames.csv"):
        assert os.path.isfile(out / "ground_truth" / f)


def test_deterministic_per_seed(tmp_path):
    a = simulate(tmp_path / "a", "boxing", sensors=2, frames=12, seed=5, depth=False,
                 color=False)
    b = simulate(tmp_path / "b", "boxing", sensors=2, frames=12, seed=5, depth=False,
                 color=False)
    c = simulate(tmp_path / "c", "boxing", sensors=2, frames=12, seed=6, depth=False,
                 color=False)
    read = lambda p: (p / "cam1" / "skeleton.csv").read_text()
    assert read(tmp_path / "a") == read(tmp_path / "b")
    assert read(tmp_path / "a") != read(tmp_path / "c")


def test_refuses_non_empty_output(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(TakeError, match="not empty"):
        simulate(tmp_path / "x", "walk360", sensors=1, frames=5, depth=False, color=False)
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"
    # a failed run leaves nothing behind
    with pytest.raises(TakeError):
        simulate(tmp_path / "y", "walk360", sensors=9, frames=5)
    assert not (tmp_path / "y").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["x"]
