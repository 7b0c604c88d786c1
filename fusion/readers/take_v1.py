"""Take format v1: a folder with take.json and per-camera skeleton.csv (+ depth/colour).

See docs/take-format.md for what is checked. The skeleton CSV is parsed in chunks with
numpy/str.split (no Python work per value where avoidable), so a 10-minute, 4-camera take
(1.4M rows) opens in a few seconds and memory stays bounded by the chunk size.
"""
from __future__ import annotations

import json
import os

import numpy as np

from ..errors import TakeError
from .images import color_reader, depth_reader, VIDEO_EXTS, IMAGE_EXTS
from ..joints import JOINT_SETS, JointSet
from ..take import Camera, Clock, SkeletonStream, Take
from . import checks as C

MAX_MANIFEST_BYTES = 1 << 20
MAX_CSV_BYTES = 1 << 30            # 1 GiB per camera: hours of skeletons
MAX_CSV_ROWS = 12_000_000        # ~50 bytes each in memory while parsing
MAX_LINE = 4096
MAX_BODIES = 64                    # distinct body ids per camera over the take
MAX_CELLS = 12_000_000             # frames x bodies x joints held in memory per camera
MAX_FRAME_INDEX = 1_000_000_000
MAX_ABS_TIMESTAMP = 10 ** 17       # microseconds (about 3000 years)
CHUNK_BYTES = 8 << 20
CSV_COLUMNS = ["frame", "timestamp_us", "body", "joint", "x", "y", "z", "state"]

TOP_KEYS = {"format", "version", "joint_set", "fps", "cameras"}
CAM_KEYS = {"name", "skeleton", "depth", "color", "depth_intrinsics", "color_intrinsics",
            "depth_to_color", "extrinsics", "time_offset_s"}
# a camera clock more than this many seconds off the take's is a unit mistake, not a clock
MAX_TIME_OFFSET_S = 86_400.0


def _reject_constant(name):
    raise ValueError(f"{name} is not a number JSON allows")


# No integer any reader accepts has more digits than this (the largest are 64-bit body ids);
# refusing longer literals while parsing keeps 400-digit numbers (too large for a float)
# out of every later check, and int() of a long digit string is costly.
MAX_INT_DIGITS = 20


def _parse_int(text):
    digits = len(text) - (text[0] == "-")
    if digits > MAX_INT_DIGITS:
        raise ValueError(f"an integer has {digits} digits, more than the {MAX_INT_DIGITS} "
                         f"any field allows")
    return int(text)


def read_json(path: str, limit: int, what: str):
    """Parse a JSON file of at most ``limit`` bytes, holding only one copy of its text."""
    return parse_json(C.read_limited(path, limit, what), path, what)


def parse_json(data: bytes, path: str, what: str):
    text = C.decode_utf8(data, path, what)
    del data   # the caller's reference is gone too (read_json): keep one copy only
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_int=_parse_int)
    except json.JSONDecodeError as e:
        raise TakeError(f"{what} is not valid JSON: {e.msg}", path,
                        f"line {e.lineno} column {e.colno}") from None
    except ValueError as e:   # NaN / Infinity, or an integer with too many digits
        raise TakeError(f"{what} is not valid JSON: {e}", path) from None
    except RecursionError:
        raise TakeError(f"{what} is nested too deeply", path) from None


def manifest_path(path) -> str:
    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "take.json")
        if not os.path.lexists(path):
            raise TakeError("folder has no take.json (expected a take folder)",
                            os.path.dirname(path))
        C.check_regular(path, "take.json")
    return path


