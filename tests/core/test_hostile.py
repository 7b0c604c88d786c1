"""Hostile input and output paths: every case found by the mutational fuzz run and the
hand-made hostile cases. Each one exits 2 from the CLI with exactly one line on stderr
naming the file and the problem (or raises TakeError naming it), in bounded time and memory,
and leaves every input file as it was and no temporary behind.

Cases that could hang (FIFOs) or allocate (a PNG chunk bomb) run the CLI in a subprocess with
a timeout; the rest call ``fusion.cli.main`` in-process and read stderr at the descriptor
level (``capfd``), so OpenCV's own C++ warnings would be seen too.
"""
import hashlib
import io
import json
import os
import shutil
import struct
import subprocess
import sys
import warnings
import zlib

import numpy as np
import pytest

from fusion.cli import main
from fusion.errors import TakeError
from fusion.joints import AZURE_KINECT
from fusion.readers import checks as C
from fusion.readers import images
from fusion.readers.images import decode_depth, png_chunks
from fusion.take import Intrinsics

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BIG = "9" * 400            # more digits than any float holds (1e308)


@pytest.fixture(autouse=True)
def _debug(monkeypatch):
    # a bug must surface as a traceback here, not as the CLI's "internal error" line
    monkeypatch.setenv("FUSION_DEBUG", "1")


