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


# ---------------------------------------------------------------------------------------
# take.json validation

@pytest.fixture
def take_dir(tmp_path):
    folder = tmp_path / "take"
    write_sample(folder, n=6)
    return folder


def _manifest(folder):
    return json.loads((folder / "take.json").read_text())


def _rewrite(folder, m):
    (folder / "take.json").write_text(json.dumps(m))


def _cam0(m, **kw):
    m["cameras"][0].update(kw)
    return m


MANIFEST_CASES = [
    ("format", lambda m: m.update(format="other"), "format"),
    ("version 2", lambda m: m.update(version=2), "version"),
    ("version bool", lambda m: m.update(version=True), "version"),
    ("joint set", lambda m: m.update(joint_set="kinect_v3"), "joint_set"),
    ("fps 0", lambda m: m.update(fps=0), "fps"),
    ("fps str", lambda m: m.update(fps="30"), "fps"),
    ("fps huge", lambda m: m.update(fps=1e300), "fps"),
    ("no cameras", lambda m: m.update(cameras=[]), "1 to 16"),
    ("17 cameras", lambda m: m.update(cameras=m["cameras"] * 9), "1 to 16"),
    ("missing key", lambda m: m.pop("fps"), "missing"),
    ("dup names", lambda m: _cam0(m, name=m["cameras"][1]["name"]), "used twice"),
    ("bad name", lambda m: _cam0(m, name="no/slash"), "invalid"),
    ("long name", lambda m: _cam0(m, name="x" * 33), "invalid"),
    ("fx negative", lambda m: m["cameras"][0]["depth_intrinsics"].update(fx=-1), "fx"),
    ("width 0", lambda m: m["cameras"][0]["depth_intrinsics"].update(width=0), "width"),
    ("width float", lambda m: m["cameras"][0]["depth_intrinsics"].update(width=32.5), "width"),
    ("intr extra", lambda m: m["cameras"][0]["depth_intrinsics"].update(k1=0.1), "unknown"),
    ("scale", lambda m: _cam0(m, extrinsics=np.diag([2.0, 2, 2, 1]).tolist()), "orthonormal"),
    ("mirror", lambda m: _cam0(m, extrinsics=np.diag([-1.0, 1, 1, 1]).tolist()), "determinant"),
    ("last row", lambda m: _cam0(m, extrinsics=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0],
                                                [0, 0, 1, 1]]), "last row"),
    ("3x3", lambda m: _cam0(m, depth_to_color=np.eye(3).tolist()), "4x4"),
    ("no skeleton key", lambda m: m["cameras"][0].pop("skeleton"), "skeleton"),
    ("skeleton missing", lambda m: _cam0(m, skeleton="north/nothing.csv"), "missing"),
    ("absolute", lambda m: _cam0(m, skeleton="/etc/passwd"), "absolute"),
    ("dotdot", lambda m: _cam0(m, skeleton="../take/north/skeleton.csv"), r"\.\."),
    ("backslash", lambda m: _cam0(m, skeleton="north\\skeleton.csv"), "backslash"),
    ("pattern no field", lambda m: _cam0(m, depth="north/depth/0.png"), "no {frame}"),
    ("pattern attr", lambda m: _cam0(m, depth="north/{frame.__class__}.png"), "not allowed"),
    ("pattern width", lambda m: _cam0(m, depth="north/{frame:999999999d}.png"), "not allowed"),
    ("pattern positional", lambda m: _cam0(m, depth="north/{0}.png"), "not allowed"),
    ("pattern abs", lambda m: _cam0(m, depth="/tmp/{frame}.png"), "absolute"),
    ("pattern dotdot", lambda m: _cam0(m, color="../{frame}.jpg"), r"\.\."),
    ("pattern syntax", lambda m: _cam0(m, depth="north/{frame.png"), "format syntax"),
    ("depth not png", lambda m: _cam0(m, depth="north/depth/{frame:06d}.jpg"), ".png"),
    ("color ext", lambda m: _cam0(m, color="north/color/{frame:06d}.bmp"), ".jpg"),
    ("camera not dict", lambda m: m["cameras"].__setitem__(0, "north"), "object"),
]