def load_take_v1(path, manifest=None) -> Take:
    """Load a take from its take.json (or the folder holding it)."""
    path = manifest_path(path)
    folder = os.path.dirname(os.path.abspath(path))
    folder_real = os.path.realpath(folder)
    if manifest is None:
        manifest = parse_json(C.read_limited(path, MAX_MANIFEST_BYTES, "take.json"), path,
                              "take.json")
    warnings = []
    m = manifest
    if not isinstance(m, dict):
        raise TakeError(f"take.json holds a {type(m).__name__}, expected an object", path)
    missing = [k for k in ("format", "version", "joint_set", "fps", "cameras") if k not in m]
    if missing:
        raise TakeError(f"missing key(s) {', '.join(missing)}", path)
    if m["format"] != "multi-kinect-take":
        raise TakeError(f"format is {m['format']!r}, expected 'multi-kinect-take'", path,
                        "format")
    if type(m["version"]) is not int or m["version"] != 1:
        raise TakeError(f"version is {m['version']!r}, expected 1 (this reader knows "
                        f"format version 1 only)", path, "version")
    js_name = m["joint_set"]
    if not isinstance(js_name, str) or js_name not in JOINT_SETS:
        raise TakeError(f"joint_set is {js_name!r}, expected one of "
                        f"{', '.join(JOINT_SETS)}", path, "joint_set")
    js = JOINT_SETS[js_name]
    fps = C.check_fps(m["fps"], path)
    cams = m["cameras"]
    if not isinstance(cams, list) or not 1 <= len(cams) <= C.MAX_CAMERAS:
        n = len(cams) if isinstance(cams, list) else type(cams).__name__
        raise TakeError(f"cameras has {n} entries, expected a list of 1 to "
                        f"{C.MAX_CAMERAS}", path, "cameras")
    for k in sorted(set(m) - TOP_KEYS):
        warnings.append(f"take.json: unknown key {k!r} ignored")
    cameras, names = [], set()
    for i, cd in enumerate(cams):
        cam = _camera(cd, i, js, fps, path, folder_real, names, warnings)
        names.add(cam.name)
        cameras.append(cam)
    name = os.path.basename(folder.rstrip(os.sep)) or "take"
    return Take(name=name, joint_set=js, fps=fps, cameras=cameras, source=path,
                warnings=warnings)


