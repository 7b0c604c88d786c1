"""A missing or broken OpenCV: colour/depth takes fail with one clear TakeError naming the
zip to install (never a traceback); skeleton-only takes do not need OpenCV at all."""
import subprocess
import sys
import types

import pytest

from fusion import opencv
from fusion.engine import fuse
from fusion.errors import TakeError
from fusion.params import FusionParams
from fusion.readers import load_take
from fusion.sim import simulate


@pytest.fixture
def no_cv2(monkeypatch):
    """``import cv2`` raises ImportError, as in an extension zip for another platform."""
    opencv.forget()
    monkeypatch.setitem(sys.modules, "cv2", None)
    yield
    opencv.forget()


@pytest.fixture(scope="module")
def image_take(tmp_path_factory):
    d = tmp_path_factory.mktemp("img") / "t"
    simulate(str(d), "walk360", sensors=2, frames=6, seed=1, image_scale=0.25)
    return d


@pytest.fixture(scope="module")
def skeleton_take(tmp_path_factory):
    d = tmp_path_factory.mktemp("skel") / "t"
    simulate(str(d), "walk360", sensors=2, frames=6, seed=1, depth=False, color=False)
    return d


def test_image_take_without_opencv_one_message(no_cv2, image_take):
    take = load_take([str(image_take)])      # reading the skeletons needs no OpenCV
    with pytest.raises(TakeError) as e:
        fuse(take, FusionParams())
    msg = str(e.value)
    assert msg.startswith(opencv.MESSAGE), msg
    assert f"-{opencv.platform_zip_suffix()}.zip" in msg and "ModuleNotFoundError" in msg
    assert "\n" not in msg


def test_broken_opencv_same_message(monkeypatch, image_take):
    """A cv2 that imports but is not OpenCV (a stray folder, a half-removed install)."""
    opencv.forget()
    monkeypatch.setitem(sys.modules, "cv2", types.ModuleType("cv2"))
    try:
        with pytest.raises(TakeError, match="colour/depth takes need OpenCV") as e:
            fuse(load_take([str(image_take)]), FusionParams())
        assert "AttributeError" in str(e.value)
    finally:
        opencv.forget()


def test_decoders_say_so_too(no_cv2, image_take):
    """The image readers themselves (used outside fuse, e.g. by the panel) give the same error."""
    take = load_take([str(image_take)])
    cam = take.cameras[0]
    with pytest.raises(TakeError, match="colour/depth takes need OpenCV"):
        cam.read_gray(int(take.timeline.rows[0][0]))
    with pytest.raises(TakeError, match="colour/depth takes need OpenCV"):
        cam.depth_reader(int(take.timeline.rows[0][0]))


def test_skeleton_only_take_needs_no_opencv(no_cv2, skeleton_take):
    res = fuse(load_take([str(skeleton_take)]), FusionParams())
    assert res.n_frames > 0 and "cv2" not in {m for m in sys.modules if sys.modules[m]}


def test_cli_one_line_exit_2(image_take):
    """``python -m fusion fuse`` without OpenCV: one line on stderr, status 2."""
    code = ("import sys, runpy; sys.modules['cv2'] = None; "
            f"sys.argv = ['fusion', 'fuse', {str(image_take)!r}, '-o', "
            f"{str(image_take / 'out.csv')!r}]; runpy.run_module('fusion', run_name='__main__')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=str(opencv.__file__).rsplit("/fusion/", 1)[0], timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "colour/depth takes need OpenCV" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