@pytest.mark.parametrize("label,mutate,match", MANIFEST_CASES, ids=[c[0] for c in MANIFEST_CASES])
def test_manifest_validation(take_dir, label, mutate, match):
    m = _manifest(take_dir)
    mutate(m)
    _rewrite(take_dir, m)
    with pytest.raises(TakeError, match=match) as e:
        load_take(take_dir)
    assert "take.json" in str(e.value)


def test_manifest_json_errors(take_dir):
    p = take_dir / "take.json"
    p.write_text('{"format": "multi-kinect-take",\n "fps": NaN}')
    with pytest.raises(TakeError, match="NaN"):
        load_take(p)
    p.write_text('{"format": "multi-kinect-take",\n "fps": 30,, }')
    with pytest.raises(TakeError, match="line 2 column"):
        load_take(p)
    p.write_text("[" * 100000)
    with pytest.raises(TakeError):
        load_take(p)
    p.write_bytes(b'{"format": "\xff"}')
    with pytest.raises(TakeError, match="UTF-8"):
        load_take(p)


def test_unknown_keys_warn_and_missing_streams_warn(take_dir):
    m = _manifest(take_dir)
    m["recorder"] = "test"
    m["cameras"][0].pop("depth")
    m["cameras"][1].pop("color")
    _rewrite(take_dir, m)
    take = load_take(take_dir)
    w = "\n".join(take.warnings)
    assert "unknown key 'recorder'" in w
    assert "north: no depth stream; occlusion (O) and surface normals (F) are skipped" in w
    assert "east: no colour stream; face gating is skipped" in w
    assert take.cameras[0].streams == ["skeleton", "color"]
    # a declared stream whose files are gone: absent with a warning, not an error
    import shutil
    shutil.rmtree(take_dir / "north" / "color")
    take = load_take(take_dir)
    assert take.cameras[0].streams == ["skeleton"]
    assert any("colour file north/color/000000.png is missing" in x for x in take.warnings)


def test_symlinks_out_of_the_take_are_refused(take_dir, tmp_path):
    outside = tmp_path / "outside.csv"
    outside.write_text((take_dir / "north" / "skeleton.csv").read_text())
    (take_dir / "north" / "link.csv").symlink_to(outside)
    m = _manifest(take_dir)
    _cam0(m, skeleton="north/link.csv")
    _rewrite(take_dir, m)
    with pytest.raises(TakeError, match="outside the take folder"):
        load_take(take_dir)
    # a link inside the take is fine
    (take_dir / "north" / "link2.csv").symlink_to(take_dir / "north" / "skeleton.csv")
    _cam0(m, skeleton="north/link2.csv")
    _rewrite(take_dir, m)
    assert len(load_take(take_dir).cameras[0].skeleton) == 6
    # a depth folder linked out of the take: refused (already when the take is opened)
    ext_depth = tmp_path / "ext_depth"
    (take_dir / "east" / "depth").rename(ext_depth)
    (take_dir / "east" / "depth").symlink_to(ext_depth, target_is_directory=True)
    with pytest.raises(TakeError, match="outside the take folder"):
        load_take(take_dir)
    # and a single frame file linked out, met only when that frame is read
    (take_dir / "east" / "depth").unlink()
    ext_depth.rename(take_dir / "east" / "depth")
    target = take_dir / "east" / "depth" / "000003.png"
    target.rename(tmp_path / "f3.png")
    target.symlink_to(tmp_path / "f3.png")
    cam = load_take(take_dir).cameras[1]
    cam.read_depth(2)
    with pytest.raises(TakeError, match="outside the take folder"):
        cam.read_depth(3)