def _camera(cd, i, js: JointSet, fps, path, folder_real, names, warnings) -> Camera:
    where = f"cameras[{i}]"
    if not isinstance(cd, dict):
        raise TakeError(f"camera entry is a {type(cd).__name__}, expected an object",
                        path, where)
    for k in ("name", "skeleton"):
        if k not in cd:
            raise TakeError(f"camera has no {k!r}", path, where)
    name = C.check_name(cd["name"], path, f"{where}.name")
    where = f"camera {name}"
    if name in names:
        raise TakeError(f"camera name {name!r} is used twice, expected unique names", path,
                        where)
    for k in sorted(set(cd) - CAM_KEYS):
        warnings.append(f"take.json {where}: unknown key {k!r} ignored")
    if "depth_intrinsics" in cd:
        dK = C.parse_intrinsics(cd["depth_intrinsics"], path, f"{where}.depth_intrinsics")
    else:
        dK = C.parse_intrinsics(js.default_depth)
    cK = (C.parse_intrinsics(cd["color_intrinsics"], path, f"{where}.color_intrinsics")
          if "color_intrinsics" in cd else None)
    d2c = (C.parse_rigid(cd["depth_to_color"], path, f"{where}.depth_to_color")
           if "depth_to_color" in cd else np.eye(4))
    ext = (C.parse_rigid(cd["extrinsics"], path, f"{where}.extrinsics")
           if "extrinsics" in cd else None)

    skel_rel = cd["skeleton"]
    C.check_relative(skel_rel, path, f"{where}.skeleton")
    skel_path = C.resolve_inside(folder_real, skel_rel, path, f"{where}.skeleton")
    if not os.path.lexists(skel_path):
        raise TakeError(f"skeleton file {skel_rel!r} of camera {name} is missing "
                        f"(the skeleton stream is required)", path, f"{where}.skeleton")
    stream = read_skeleton_csv(skel_path, js)   # refuses a FIFO, a device or a folder

    depth = color = None
    first = int(stream.frames[0]) if len(stream) else 0
    if "depth" in cd:
        pat = C.check_pattern(cd["depth"], path, f"{where}.depth")
        if not pat.lower().endswith(".png"):
            raise TakeError(f"depth pattern {pat!r} must name .png files", path,
                            f"{where}.depth")
        if _exists(folder_real, pat.format(frame=first)):
            depth = depth_reader(folder_real, pat, dK, path)
        else:
            warnings.append(f"camera {name}: depth frame {pat.format(frame=first)} is "
                            f"missing; the depth stream is treated as absent, so occlusion "
                            f"(O) and surface normals (F) are skipped for this camera")
    else:
        warnings.append(f"camera {name}: no depth stream; occlusion (O) and surface "
                        f"normals (F) are skipped for this camera")
    if "color" in cd:
        raw = cd["color"]
        video = isinstance(raw, str) and raw.lower().endswith(VIDEO_EXTS) and "{" not in raw
        pat = (C.check_relative(raw, path, f"{where}.color") if video
               else C.check_pattern(raw, path, f"{where}.color"))
        if not video and not pat.lower().endswith(IMAGE_EXTS):
            raise TakeError(f"color pattern {pat!r} must name .jpg/.jpeg/.png files or one "
                            f".mp4/.avi video", path, f"{where}.color")
        probe = pat if video else pat.format(frame=first)
        if _exists(folder_real, probe):
            color = color_reader(folder_real, pat, cK or dK, path)
        else:
            warnings.append(f"camera {name}: colour file {probe} is missing; the colour "
                            f"stream is treated as absent, so face gating is skipped for "
                            f"this camera")
    else:
        warnings.append(f"camera {name}: no colour stream; face gating is skipped for this "
                        f"camera")
    off = _time_offset(cd, path, where)
    return Camera(name=name, skeleton=stream, depth_intrinsics=dK, color_intrinsics=cK,
                  depth_to_color=d2c, extrinsics=ext, depth_reader=depth,
                  color_reader=color, source=skel_path, time_offset_s=off,
                  clock=Clock(offset_s=off, source="file") if off is not None else Clock())


def _time_offset(cd, path, where):
    """``time_offset_s``: seconds added to the camera's timestamps (absent: None)."""
    if "time_offset_s" not in cd:
        return None
    v = cd["time_offset_s"]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise TakeError(f"time_offset_s must be a finite number of seconds, got {v!r}",
                        path, f"{where}.time_offset_s")
    if abs(v) > MAX_TIME_OFFSET_S:
        raise TakeError(f"time_offset_s {v!r} is more than a day; it must be in seconds",
                        path, f"{where}.time_offset_s")
    return float(v)


def _exists(folder_real, rel) -> bool:
    """Whether a stream's probe file exists; something there that is not a regular file
    (a FIFO would block the first read) is an error, not a missing stream."""
    # resolve_inside refuses a link out of the folder even for this probe
    full = C.resolve_inside(folder_real, rel)
    if not os.path.lexists(full):
        return False
    C.check_regular(full, "frame file", missing="frame file is a broken link")
    return True


# ---------------------------------------------------------------------------------------
# skeleton.csv

def _chunks(f, path):
    """Yield the file in blocks of whole lines (each ending in a newline)."""
    carry = b""
    total = 0
    while True:
        block = f.read(CHUNK_BYTES)
        total += len(block)
        if total > MAX_CSV_BYTES:
            raise TakeError(f"skeleton CSV is more than {MAX_CSV_BYTES} bytes", path)
        if not block:
            if carry:
                yield carry + b"\n"
            return
        data = carry + block
        cut = data.rfind(b"\n")
        if cut < 0:
            if len(data) > MAX_LINE:
                raise TakeError(f"a line is longer than {MAX_LINE} bytes", path)
            carry = data
            continue
        carry = data[cut + 1:]
        if len(carry) > MAX_LINE:
            raise TakeError(f"a line is longer than {MAX_LINE} bytes", path)
        yield data[:cut + 1]


