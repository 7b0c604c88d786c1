"""Hypothesis fuzzing of every reader: whatever the bytes, the only failure is TakeError.

Each reader gets 150 examples in all (deadline off) so the whole file runs in well under a
minute. A successful load is also pushed through the timeline, the inspect summary and a
frame read, so a "valid" but odd take cannot crash what comes after.
"""
import json
import os
import shutil
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from fusion.cli_inspect import summary
from fusion.errors import TakeError
from fusion.readers.images import decode_color, decode_depth
from fusion.readers import load_take
from fusion.take import Intrinsics
from fusion.writer import TakeWriter

# FUSION_FUZZ_EXAMPLES=5000 runs a longer, random (not derandomized) search locally.
_N = int(os.environ.get("FUSION_FUZZ_EXAMPLES", "0"))


def fuzz(n):
    """At most 150 examples per reader in all (take v1 splits its 150 over three tests)."""
    return settings(max_examples=_N or n, deadline=None, derandomize=not _N,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

NASTY = [b"nan", b"NaN", b"inf", b"-1", b"1e999", b"99999999999999999999999", b"0", b",",
         b",,", b"\n", b"\r\n", b"\x00", b"\xff\xfe", b"Nose", b"HEAD", b"..", b"/etc/passwd",
         b"{frame.__class__}", b"{frame:99999999d}", b"[", b"{", b"}", b"\"", b" ",
         b"1000000000000", b"-9223372036854775809", b"true", b"null"]

mutation = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0, 1)),
    st.tuples(st.just("flip"), st.floats(0, 1), st.integers(0, 255)),
    st.tuples(st.just("insert"), st.floats(0, 1), st.sampled_from(NASTY)),
    st.tuples(st.just("delete"), st.floats(0, 1), st.integers(1, 200)),
    st.tuples(st.just("dupline"), st.floats(0, 1)),
)


def mutate(data: bytes, ops) -> bytes:
    for op in ops:
        pos = int(op[1] * len(data)) if data else 0
        if op[0] == "truncate":
            data = data[:pos]
        elif op[0] == "flip" and data:
            pos = min(pos, len(data) - 1)
            data = data[:pos] + bytes([op[2]]) + data[pos + 1:]
        elif op[0] == "insert":
            data = data[:pos] + op[2] + data[pos:]
        elif op[0] == "delete":
            data = data[:pos] + data[pos + op[2]:]
        elif op[0] == "dupline":
            a = data.rfind(b"\n", 0, pos) + 1
            b = data.find(b"\n", pos)
            b = len(data) if b < 0 else b + 1
            data = data[:b] + data[a:b] + data[b:]
    return data


def exercise(paths):
    """Load, then use the take the way the CLI and the engine would; only TakeError allowed."""
    try:
        take = load_take(paths)
        s = summary(take)
        json.dumps(s)
        for cam in take.cameras:
            if len(cam.skeleton):
                f = int(cam.skeleton.frames[0])
                for read in (cam.depth_reader, cam.color_reader):
                    if read is not None:
                        read(f)
        take.aligned(0)
    except TakeError as e:
        assert str(e)   # a message, never empty
        return False
    return True


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def base_take(work):
    folder = work / "base"
    rng = np.random.default_rng(5)
    K = Intrinsics(16, 12, 15.0, 15.0, 7.5, 5.5)
    with TakeWriter(folder, "kinect_v1", 30.0) as w:
        w.add_camera("a", depth_intrinsics=K, extrinsics=np.eye(4), color_ext=".jpg")
        w.add_camera("b", depth=False, color=False)
        for f in range(4):
            for c in ("a", "b"):
                P = rng.normal(0, 1, (20, 3))
                S = rng.integers(0, 3, 20)
                P[S == 0] = np.nan
                w.write_skeleton(c, f, 1000 + f * 33333, 1, P, S)
            w.write_depth("a", f, rng.integers(0, 4000, (12, 16)).astype(np.uint16))
            w.write_color("a", f, rng.integers(0, 255, (12, 16, 3)).astype(np.uint8))
    return folder


def _fresh_copy(base, work, name):
    dst = work / name
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(base, dst, symlinks=True)
    return dst


@fuzz(60)
@given(ops=st.lists(mutation, min_size=1, max_size=3))
def test_fuzz_skeleton_csv(base_take, work, ops):
    folder = work / "csv"
    if not folder.exists():
        _fresh_copy(base_take, work, "csv")
    orig = (base_take / "a" / "skeleton.csv").read_bytes()
    (folder / "a" / "skeleton.csv").write_bytes(mutate(orig, ops))
    exercise(folder)