@pytest.fixture(scope="module")
def sim_take(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim") / "take"
    rc = main(["simulate", "--builtin", "walk360", "--sensors", "2", "--frames", "8",
               "--image-scale", "0.1", "--seed", "1", "-o", str(d), "--quiet"])
    assert rc == 0
    return d


@pytest.fixture
def take(sim_take, tmp_path):
    d = tmp_path / "take"
    shutil.copytree(sim_take, d, symlinks=True)
    return d


def snapshot(folder):
    """relative path -> sha256 (files) or 'link:target' / 'fifo' of everything in folder."""
    out = {}
    for dp, dns, fns in os.walk(folder):
        for n in dns + fns:
            p = os.path.join(dp, n)
            rel = os.path.relpath(p, folder)
            if os.path.islink(p):
                out[rel] = "link:" + os.readlink(p)
            elif os.path.isfile(p):
                with open(p, "rb") as f:
                    out[rel] = hashlib.sha256(f.read()).hexdigest()
            elif os.path.isdir(p):
                out[rel] = "dir"
            else:
                out[rel] = "other"
    return out


def cli(capfd, *args):
    """(exit code, stderr lines) of an in-process CLI run."""
    capfd.readouterr()
    rc = main([str(a) for a in args])
    err = capfd.readouterr().err
    return rc, err.splitlines()


def cli_proc(*args, timeout=60):
    """(exit code, stderr lines) of a CLI run in a subprocess (hangs end at ``timeout``)."""
    env = dict(os.environ, FUSION_DEBUG="1")
    p = subprocess.run([sys.executable, "-m", "fusion", *map(str, args)], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout, env=env)
    return p.returncode, p.stderr.splitlines()


def one_error(rc, lines, *needles):
    assert rc == 2, lines
    assert len(lines) == 1, lines
    assert lines[0].startswith("error: "), lines
    for n in needles:
        assert str(n) in lines[0], (n, lines)


def edit_manifest(take, fn, raw=None):
    p = take / "take.json"
    if raw is not None:
        p.write_text(raw)
        return p
    m = json.loads(p.read_text())
    fn(m)
    p.write_text(json.dumps(m, indent=1))
    return p


def ntu_text(n=3, body_id="72057594037930000"):
    rng = np.random.default_rng(0)
    out = [str(n)]
    for _ in range(n):
        out += ["1", f"{body_id} 0 1 1 1 1 0 0.1 0.1 2", "25"]
        for j in range(25):
            x, y, z = rng.normal(0, 0.3, 3) + (0, 0, 3)
            out.append(f"{x:.4f} {y:.4f} {z:.4f} 250 200 900 500 1 0 0 0 2")
    return "\n".join(out) + "\n"


def azure_doc(n=3):
    J = len(AZURE_KINECT)
    rng = np.random.default_rng(0)
    return {"frames": [{"timestamp_usec": 1000 + 33333 * f, "frame_id": f,
                        "bodies": [{"body_id": 1,
                                    "joint_positions": (rng.normal(0, 300, (J, 3))
                                                        + (0, 0, 2500)).tolist()}]}
                       for f in range(n)]}


# ---------------------------------------------------------------------------------------
# numbers: integers too large for a float / for 64 bits

def test_huge_integer_fps(take, capfd):
    before = snapshot(take)
    p = edit_manifest(take, None, raw=(take / "take.json").read_text().replace(
        '"fps": 30.0', f'"fps": {BIG}', 1))
    assert BIG in p.read_text()
    before["take.json"] = snapshot(take)["take.json"]
    for cmd in (["inspect", take], ["fuse", take, "-o", take.parent / "f.csv", "--quiet"]):
        rc, lines = cli(capfd, *cmd)
        one_error(rc, lines, "take.json", "400 digits")
        assert len(lines[0]) < 300
    assert snapshot(take) == before and not (take.parent / "f.csv").exists()


def test_huge_integer_extrinsics_and_intrinsics(take, capfd):
    text = (take / "take.json").read_text()
    m = json.loads(text)
    m["cameras"][0]["extrinsics"] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    raw = json.dumps(m).replace("[1, 0, 0, 0]", f"[1, 0, 0, {BIG}]", 1)
    edit_manifest(take, None, raw=raw)
    rc, lines = cli(capfd, "inspect", take)
    one_error(rc, lines, "take.json")
    # the number checks themselves, for Python callers handing in huge ints
    with pytest.raises(TakeError, match="finite"):
        C.check_fps(10 ** 400)
    with pytest.raises(TakeError, match="not a finite number"):
        C.parse_rigid([[1, 0, 0, 10 ** 400], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    with pytest.raises(TakeError, match="finite"):
        C.parse_intrinsics(dict(width=64, height=48, fx=10 ** 400, fy=1, cx=1, cy=1))
    with warnings.catch_warnings():                 # found by fuzzing: no numpy warning
        warnings.simplefilter("error")
        with pytest.raises(TakeError, match="not orthonormal"):
            C.parse_rigid([[1e308, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    with pytest.raises(TakeError, match=r"\.\.\. \(401 characters\)"):
        C.parse_intrinsics(dict(width=10 ** 400, height=48, fx=1, fy=1, cx=1, cy=1))


def test_ntu_body_id_beyond_64_bits(tmp_path, capfd):
    p = tmp_path / "S001C001P001R001A001.skeleton"
    p.write_text(ntu_text(body_id=str(2 ** 70)))
    rc, lines = cli(capfd, "inspect", p)
    one_error(rc, lines, p, "64 bits")
    p.write_text(ntu_text(body_id="1" * 5000))     # longer than int() parses cheaply
    rc, lines = cli(capfd, "inspect", p)
    one_error(rc, lines, p, "bodyID")
    assert len(lines[0]) < 300
    p.write_text(ntu_text())                        # a real-sized NTU id is fine
    rc, lines = cli(capfd, "inspect", p)
    assert rc == 0


# ---------------------------------------------------------------------------------------
# full-match patterns

@pytest.mark.parametrize("key", ["depth", "color"])
def test_pattern_with_trailing_newline(take, capfd, key):
    ext = ".png" if key == "depth" else ".jpg"
    edit_manifest(take, lambda m: m["cameras"][0].__setitem__(
        key, f"cam1/{key}/{{frame:06d\n}}{ext}"))
    before = snapshot(take)
    rc, lines = cli(capfd, "inspect", take)
    one_error(rc, lines, "take.json", f"camera cam1.{key}", "not allowed")
    assert snapshot(take) == before


def test_camera_name_with_trailing_newline(take, capfd):
    edit_manifest(take, lambda m: m["cameras"][0].__setitem__("name", "cam1\n"))
    rc, lines = cli(capfd, "fuse", take, "-o", take.parent / "f.csv", "--quiet")
    one_error(rc, lines, "take.json", "camera name")
    assert not (take.parent / "f.csv").exists()
    with pytest.raises(TakeError):
        C.check_name("cam1\n")
    with pytest.raises(TakeError):
        C.check_pattern("a/{frame:06d\n}.png")
    from fusion.readers.ntu import NTU_NAME
    assert NTU_NAME.fullmatch("S001C001P001R001A001\n") is None


# ---------------------------------------------------------------------------------------
# FIFOs and devices: refused at once, never read

@pytest.fixture
def fifo_ok():
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this system")


def test_fifo_as_depth_frame(take, fifo_ok):
    f = take / "cam1" / "depth" / "000003.png"
    f.unlink()
    os.mkfifo(f)
    before = snapshot(take)
    rc, lines = cli_proc("fuse", take, "-o", take.parent / "f.csv", "--quiet")
    one_error(rc, lines, "000003.png", "named pipe (FIFO)")
    assert snapshot(take) == before
    assert sorted(os.listdir(take.parent)) == ["take"]          # no output, no temporary
    # the first frame (probed at load time) as a FIFO: an error, not "missing"
    f0 = take / "cam1" / "depth" / "000000.png"
    f0.unlink()
    os.mkfifo(f0)
    rc, lines = cli_proc("inspect", take)
    one_error(rc, lines, "000000.png", "named pipe (FIFO)")


def test_fifo_as_take_json_azure_ntu_and_csv(take, tmp_path, fifo_ok):
    fifo = tmp_path / "take.json"
    os.mkfifo(fifo)
    one_error(*cli_proc("inspect", fifo), fifo, "named pipe (FIFO)")
    az = tmp_path / "device.json"
    os.mkfifo(az)
    one_error(*cli_proc("inspect", az), az, "named pipe (FIFO)")
    ntu = tmp_path / "S001C001P001R001A001.skeleton"
    os.mkfifo(ntu)
    one_error(*cli_proc("inspect", ntu), ntu, "named pipe (FIFO)")
    csv = take / "cam2" / "skeleton.csv"
    csv.unlink()
    os.mkfifo(csv)
    one_error(*cli_proc("inspect", take), "skeleton.csv", "named pipe (FIFO)")
    # take.json inside the take folder as a FIFO
    (take / "take.json").unlink()
    os.mkfifo(take / "take.json")
    one_error(*cli_proc("inspect", take), "take.json", "named pipe (FIFO)")


def test_json_linked_to_dev_zero(take, tmp_path, capfd):
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    (take / "take.json").unlink()
    os.symlink("/dev/zero", take / "take.json")
    rc, lines = cli(capfd, "inspect", take / "take.json")
    one_error(rc, lines, "take.json", "character device")
    rc, lines = cli(capfd, "inspect", take)
    one_error(rc, lines, "take.json", "character device")
    az = tmp_path / "kinect.json"
    os.symlink("/dev/zero", az)
    rc, lines = cli(capfd, "inspect", az)
    one_error(rc, lines, az, "character device")
    with pytest.raises(TakeError, match="character device"):
        C.read_limited("/dev/zero", 1 << 30, "JSON file")


def test_open_regular_checks_the_opened_file(tmp_path, monkeypatch, fifo_ok):
    """A regular file swapped for a FIFO between the check and the open: the descriptor's
    own fstat refuses it, and the O_NONBLOCK open does not block."""
    fifo = tmp_path / "x.png"
    os.mkfifo(fifo)
    real_stat = os.stat
    import fusion.files
    monkeypatch.setattr(fusion.files, "check_regular", lambda *a, **k: real_stat(tmp_path))
    with pytest.raises(TakeError, match="named pipe"):
        C.open_regular(str(fifo), "frame file")


# ---------------------------------------------------------------------------------------
# PNG chunk bombs

def png(img, chunk_lengths=None, crc_fix=True):
    import cv2
    ok, buf = cv2.imencode(".png", img)
    return bytes(buf)


def set_chunk_length(data, ctype, length):
    i = 8
    while i < len(data):
        n, t = struct.unpack(">I4s", data[i:i + 8])
        if t == ctype:
            return data[:i] + struct.pack(">I", length) + data[i + 4:]
        i += 12 + n
    raise AssertionError(ctype)


def test_png_idat_claiming_2gb_is_refused_before_decoding(take, monkeypatch):
    img = np.random.default_rng(0).integers(0, 4000, (48, 64)).astype(np.uint16)
    bomb = set_chunk_length(png(img), b"IDAT", 2 ** 31 - 1)
    K = Intrinsics(64, 48, 58.5, 58.5, 31.5, 23.5)
    p = take / "bomb.png"
    p.write_bytes(bomb)

    def no_cv2():
        raise AssertionError("OpenCV was asked to decode a chunk bomb")
    monkeypatch.setattr(images, "_cv2", no_cv2)
    with pytest.raises(TakeError, match=r"chunk IDAT at byte \d+ declares 2147483647 bytes"):
        decode_depth(str(p), K)
    with pytest.raises(TakeError, match="bomb.png"):
        decode_depth(str(p), K)
    with pytest.raises(TakeError, match="no IEND"):
        png_chunks(png(img)[:-12], "x.png")
    good = png(img)
    for ctype in (b"acTL", b"fcTL"):
        with pytest.raises(TakeError, match="animated PNG"):
            png_chunks(good[:33] + chunk(ctype, b"\0" * 8) + good[33:], "x.png")
    with pytest.raises(TakeError, match="unknown critical chunk ABCD"):
        png_chunks(good[:33] + chunk(b"ABCD", b"") + good[33:], "x.png")
    # an ancillary chunk is dropped, the image decodes the same
    monkeypatch.undo()
    with_text = good[:33] + chunk(b"tEXt", b"Comment\0hello") + good[33:]
    assert b"tEXt" not in png_chunks(with_text, "x.png")
    p.write_bytes(with_text)
    assert (decode_depth(str(p), K) == img).all()
    bad_crc = bytearray(good)
    bad_crc[50] ^= 0xFF
    with pytest.raises(TakeError, match="CRC mismatch"):
        png_chunks(bytes(bad_crc), "x.png")


def chunk(ctype, body):
    return struct.pack(">I4s", len(body), ctype) + body + struct.pack(
        ">I", zlib.crc32(ctype + body))


def test_png_damaged_image_data_one_line(tmp_path, capfd):
    """Damage inside the compressed data is libpng's to find (checking it first would
    inflate every frame twice): decode_depth still raises one TakeError, and libpng's own
    "libpng error" line never reaches stderr."""
    img = np.zeros((48, 64), np.uint16)
    ihdr = png(img)[:33]
    raw = b"".join(b"\0" + b"\0" * 128 for _ in range(48))
    iend = chunk(b"IEND", b"")
    K = Intrinsics(64, 48, 58.5, 58.5, 31.5, 23.5)
    ok = ihdr + chunk(b"IDAT", zlib.compress(raw)) + iend
    assert png_chunks(ok, "x.png") == ok
    f = tmp_path / "d.png"
    f.write_bytes(ok)
    assert decode_depth(str(f), K).shape == (48, 64)
    cases = {
        "bomb": zlib.compress(b"\0" * (100 << 20), 9),     # 100 MB of zeros: libpng stops
        "short": zlib.compress(raw[:-10]),
        "garbage": b"\x78\x9c" + bytes(range(200)),
        "filter": zlib.compress(b"".join(b"\x07" + b"\0" * 128 for _ in range(48))),
    }
    for name, idat in cases.items():
        f.write_bytes(ihdr + chunk(b"IDAT", idat) + iend)
        capfd.readouterr()
        try:
            decode_depth(str(f), K)
        except TakeError as e:
            assert "d.png" in str(e) and "corrupt" in str(e), name
        err = capfd.readouterr().err
        assert err == "", (name, err)
    with pytest.raises(TakeError, match="zlib header"):
        png_chunks(ihdr + chunk(b"IDAT", b"\x00\x00" + zlib.compress(raw)) + iend, "x.png")
    with pytest.raises(TakeError, match="IEND chunk holds 4 bytes"):      # found by fuzzing
        png_chunks(ihdr + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"abcd"),
                   "x.png")
    split = zlib.compress(raw)
    two = ihdr + chunk(b"IDAT", split[:10]) + chunk(b"tEXt", b"a\0b") + \
        chunk(b"IDAT", split[10:]) + iend
    with pytest.raises(TakeError, match="not consecutive"):
        png_chunks(two, "x.png")


def test_real_depth_pngs_pass_the_checks(shared_data):
    files = sorted((shared_data / "rgbd").rglob("*.png"))
    if not files:
        pytest.skip("no PNGs in the shared rgbd folder")
    import cv2
    for f in files:
        data = f.read_bytes()
        clean = png_chunks(data, str(f))
        a = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        b = cv2.imdecode(np.frombuffer(clean, np.uint8), cv2.IMREAD_UNCHANGED)
        assert a.shape == b.shape and (a == b).all()


def test_png_bomb_through_fuse_bounded_memory(take):
    """End to end in a subprocess: exit 2, one line, and the process never grew to the 2 GB
    the bomb asked for (before the fix OpenCV allocated it)."""
    f = take / "cam1" / "depth" / "000002.png"
    f.write_bytes(set_chunk_length(f.read_bytes(), b"IDAT", 2 ** 31 - 1))
    before = snapshot(take)
    code = ("import resource, sys; from fusion.cli import main; rc = main(sys.argv[1:]); "
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stdout); "
            "sys.exit(rc)")
    p = subprocess.run([sys.executable, "-c", code, "fuse", str(take), "-o",
                        str(take.parent / "f.csv"), "--quiet"], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    one_error(p.returncode, p.stderr.splitlines(), "000002.png", "declares 2147483647 bytes")
    assert int(p.stdout.split()[-1]) < 600_000            # kB: far from 2 GB
    assert snapshot(take) == before


def test_corrupt_png_gives_one_line_no_opencv_warnings(take, capfd):
    """A PNG whose chunk structure is fine but whose image data is garbage: OpenCV fails
    to decode it and would print its own [ WARN ] lines; only our error reaches stderr."""
    f = take / "cam1" / "depth" / "000004.png"
    data = bytearray(f.read_bytes())
    i = 8
    while True:
        n, t = struct.unpack(">I4s", bytes(data[i:i + 8]))
        if t == b"IDAT":
            break
        i += 12 + n
    data[i + 8:i + 8 + n] = bytes(np.random.default_rng(3).integers(0, 256, n, np.uint8))
    f.write_bytes(bytes(data))
    rc, lines = cli(capfd, "fuse", take, "-o", take.parent / "f.csv", "--quiet")
    one_error(rc, lines, "000004.png", "corrupt")
    rc, lines = cli_proc("fuse", take, "-o", take.parent / "f.csv", "--quiet")
    one_error(rc, lines, "000004.png", "corrupt")


# ---------------------------------------------------------------------------------------
# output paths

def test_output_onto_the_takes_own_files(take, capfd):
    before = snapshot(take)
    for target in ("take.json", "cam1/skeleton.csv"):
        for extra in ([], ["--force"]):
            rc, lines = cli(capfd, "fuse", take, "-o", take / target, "--quiet", *extra)
            one_error(rc, lines, target, "file of the input take")
            rc, lines = cli(capfd, "fuse", take, "-o", take.parent / "f.csv", "--report",
                            take / target, "--quiet", *extra)
            one_error(rc, lines, target, "file of the input take")
    # inside a camera's folder, and frame-like names, even new ones
    rc, lines = cli(capfd, "fuse", take, "-o", take / "cam1" / "fused.csv", "--quiet")
    one_error(rc, lines, "subfolder of the input take")
    rc, lines = cli(capfd, "fuse", take, "-o", take / "000000.png", "--quiet")
    one_error(rc, lines, "frame-like")
    # a hard link to a take file elsewhere is the same file
    os.link(take / "cam1" / "skeleton.csv", take.parent / "hard.csv")
    rc, lines = cli(capfd, "fuse", take, "-o", take.parent / "hard.csv", "--quiet", "--force")
    one_error(rc, lines, "hard.csv", "link to a file of the input take")
    os.unlink(take.parent / "hard.csv")
    assert snapshot(take) == before
    assert sorted(os.listdir(take.parent)) == ["take"]
    # NTU / Azure inputs are protected the same way
    ntu = take.parent / "S001C001P001R001A001.skeleton"
    ntu.write_text(ntu_text())
    h = ntu.read_bytes()
    rc, lines = cli(capfd, "fuse", ntu, "-o", ntu, "--quiet", "--force")
    one_error(rc, lines, ntu.name, "file of the input take")
    assert ntu.read_bytes() == h


def test_output_is_a_folder_or_a_link(take, tmp_path, capfd):
    before = snapshot(take)
    out = tmp_path / "outdir"
    out.mkdir()
    for extra in ([], ["--force"]):
        rc, lines = cli(capfd, "fuse", take, "-o", out, "--quiet", *extra)
        one_error(rc, lines, out, "is a folder")
    rc, lines = cli(capfd, "fuse", take, "-o", str(out) + os.sep, "--quiet")
    one_error(rc, lines, "names a folder")
    assert os.listdir(out) == []
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    link = tmp_path / "fused.csv"
    os.symlink(victim, link)
    rc, lines = cli(capfd, "fuse", take, "-o", link, "--quiet", "--force")
    one_error(rc, lines, "fused.csv", "symbolic link")
    os.unlink(link)
    os.symlink(tmp_path / "nowhere", link)                   # dangling
    rc, lines = cli(capfd, "fuse", take, "-o", link, "--quiet", "--force")
    one_error(rc, lines, "symbolic link")
    assert victim.read_text() == "keep me" and not (tmp_path / "nowhere").exists()
    rc, lines = cli(capfd, "fuse", take, "-o", tmp_path / "no" / "f.csv", "--quiet")
    one_error(rc, lines, "folder does not exist")
    assert snapshot(take) == before


def test_symlink_planted_at_the_temporary_name(take, tmp_path, capfd):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    out = tmp_path / "out"
    out.mkdir()
    os.symlink(victim, out / "fused.csv.part")             # the old fixed name
    os.symlink(victim, out / "report.json.part")
    rc, lines = cli(capfd, "fuse", take, "-o", out / "fused.csv", "--report",
                    out / "report.json", "--quiet")
    assert rc == 0, lines
    assert victim.read_text() == "keep me"
    assert sorted(os.listdir(out)) == ["fused.csv", "fused.csv.part", "report.json",
                                       "report.json.part"]
    assert os.path.islink(out / "fused.csv.part")
    assert (out / "fused.csv").read_text().startswith("frame,timestamp_us,joint")
    json.loads((out / "report.json").read_text())


def test_existing_output_needs_force(take, tmp_path, capfd):
    out = tmp_path / "f.csv"
    out.write_text("precious")
    rep = tmp_path / "r.json"
    rc, lines = cli(capfd, "fuse", take, "-o", out, "--quiet")
    one_error(rc, lines, "f.csv", "exists; use --force")
    assert out.read_text() == "precious"
    rep.write_text("precious")
    rc, lines = cli(capfd, "fuse", take, "-o", tmp_path / "g.csv", "--report", rep, "--quiet")
    one_error(rc, lines, "r.json", "exists; use --force")
    assert rep.read_text() == "precious" and not (tmp_path / "g.csv").exists()
    rc, lines = cli(capfd, "fuse", take, "-o", out, "--report", out, "--quiet", "--force")
    one_error(rc, lines, "two outputs name the same file")
    rc, lines = cli(capfd, "fuse", take, "-o", out, "--report", rep, "--quiet", "--force")
    assert rc == 0, lines
    assert out.read_text().startswith("frame,") and rep.read_text().startswith("{")
    assert oct(os.stat(out).st_mode & 0o777) == oct(0o666 & ~_umask())
    assert sorted(os.listdir(tmp_path)) == ["f.csv", "r.json", "take"]
    # a new file at the take folder's top level is the documented place (README)
    rc, lines = cli(capfd, "fuse", take, "-o", take / "fused.csv", "--quiet")
    assert rc == 0, lines


def _umask():
    m = os.umask(0o022)
    os.umask(m)
    return m


def test_failed_write_leaves_no_temporary_and_the_old_output(tmp_path):
    from fusion.fused_csv import write_fused_csv
    from fusion.joints import KINECT_V1
    out = tmp_path / "f.csv"
    out.write_text("old")
    J = len(KINECT_V1)

    class Boom:
        def __getitem__(self, t):
            if t == 3:
                raise RuntimeError("disk on fire")
            return ["cam1"] * J
    with pytest.raises(RuntimeError):
        write_fused_csv(out, KINECT_V1, np.arange(5), np.zeros((5, J, 3)), Boom())
    assert out.read_text() == "old" and os.listdir(tmp_path) == ["f.csv"]


def test_stale_temporaries_of_a_killed_run_are_harmless(take, tmp_path, capfd):
    """A SIGKILL mid-write leaves a hidden .part file (nothing can clean it): the next run
    picks another unique name, so it neither trips on it nor touches it."""
    out = tmp_path / "f.csv"
    code = ("import os, sys, fusion.outpath as o\n"
            "with o.atomic_output(sys.argv[1]) as f:\n"
            "    f.write('partial'); f.flush(); os.kill(os.getpid(), 9)\n")
    p = subprocess.run([sys.executable, "-c", code, str(out)], cwd=ROOT, timeout=60)
    assert p.returncode == -9
    stale = [n for n in os.listdir(tmp_path) if n.endswith(".part")]
    assert len(stale) == 1 and stale[0].startswith(".f.csv.") and not out.exists()
    rc, lines = cli(capfd, "fuse", take, "-o", out, "--quiet")
    assert rc == 0, lines
    assert (tmp_path / stale[0]).read_text() == "partial"
    assert sorted(os.listdir(tmp_path)) == sorted([".gitkeep"] * 0 + [stale[0], "f.csv",
                                                                        "take"])


def test_simulate_output_policy(tmp_path, capfd):
    target = tmp_path / "real"
    target.mkdir()
    (target / "keep.txt").write_text("keep")
    link = tmp_path / "link"
    os.symlink(target, link)
    rc, lines = cli(capfd, "simulate", "--builtin", "walk360", "--frames", "4", "--no-depth",
                    "--no-color", "-o", link, "--quiet", "--force")
    one_error(rc, lines, "symbolic link")
    assert os.listdir(target) == ["keep.txt"]
    # an earlier take folder holding the run's own motion file is not replaced
    take = tmp_path / "old"
    rc, _ = cli(capfd, "simulate", "--builtin", "walk360", "--frames", "4", "--no-depth",
                "--no-color", "-o", take, "--quiet")
    assert rc == 0
    bvh = take / "motion.bvh"
    shutil.copy(os.path.join(os.path.dirname(__file__), "..", "..", "tests", "core",
                             "test_bvh.py"), bvh)       # any file: refused before parsing
    rc, lines = cli(capfd, "simulate", "--motion", bvh, "--frames", "4", "--no-depth",
                    "--no-color", "-o", take, "--quiet", "--force")
    one_error(rc, lines, "holds an input of this run")
    assert bvh.exists()


def test_evaluate_report_never_replaces_its_inputs(take, capfd):
    rc, _ = cli(capfd, "fuse", take, "-o", take / "fused.csv", "--quiet")
    assert rc == 0
    before = snapshot(take)
    for target in (take / "fused.csv", take / "take.json",
                   take / "ground_truth" / "joints.csv"):
        capfd.readouterr()
        rc = main(["evaluate", str(take / "fused.csv"), str(take), "--json", str(target)])
        err = capfd.readouterr().err.splitlines()
        one_error(rc, err, target.name)
    assert snapshot(take) == before


# ---------------------------------------------------------------------------------------
# messages

def test_progress_off_a_terminal_is_plain_lines(monkeypatch):
    from fusion.cli_fuse import _Bar
    clock = [0.0]
    monkeypatch.setattr("fusion.cli_fuse.time.perf_counter", lambda: clock[0])
    s = io.StringIO()
    bar = _Bar(True, stream=s)
    for k in range(101):
        clock[0] = k * 0.2                          # 20 s in all
        bar(k / 100, f"frame {k}")
    text = s.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert 3 <= len(lines) <= 6 and lines[-1].startswith("100%")

    class Tty(io.StringIO):
        def isatty(self):
            return True
    t = Tty()
    bar = _Bar(True, stream=t)
    for k in range(101):
        bar(k / 100, "x")
    assert t.getvalue().count("\r") > 50


def test_internal_error_is_one_line_exit_1(monkeypatch, capfd):
    import fusion.cli_inspect as ci

    def boom(args):
        raise OverflowError("int too large to convert to float")
    monkeypatch.setattr(ci, "run", boom)
    monkeypatch.delenv("FUSION_DEBUG")
    rc, lines = cli(capfd, "inspect", "x")
    assert rc == 1 and len(lines) == 1
    assert lines[0].startswith("internal error, please report: OverflowError")
    monkeypatch.setenv("FUSION_DEBUG", "1")
    with pytest.raises(OverflowError):
        main(["inspect", "x"])


def test_fifo_as_fused_csv_for_evaluate(take, fifo_ok):
    fifo = take.parent / "fused.csv"
    os.mkfifo(fifo)
    rc, lines = cli_proc("evaluate", fifo, take)
    one_error(rc, lines, "fused.csv", "named pipe (FIFO)")


def test_libjpeg_lines_kept_off_stderr_other_output_passed_on(tmp_path, capfd):
    import threading
    import cv2
    img = (np.random.default_rng(0).random((48, 64, 3)) * 255).astype(np.uint8)
    data = bytearray(bytes(cv2.imencode(".jpg", img)[1]))
    data[300:400] = b"\x55" * 100                      # damage the entropy-coded data
    p = tmp_path / "c.jpg"
    p.write_bytes(bytes(data))
    K = Intrinsics(64, 48, 50, 50, 32, 24)
    capfd.readouterr()

    def work():
        for _ in range(30):
            images.decode_color(str(p), K)
    threads = [threading.Thread(target=work) for _ in range(3)]
    for t in threads:
        t.start()
    for k in range(5):
        print(f"tick {k}", file=sys.stderr, flush=True)
    for t in threads:
        t.join()
    err = capfd.readouterr().err
    assert "Corrupt JPEG" not in err
    assert [ln for ln in err.splitlines()] == [f"tick {k}" for k in range(5)]


def test_absurd_colour_focal_length_fuses(sim_take, tmp_path, capfd):
    """Found by the fuzz harness: fx = 65535 on a 64 px colour image made the projected head
    thousands of pixels wide, and the face search resized its crop to 0 px (cv2.error)."""
    take = tmp_path / "take"
    shutil.copytree(sim_take, take)
    edit_manifest(take, lambda m: m["cameras"][1]["color_intrinsics"].__setitem__(
        "fx", 65535))
    rc, lines = cli(capfd, "fuse", take, "-o", tmp_path / "f.csv", "--quiet")
    assert rc == 0, lines
    from fusion.engine.faces import FaceDetector
    img = np.zeros((48, 64, 3), np.uint8)
    out = FaceDetector().detect(img, np.array([32.0, 24.0]), 4000.0, 2.0)
    assert np.isnan(out).all()