def _bad_token(col, conv):
    """(index, token) of the first token ``conv`` refuses; only run on the error path."""
    for k, t in enumerate(col):
        try:
            conv(t)
        except (ValueError, OverflowError):
            return k, t
    return 0, col[0] if col else ""


def _parse_chunk(chunk: bytes, line0: int, path, js: JointSet):
    """Rows of one chunk of complete lines; line0 = file line number of its first line."""
    if b"\r" in chunk:
        chunk = chunk.replace(b"\r\n", b"\n")
    b = np.frombuffer(chunk, np.uint8)
    ends = np.flatnonzero(b == 10)
    starts = np.concatenate(([0], ends[:-1] + 1))
    lengths = ends - starts
    if lengths.size and lengths.max() > MAX_LINE:
        k = int(np.argmax(lengths > MAX_LINE))
        raise TakeError(f"line is {int(lengths[k])} bytes, expected at most {MAX_LINE}",
                        path, f"line {line0 + k}")
    # Blank lines are allowed only at the very end of the file (checked by the caller).
    blank = lengths == 0
    commas = np.add.reduceat((b == 44).astype(np.uint8), starts, dtype=np.int64) \
        if len(starts) else np.zeros(0, np.int64)
    commas[blank] = 7
    bad = np.flatnonzero(commas != 7)
    if bad.size:
        k = int(bad[0])
        raise TakeError(f"{int(commas[k]) + 1} columns, expected 8 "
                        f"({','.join(CSV_COLUMNS)})", path, f"line {line0 + k}")
    # Lines whose x,y,z are all empty hold ",,,," (joint and state are never empty in a
    # valid row); find them with array ops, then let the float parser see "nan" there.
    c = b == 44
    quad = np.flatnonzero(c[:-3] & c[1:-2] & c[2:-1] & c[3:]) if len(b) > 3 else []
    empty_line = np.zeros(len(starts), bool)
    empty_line[np.searchsorted(ends, quad)] = True
    try:
        text = chunk.decode("utf-8")
    except UnicodeDecodeError as e:
        bad_line = line0 + chunk[:e.start].count(b"\n")
        raise TakeError("not UTF-8 text", path, f"line {bad_line}") from None
    lines_ok = ~blank
    if blank.any():
        text = "\n".join(t for t in text.split("\n") if t)  # rare: drop blank lines
        text += "\n"
    line_no = line0 + np.flatnonzero(lines_ok)
    empty_line = empty_line[lines_ok]
    text = text.replace(",,,,", ",nan,nan,nan,")
    n = int(lines_ok.sum())
    if n == 0:
        return None, line_no, blank
    tok = text.replace("\n", ",").split(",")[:8 * n]
    cols = [tok[i::8] for i in range(8)]
    del tok

    def ints(k, lo, hi, what):
        try:
            a = np.array(cols[k], dtype=np.int64)
        except (ValueError, OverflowError):
            r, t = _bad_token(cols[k], int)
            raise TakeError(f"{what} is {t!r}, expected an integer", path,
                            f"line {int(line_no[r])}") from None
        out = np.flatnonzero((a < lo) | (a > hi))
        if out.size:
            r = int(out[0])
            raise TakeError(f"{what} is {int(a[r])}, expected {lo}..{hi}", path,
                            f"line {int(line_no[r])}")
        return a

    frame = ints(0, 0, MAX_FRAME_INDEX, "frame")
    ts = ints(1, -MAX_ABS_TIMESTAMP, MAX_ABS_TIMESTAMP, "timestamp_us")
    body = ints(2, -(2 ** 63), 2 ** 63 - 1, "body")
    state = ints(7, 0, 2, "state").astype(np.int8)
    idx = js.index
    joint = np.array([idx.get(t, -1) for t in cols[3]], dtype=np.int16)
    badj = np.flatnonzero(joint < 0)
    if badj.size:
        r = int(badj[0])
        raise TakeError(f"joint {cols[3][r]!r} is not a {js.name} joint (expected one of: "
                        f"{', '.join(js.names)})", path, f"line {int(line_no[r])}")
    xyz = np.empty((n, 3), np.float64)
    for a in range(3):
        col = cols[4 + a]
        try:
            xyz[:, a] = np.array(col, dtype=np.float64)
        except ValueError:
            r, t = _bad_token(col, float)
            msg = ("x, y, z must be all empty or all numbers" if t == "" else
                   f"{'xyz'[a]} is {t!r}, expected a number or empty")
            raise TakeError(msg, path, f"line {int(line_no[r])}") from None
    nonfinite = ~np.isfinite(xyz).all(axis=1)
    mismatch = np.flatnonzero(nonfinite != empty_line)
    if mismatch.size:
        r = int(mismatch[0])
        raise TakeError(f"x, y, z are {cols[4][r]!r}, {cols[5][r]!r}, {cols[6][r]!r}; "
                        f"expected finite numbers, or all three empty", path,
                        f"line {int(line_no[r])}")
    far = np.flatnonzero(np.abs(np.where(nonfinite[:, None], 0, xyz)).max(axis=1) > 1000)
    if far.size:
        r = int(far[0])
        raise TakeError(f"position {xyz[r].tolist()} is more than 1 km away; expected "
                        f"metres", path, f"line {int(line_no[r])}")
    wrong = np.flatnonzero(empty_line & (state != 0))
    if wrong.size:
        r = int(wrong[0])
        raise TakeError(f"x, y, z are empty but state is {int(state[r])}; empty positions "
                        f"need state 0 (not tracked)", path, f"line {int(line_no[r])}")
    return (frame, ts, body, joint, xyz, state), line_no, blank