def test_symlinked_take_folder_itself_is_fine(take_dir, tmp_path):
    link = tmp_path / "alias"
    link.symlink_to(take_dir, target_is_directory=True)
    take = load_take(link)
    assert take.cameras[0].read_depth(0).shape == (24, 32)


# ---------------------------------------------------------------------------------------
# skeleton.csv validation

HEADER = "frame,timestamp_us,body,joint,x,y,z,state\n"


def _csv_take(tmp_path, body, joint_set="kinect_v1"):
    folder = tmp_path / "csvtake"
    (folder / "a").mkdir(parents=True, exist_ok=True)
    (folder / "a" / "skeleton.csv").write_bytes(body if isinstance(body, bytes)
                                                 else body.encode())
    (folder / "take.json").write_text(json.dumps({
        "format": "multi-kinect-take", "version": 1, "joint_set": joint_set, "fps": 30,
        "cameras": [{"name": "a", "skeleton": "a/skeleton.csv"}]}))
    return folder


GOOD = HEADER + "0,1000,0,Head,0.1,0.2,2.0,2\n0,1000,0,HandLeft,,,,0\n1,34333,0,Head,0.1,0.2,2.0,1\n"

CSV_CASES = [
    ("header", "frame,timestamp,body,joint,x,y,z,state\n", "header"),
    ("empty file", "", "empty"),
    ("columns", HEADER + "0,1000,0,Head,0.1,0.2,2.0\n", "line 2: 7 columns"),
    ("too many cols", HEADER + "0,1000,0,Head,0.1,0.2,2.0,2,9\n", "9 columns"),
    ("joint", HEADER + "0,1000,0,Nose,0.1,0.2,2.0,2\n", "line 2: joint 'Nose'"),
    ("frame text", HEADER + "x,1000,0,Head,0.1,0.2,2.0,2\n", "frame is 'x'"),
    ("frame neg", HEADER + "-1,1000,0,Head,0.1,0.2,2.0,2\n", "frame is -1"),
    ("frame back", GOOD + "0,2000,0,Head,0.1,0.2,2.0,2\n", "line 5: frame 0 after frame 1"),
    ("ts same", GOOD + "2,34333,0,Head,0.1,0.2,2.0,2\n", "not after"),
    ("ts differ", HEADER + "0,1000,0,Head,0.1,0.2,2.0,2\n0,1001,0,Spine,,,,0\n", None),
    ("state 3", HEADER + "0,1000,0,Head,0.1,0.2,2.0,3\n", "state is 3"),
    ("state empty", HEADER + "0,1000,0,Head,0.1,0.2,2.0,\n", "state is ''"),
    ("empty tracked", HEADER + "0,1000,0,Head,,,,2\n", "need state 0"),
    ("partial", HEADER + "0,1000,0,Head,0.1,,2.0,0\n", "all empty or all numbers"),
    ("literal nan", HEADER + "0,1000,0,Head,nan,nan,nan,0\n", "expected finite"),
    ("inf", HEADER + "0,1000,0,Head,inf,0,1,2\n", "expected finite"),
    ("huge", HEADER + "0,1000,0,Head,1e300,0,1,2\n", "1 km"),
    ("text x", HEADER + "0,1000,0,Head,abc,0,1,2\n", "x is 'abc'"),
    ("long line", HEADER + "0,1000,0,Head," + "1" * 5000 + ",0,1,2\n", "4096"),
    ("dup joint", HEADER + "0,1000,0,Head,0.1,0.2,2.0,2\n0,1000,0,Head,0.1,0.2,2.0,2\n", "twice"),
    ("blank inside", HEADER + "0,1000,0,Head,0.1,0.2,2.0,2\n\n1,2000,0,Head,0.1,0.2,2,2\n", "blank"),
    ("not utf8", HEADER.encode() + b"0,1000,0,He\xffad,0.1,0.2,2.0,2\n", "UTF-8"),
    ("big int", HEADER + "0,99999999999999999999999,0,Head,0.1,0.2,2.0,2\n", "timestamp_us"),
]