@fuzz(45)
@given(ops=st.lists(mutation, min_size=1, max_size=3))
def test_fuzz_take_json_bytes(base_take, work, ops):
    folder = work / "json"
    if not folder.exists():
        _fresh_copy(base_take, work, "json")
    orig = (base_take / "take.json").read_bytes()
    (folder / "take.json").write_bytes(mutate(orig, ops))
    exercise(folder)


json_value = st.recursive(
    st.none() | st.booleans() | st.integers(-2 ** 70, 2 ** 70) |
    st.floats(allow_nan=False) | st.sampled_from(
        ["", "a", "../x", "/etc/passwd", "a/{frame}.png", "a/{frame.real}.png",
         "a/skeleton.csv", "b/skeleton.csv", "a/depth/{frame:06d}.png", "x.mp4", "a\\b",
         "kinect_v2", "azure_kinect", "multi-kinect-take"]),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                 max_size=4),
    max_leaves=12)


def _paths_in(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths_in(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths_in(v, prefix + (i,))


@fuzz(45)
@given(data=st.data())
def test_fuzz_take_json_structure(base_take, work, data):
    """Replace any value of a valid manifest with any JSON value (hostile paths included)."""
    folder = work / "jsonstruct"
    if not folder.exists():
        _fresh_copy(base_take, work, "jsonstruct")
        outside = work / "outside.csv"
        outside.write_bytes((base_take / "a" / "skeleton.csv").read_bytes())
        (folder / "a" / "escape.csv").symlink_to(outside)
    m = json.loads((base_take / "take.json").read_text())
    for _ in range(data.draw(st.integers(1, 3))):
        paths = [p for p in _paths_in(m) if p]
        p = data.draw(st.sampled_from(paths))
        v = data.draw(json_value | st.just("a/escape.csv"))
        node = m
        for k in p[:-1]:
            node = node[k]
        node[p[-1]] = v
    (folder / "take.json").write_text(json.dumps(m))
    ok = exercise(folder)
    if ok:   # whatever was accepted never points outside the folder
        take = load_take(folder)
        real = os.path.realpath(folder)
        for cam in take.cameras:
            assert os.path.realpath(cam.source).startswith(real + os.sep)


@pytest.fixture(scope="module")
def ntu_base(shared_data):
    files = sorted((shared_data / "ntu").glob("*.skeleton"))
    if not files:
        pytest.skip("no NTU files")
    # the two-body file, cut to its first 6 frames to keep each example fast
    text = next(f for f in files if "P008" in f.name).read_text().split("\n")
    out, i, n = [], 1, 6
    for _ in range(n):
        nb = int(text[i]); i += 1
        out.append(str(nb))
        for _ in range(nb):
            out.extend(text[i:i + 27]); i += 27
    return ("\n".join([str(n)] + out) + "\n").encode()


@fuzz(150)
@given(ops=st.lists(mutation, min_size=1, max_size=3))
def test_fuzz_ntu(ntu_base, work, ops):
    p = work / "S001C003P008R002A058.skeleton"
    p.write_bytes(mutate(ntu_base, ops))
    exercise(p)


@pytest.fixture(scope="module")
def azure_base():
    rng = np.random.default_rng(2)
    frames = [{"timestamp_usec": 1000 + f * 33333, "frame_id": f, "num_bodies": 1,
               "bodies": [{"body_id": 1,
                           "joint_positions": np.round(rng.normal(0, 500, (32, 3)), 3).tolist(),
                           "joint_confidences": rng.integers(0, 4, 32).tolist()}]}
              for f in range(3)]
    return json.dumps({"frames": frames, "camera_calibration": {"depth_camera": {
        "width": 640, "height": 576, "fx": 504.0, "fy": 504.0, "cx": 319.5, "cy": 287.5}}},
        indent=1).encode()


@fuzz(150)
@given(ops=st.lists(mutation, min_size=1, max_size=3))
def test_fuzz_azure(azure_base, work, ops):
    p = work / "device0.json"
    p.write_bytes(mutate(azure_base, ops))
    exercise(p)


@pytest.fixture(scope="module")
def image_bases(base_take):
    return ((base_take / "a" / "depth" / "000000.png").read_bytes(),
            (base_take / "a" / "color" / "000000.jpg").read_bytes())


@settings(max_examples=_N or 150, deadline=None, derandomize=not _N)
@given(ops=st.lists(mutation, min_size=1, max_size=3), which=st.integers(0, 2))
def test_fuzz_images(image_bases, work, ops, which):
    K = Intrinsics(16, 12, 15.0, 15.0, 7.5, 5.5)
    png, jpg = image_bases
    p = str(work / "img.bin")
    with open(p, "wb") as f:
        f.write(mutate(png if which == 0 else jpg, ops))
    try:
        img = decode_depth(p, K) if which == 0 else decode_color(p, K)
    except TakeError:
        return
    assert img.shape[:2] == (12, 16)