def read_skeleton_csv(path: str, js: JointSet) -> SkeletonStream:
    """Parse one camera's skeleton.csv into a SkeletonStream (actor picked)."""
    f = C.open_regular(path, "skeleton CSV", MAX_CSV_BYTES)
    parts, lines = [], []
    with f:
        try:
            size = os.fstat(f.fileno()).st_size
        except OSError:
            size = 0
        if size > MAX_CSV_BYTES:
            raise TakeError(f"skeleton CSV is {size} bytes, more than the {MAX_CSV_BYTES} "
                            f"we accept", path)
        header = f.readline(MAX_LINE + 1)
        if not header:
            raise TakeError(f"skeleton CSV is empty, expected the header "
                            f"{','.join(CSV_COLUMNS)}", path, "line 1")
        try:
            h = header.decode("utf-8-sig").strip("\r\n")
        except UnicodeDecodeError:
            raise TakeError("header is not UTF-8 text", path, "line 1") from None
        if [c.strip() for c in h.split(",")] != CSV_COLUMNS:
            raise TakeError(f"header is {h[:200]!r}, expected {','.join(CSV_COLUMNS)}",
                            path, "line 1")
        line = 2
        rows = 0
        trailing_blank_from = None
        for chunk in _chunks(f, path):
            res, line_no, blank = _parse_chunk(chunk, line, path, js)
            if trailing_blank_from is not None and (~blank).any():
                raise TakeError("blank line inside the data, expected one row per line",
                                path, f"line {trailing_blank_from}")
            if blank.any():
                # a blank line followed by data (within this chunk) is an error
                first_blank = int(np.argmax(blank))
                if (~blank[first_blank:]).any():
                    raise TakeError("blank line inside the data, expected one row per line",
                                    path, f"line {line + first_blank}")
                trailing_blank_from = line + first_blank
            line += len(blank)
            if res is not None:
                rows += len(res[0])
                if rows > MAX_CSV_ROWS:
                    raise TakeError(f"skeleton CSV has more than {MAX_CSV_ROWS} rows", path)
                parts.append(res)
                lines.append(line_no)
    if not parts:
        return _empty_stream(js)
    frame, ts, body, joint, xyz, state = (np.concatenate([p[k] for p in parts])
                                          if len(parts) > 1 else parts[0][k]
                                          for k in range(6))
    line_no = np.concatenate(lines)
    del parts
    return build_stream_from_rows(frame, ts, body, joint, xyz, state, line_no, js, path)