@pytest.mark.parametrize("label,body,match", CSV_CASES, ids=[c[0] for c in CSV_CASES])
def test_csv_validation(tmp_path, label, body, match):
    folder = _csv_take(tmp_path, body)
    with pytest.raises(TakeError, match=match or "share one timestamp") as e:
        load_take(folder)
    assert "skeleton.csv" in str(e.value)


def test_csv_good_variants(tmp_path):
    s = load_take(_csv_take(tmp_path, GOOD)).cameras[0].skeleton
    assert list(s.frames) == [0, 1] and list(s.timestamps_us) == [1000, 34333]
    j = KINECT_V1.index["Head"]
    np.testing.assert_array_equal(s.positions[0, 0, j], [0.1, 0.2, 2.0])
    assert s.states[1, 0, j] == 1
    assert np.isnan(s.positions[0, 0, KINECT_V1.index["HandLeft"]]).all()
    # CRLF, no final newline, trailing blank lines and a BOM are accepted
    crlf = ("\ufeff" + GOOD.rstrip("\n")).replace("\n", "\r\n")
    s2 = load_take(_csv_take(tmp_path, crlf)).cameras[0].skeleton
    np.testing.assert_array_equal(s2.positions, s.positions)
    s3 = load_take(_csv_take(tmp_path, GOOD + "\n\n")).cameras[0].skeleton
    np.testing.assert_array_equal(s3.states, s.states)
    # a header-only file: a camera that never saw anyone
    s4 = load_take(_csv_take(tmp_path, HEADER)).cameras[0].skeleton
    assert len(s4) == 0


def test_csv_spanning_chunks(tmp_path, monkeypatch):
    """Row validation and line numbers stay right across chunk boundaries."""
    import fusion.readers.take_v1 as tv
    monkeypatch.setattr(tv, "CHUNK_BYTES", 100)
    rows = [f"{f},{1000 + f * 33333},0,{n},0.{f},0.5,2.5,2\n" for f in range(40)
            for n in ("Head", "Spine")]
    s = load_take(_csv_take(tmp_path, HEADER + "".join(rows))).cameras[0].skeleton
    assert len(s) == 40 and s.positions[39, 0, KINECT_V1.index["Head"], 0] == 0.39
    rows[57] = rows[57].replace("Spine", "Tail")
    with pytest.raises(TakeError, match="line 59: joint 'Tail'"):
        load_take(_csv_take(tmp_path, HEADER + "".join(rows)))


def test_csv_size_limits(tmp_path, monkeypatch):
    import fusion.readers.take_v1 as tv
    monkeypatch.setattr(tv, "MAX_CSV_BYTES", 200)
    with pytest.raises(TakeError, match="bytes"):
        load_take(_csv_take(tmp_path, GOOD * 3))
    monkeypatch.setattr(tv, "MAX_CSV_BYTES", 1 << 30)
    monkeypatch.setattr(tv, "MAX_CSV_ROWS", 2)
    with pytest.raises(TakeError, match="rows"):
        load_take(_csv_take(tmp_path, GOOD))
    monkeypatch.setattr(tv, "MAX_CSV_ROWS", 10 ** 7)
    many = HEADER + "".join(f"0,1000,{b},Head,0.1,0.2,2.0,2\n" for b in range(70))
    with pytest.raises(TakeError, match="70 different body ids"):
        load_take(_csv_take(tmp_path, many))


# ---------------------------------------------------------------------------------------
# images

def _png_header_only(w, h, bit_depth=16, colour_type=0):
    ihdr = struct.pack(">IIBBBBB", w, h, bit_depth, colour_type, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + chunk + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))


def test_oversized_and_corrupt_images(take_dir):
    take = load_take(take_dir)
    cam = take.cameras[0]
    dpath = take_dir / "north" / "depth" / "000001.png"
    dpath.write_bytes(_png_header_only(100000, 100000))
    with pytest.raises(TakeError, match="100000x100000") as e:
        cam.read_depth(1)
    assert "000001.png" in str(e.value)
    dpath.write_bytes(_png_header_only(32, 24, 8, 0))
    with pytest.raises(TakeError, match="bit depth 8"):
        cam.read_depth(1)
    dpath.write_bytes(_png_header_only(64, 48))
    with pytest.raises(TakeError, match="64x48, expected 32x24"):
        cam.read_depth(1)
    dpath.write_bytes(_png_header_only(32, 24) + b"\0" * 50)
    with pytest.raises(TakeError, match="corrupt"):
        cam.read_depth(1)
    dpath.write_bytes(b"GIF89a")
    with pytest.raises(TakeError, match="not a PNG"):
        cam.read_depth(1)
    cpath = take_dir / "north" / "color" / "000002.png"
    cpath.write_bytes(_png_header_only(100000, 100000, 8, 2))
    with pytest.raises(TakeError, match="100000x100000"):
        cam.read_color(2)
    # a JPEG whose SOF0 claims 60000x60000
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, 60000, 60000, 1) + b"\x01\x11\x00"
    cpath.write_bytes(b"\xff\xd8\xff\xe0\x00\x10JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00"
                      + sof + b"\xff\xd9")
    with pytest.raises(TakeError, match="60000x60000"):
        cam.read_color(2)
    cpath.write_bytes(b"\xff\xd8\xff\xe0\x00")
    with pytest.raises(TakeError, match="JPEG"):
        cam.read_color(2)
    with pytest.raises(TakeError, match="missing"):
        cam.read_color(999)
    with pytest.raises(TakeError, match="negative"):
        cam.read_depth(-1)


def test_real_rgbd_frames(shared_data, tmp_path):
    """The real PrimeSense frames decode through our header checks."""
    rgbd = shared_data / "rgbd"
    depth = sorted((rgbd / "depth").glob("*.png"))
    color = sorted((rgbd / "color").glob("*.jpg"))
    if not depth or not color:
        pytest.skip("no RGB-D sample frames")
    from fusion.readers.images import decode_color, decode_depth, jpeg_header, png_header
    w, h, bd, ct = png_header(depth[0].read_bytes())
    assert (bd, ct) == (16, 0)
    K = Intrinsics(w, h, 525.0, 525.0, 319.5, 239.5)
    import cv2
    d = decode_depth(str(depth[0]), K)
    np.testing.assert_array_equal(d, cv2.imread(str(depth[0]), cv2.IMREAD_UNCHANGED))
    cw, ch, _ = jpeg_header(color[0].read_bytes())
    c = decode_color(str(color[0]), Intrinsics(cw, ch, 525.0, 525.0, 319.5, 239.5))
    np.testing.assert_array_equal(c, cv2.imread(str(color[0])))
    # straight to grey (what the face search reads): libjpeg's luminance, within a couple of
    # levels of converting the colour image
    g = decode_color(str(color[0]), Intrinsics(cw, ch, 525.0, 525.0, 319.5, 239.5), gray=True)
    assert g.shape == (ch, cw) and g.dtype == np.uint8
    diff = np.abs(g.astype(int) - cv2.cvtColor(c, cv2.COLOR_BGR2GRAY).astype(int))
    assert diff.mean() < 1.0 and diff.max() <= 8