def _empty_stream(js: JointSet) -> SkeletonStream:
    J = len(js)
    return SkeletonStream(frames=np.zeros(0, np.int64), timestamps_us=np.zeros(0, np.int64),
                          body_ids=np.zeros(0, np.int64), positions=np.zeros((0, 0, J, 3)),
                          states=np.zeros((0, 0, J), np.int8),
                          present=np.zeros((0, 0), bool))


def build_stream_from_rows(frame, ts, body, joint, xyz, state, line_no, js, path):
    n = len(frame)
    df = np.diff(frame)
    dt = np.diff(ts)
    back = np.flatnonzero(df < 0)
    if back.size:
        r = int(back[0]) + 1
        raise TakeError(f"frame {int(frame[r])} after frame {int(frame[r - 1])}; frames must "
                        f"be non-decreasing", path, f"line {int(line_no[r])}")
    same = df == 0
    bad = np.flatnonzero(same & (dt != 0))
    if bad.size:
        r = int(bad[0]) + 1
        raise TakeError(f"frame {int(frame[r])} has timestamps {int(ts[r - 1])} and "
                        f"{int(ts[r])}; rows of one frame must share one timestamp", path,
                        f"line {int(line_no[r])}")
    bad = np.flatnonzero(~same & (dt <= 0))
    if bad.size:
        r = int(bad[0]) + 1
        raise TakeError(f"timestamp {int(ts[r])} of frame {int(frame[r])} is not after "
                        f"{int(ts[r - 1])} of frame {int(frame[r - 1])}; timestamps must "
                        f"increase with frame", path, f"line {int(line_no[r])}")
    fr = np.concatenate(([0], np.cumsum(~same))).astype(np.int64)
    F = int(fr[-1]) + 1
    body_ids, bi = np.unique(body, return_inverse=True)
    B, J = len(body_ids), len(js)
    if B > MAX_BODIES:
        raise TakeError(f"{B} different body ids, expected at most {MAX_BODIES}", path)
    if F * B * J > MAX_CELLS:
        raise TakeError(f"{F} frames x {B} bodies x {J} joints is more than we hold in "
                        f"memory ({MAX_CELLS}); split the take", path)
    lin = (fr * B + bi) * J + joint.astype(np.int64)
    order = np.argsort(lin, kind="stable")
    dup = np.flatnonzero(np.diff(lin[order]) == 0)
    if dup.size:
        r = int(order[dup[0] + 1])
        raise TakeError(f"joint {js.names[int(joint[r])]} of body {int(body[r])} appears "
                        f"twice in frame {int(frame[r])}", path, f"line {int(line_no[r])}")
    first = np.concatenate(([0], np.flatnonzero(~same) + 1))
    positions = np.full((F * B * J, 3), np.nan)
    states = np.zeros(F * B * J, np.int8)
    positions[lin] = xyz
    states[lin] = state
    present = np.zeros(F * B, bool)
    present[fr * B + bi] = True
    s = SkeletonStream(frames=frame[first].astype(np.int64),
                       timestamps_us=ts[first].astype(np.int64), body_ids=body_ids,
                       positions=positions.reshape(F, B, J, 3),
                       states=states.reshape(F, B, J), present=present.reshape(F, B))
    s.pick_actor()
    return s