def test_colour_video_sequential_and_backwards(tmp_path):
    import cv2
    folder = tmp_path / "vid"
    with TakeWriter(folder, "kinect_v1", 30.0) as w:
        w.add_camera("a", depth_intrinsics=K_SMALL, depth=False, color=False)
        for f in range(6):
            w.write_skeleton("a", f, f * 33333, 0, np.zeros((20, 3)) + 1, np.full(20, 2))
    vw = cv2.VideoWriter(str(folder / "a" / "color.avi"), cv2.VideoWriter_fourcc(*"MJPG"),
                         30, (32, 24))
    if not vw.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for f in range(6):
        vw.write(np.full((24, 32, 3), 40 * f, np.uint8))
    vw.release()
    m = _manifest(folder)
    m["cameras"][0]["color"] = "a/color.avi"
    _rewrite(folder, m)
    cam = load_take(folder).cameras[0]
    assert "color" in cam.streams
    for f in (0, 1, 4, 2, 5):
        img = cam.read_color(f)
        assert img.shape == (24, 32, 3) and abs(float(img.mean()) - 40 * f) < 6, f
    with pytest.raises(TakeError, match="6 frames|ends"):
        cam.read_color(6)
    g = cam.read_gray(3)
    assert g.shape == (24, 32) and abs(float(g.mean()) - 120) < 6
    m["cameras"][0]["color_intrinsics"] = {"width": 64, "height": 48, "fx": 30, "fy": 30,
                                           "cx": 32, "cy": 24}
    _rewrite(folder, m)
    with pytest.raises(TakeError, match="32x24, expected 64x48"):
        load_take(folder).cameras[0].read_color(0)


# ---------------------------------------------------------------------------------------
# load_take dispatch and laziness

def test_nothing_is_decoded_at_load_time(take_dir, monkeypatch):
    import fusion.readers.images as im
    calls = []
    monkeypatch.setattr(im, "decode_depth", lambda *a: calls.append(a) or None)
    monkeypatch.setattr(im, "decode_color", lambda *a: calls.append(a) or None)
    take = load_take(take_dir)
    take.timeline
    assert calls == []
    take.cameras[0].read_depth(2)
    assert len(calls) == 1 and calls[0][0].endswith(os.path.join("north", "depth", "000002.png"))


def test_dispatch_errors(take_dir, tmp_path):
    with pytest.raises(TakeError, match="no such file"):
        load_take(tmp_path / "nope.json")
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(TakeError, match="unknown file type '.txt'"):
        load_take(tmp_path / "a.txt")
    (tmp_path / "b.skeleton").write_text("0\n")
    (tmp_path / "c.json").write_text("{}")
    with pytest.raises(TakeError, match="cannot mix"):
        load_take([tmp_path / "b.skeleton", tmp_path / "c.json"])
    with pytest.raises(TakeError, match="alone"):
        load_take([take_dir / "take.json", tmp_path / "c.json"])
    with pytest.raises(TakeError, match="folder can only be given alone"):
        load_take([take_dir, tmp_path / "c.json"])
    with pytest.raises(TakeError, match="no take.json"):
        load_take(tmp_path)
    with pytest.raises(TakeError, match="no input"):
        load_take([])
    with pytest.raises(TakeError, match="frames"):
        load_take(tmp_path / "c.json")        # neither a manifest nor Azure output
    # a list holding one take.json, as the Blender file browser passes it
    assert len(load_take([str(take_dir / "take.json")]).cameras) == 2


def test_read_gray_from_any_colour_reader(take_dir):
    import cv2
    cam = load_take(take_dir).cameras[0]
    g, c = cam.read_gray(1), cam.read_color(1)
    assert g.ndim == 2 and g.shape == c.shape[:2]
    assert np.abs(g.astype(int) - cv2.cvtColor(c, cv2.COLOR_BGR2GRAY).astype(int)).mean() < 1.5
    # a reader that only knows colour (a plug-in format) is converted
    cam.color_reader = lambda f: np.full((4, 5, 3), (10, 20, 30), np.uint8)
    assert cam.read_gray(0).shape == (4, 5) and int(cam.read_gray(0)[0, 0]) == 22
    cam.color_reader = None
    with pytest.raises(TakeError, match="no colour stream"):
        cam.read_gray(0)
