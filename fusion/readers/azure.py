"""Azure Kinect body-tracking JSON, as written by Microsoft's ``offline_processor`` sample.

One file per device, top level ``frames``: each ``{"timestamp_usec", "frame_id"?,
"bodies": [{"body_id", "joint_positions": [[x, y, z] mm] * 32, "joint_confidences"?:
[0..3] * 32}]}``. Several files (one per device) form one take; the camera is named after
the file stem. The SDK's axes (x right, y down, z forward, millimetres) are converted to the
Kinect camera space used everywhere else (x left, y up, z forward, metres):
x' = -x / 1000, y' = -y / 1000, z' = z / 1000. Confidence NONE/LOW/MEDIUM/HIGH -> state
0/1/2/2; without confidences every joint is TRACKED (2).
"""
from __future__ import annotations

import math
import os

import numpy as np

from ..errors import TakeError
from ..joints import AZURE_KINECT
from ..take import Camera, SkeletonStream, Take
from . import checks as C

MAX_JSON_BYTES = 1 << 30      # 1 GiB per device file (about 8 hours of one body)
MAX_FRAMES = 3_000_000
MAX_BODIES_PER_FRAME = 16
MAX_BODIES = 64
MAX_CELLS = 12_000_000
C_MAX_TS = 10 ** 17           # microseconds (about 3000 years)
CONF_TO_STATE = np.array([0, 1, 2, 2], np.int8)
# SDK (x right, y down, mm) -> Kinect camera space (x left, y up, m)
AXES = np.array([-1e-3, -1e-3, 1e-3])


def _int(v, what, path, where, lo=None, hi=None):
    if isinstance(v, bool) or not isinstance(v, int):
        if isinstance(v, float) and math.isfinite(v) and v == int(v):
            v = int(v)
        else:
            raise TakeError(f"{what} is {v!r}, expected an integer", path, where)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise TakeError(f"{what} is {v}, expected {lo}..{hi}", path, where)
    return v


def _intrinsics(doc, path):
    """camera_calibration.depth_camera: our keys (width, height, fx, fy, cx, cy), or the
    k4a names (resolution_width, resolution_height, intrinsics[.parameters].fx ...)."""
    cal = doc.get("camera_calibration")
    if cal is None:
        return C.parse_intrinsics(AZURE_KINECT.default_depth), False
    where = "camera_calibration.depth_camera"
    dc = cal.get("depth_camera") if isinstance(cal, dict) else None
    if not isinstance(dc, dict):
        raise TakeError("camera_calibration has no depth_camera object", path, where)
    p = dc.get("intrinsics", dc)
    if isinstance(p, dict) and isinstance(p.get("parameters"), dict):
        p = p["parameters"]
    if not isinstance(p, dict):
        raise TakeError("depth_camera intrinsics must be an object", path, where)
    d = {"width": dc.get("width", dc.get("resolution_width")),
         "height": dc.get("height", dc.get("resolution_height"))}
    for k in ("fx", "fy", "cx", "cy"):
        d[k] = p.get(k)
    return C.parse_intrinsics(d, path, where), True


def read_azure_doc(doc, path, fps) -> tuple:
    """(SkeletonStream, Intrinsics, calibrated?) of one device file's parsed JSON."""
    if not isinstance(doc, dict) or "frames" not in doc:
        raise TakeError("expected an Azure Kinect body tracking JSON object with 'frames' "
                        "(as written by offline_processor)", path)
    frames = doc["frames"]
    if not isinstance(frames, list):
        raise TakeError(f"'frames' is a {type(frames).__name__}, expected a list", path)
    if len(frames) > MAX_FRAMES:
        raise TakeError(f"{len(frames)} frames, more than the {MAX_FRAMES} we accept", path)
    K, calibrated = _intrinsics(doc, path)
    J = len(AZURE_KINECT)
    F = len(frames)
    frame_idx = np.zeros(F, np.int64)
    ts = np.zeros(F, np.int64)
    rec_f, rec_id, rec_pos, rec_state = [], [], [], []
    for i, fr in enumerate(frames):
        where = f"frames[{i}]"
        if not isinstance(fr, dict):
            raise TakeError(f"frame is a {type(fr).__name__}, expected an object", path,
                            where)
        if "timestamp_usec" not in fr:
            raise TakeError("frame has no timestamp_usec", path, where)
        ts[i] = _int(fr["timestamp_usec"], "timestamp_usec", path, where, 0,
                     C_MAX_TS)
        frame_idx[i] = _int(fr.get("frame_id", i), "frame_id", path, where, 0,
                            1_000_000_000)
        bodies = fr.get("bodies", [])
        if not isinstance(bodies, list) or len(bodies) > MAX_BODIES_PER_FRAME:
            raise TakeError(f"bodies must be a list of at most {MAX_BODIES_PER_FRAME} "
                            f"bodies", path, where)
        seen = set()
        for k, b in enumerate(bodies):
            bw = f"{where}.bodies[{k}]"
            bid, P, S = _body(b, J, path, bw, seen)
            rec_f.append(i)
            rec_id.append(bid)
            rec_pos.append(P)
            rec_state.append(S)
    bad = np.flatnonzero(np.diff(ts) <= 0)
    if bad.size:
        r = int(bad[0]) + 1
        raise TakeError(f"timestamp_usec {int(ts[r])} is not after {int(ts[r - 1])}; "
                        f"expected strictly increasing timestamps", path, f"frames[{r}]")
    bad = np.flatnonzero(np.diff(frame_idx) <= 0)
    if bad.size:
        r = int(bad[0]) + 1
        raise TakeError(f"frame_id {int(frame_idx[r])} is not after {int(frame_idx[r - 1])}",
                        path, f"frames[{r}]")
    body_ids = np.unique(np.array(rec_id, np.int64))
    B = len(body_ids)
    if B > MAX_BODIES:
        raise TakeError(f"{B} different body ids, expected at most {MAX_BODIES}", path)
    if F * B * J > MAX_CELLS:
        raise TakeError(f"{F} frames x {B} bodies is more than we hold in memory", path)
    positions = np.full((F, B, J, 3), np.nan)
    states = np.zeros((F, B, J), np.int8)
    present = np.zeros((F, B), bool)
    if rec_f:
        fi = np.array(rec_f, np.int64)
        bi = np.searchsorted(body_ids, np.array(rec_id, np.int64))
        P = np.stack(rec_pos) * AXES
        S = np.stack(rec_state)
        P[S == 0] = np.nan   # confidence NONE: the SDK's position is a guess, not a reading
        positions[fi, bi] = P
        states[fi, bi] = S
        present[fi, bi] = True
    s = SkeletonStream(frames=frame_idx, timestamps_us=ts, body_ids=body_ids,
                       positions=positions, states=states, present=present)
    s.pick_actor()
    return s, K, calibrated


def _body(b, J, path, bw, seen: set) -> tuple:
    """(body_id, positions (J, 3) mm, states (J,)) of one body object of a frame; ``seen``
    the frame's body ids so far (updated)."""
    if not isinstance(b, dict) or "joint_positions" not in b or "body_id" not in b:
        raise TakeError("body must be an object with body_id and joint_positions",
                        path, bw)
    bid = _int(b["body_id"], "body_id", path, bw, -(2 ** 63), 2 ** 63 - 1)
    if bid in seen:
        raise TakeError(f"body_id {bid} appears twice in one frame", path, bw)
    seen.add(bid)
    jp = b["joint_positions"]
    if not isinstance(jp, list) or len(jp) != J:
        raise TakeError(f"joint_positions has "
                        f"{len(jp) if isinstance(jp, list) else type(jp).__name__} "
                        f"entries, expected {J} (azure_kinect joints)", path, bw)
    try:
        P = np.array(jp, dtype=np.float64)
    except (ValueError, TypeError, OverflowError):
        P = None
    if P is None or P.shape != (J, 3) or not np.isfinite(P).all():
        raise TakeError(f"joint_positions must be {J} [x, y, z] finite numbers in mm",
                        path, bw)
    if np.abs(P).max() > 1e6:
        raise TakeError("joint position beyond 1 km; expected millimetres", path, bw)
    if any(isinstance(v, bool) for row in jp for v in row):
        raise TakeError("joint_positions hold booleans, expected numbers", path, bw)
    conf = b.get("joint_confidences")
    if conf is None:
        S = np.full(J, 2, np.int8)
    else:
        if not isinstance(conf, list) or len(conf) != J or not all(
                type(c) is int and 0 <= c <= 3 for c in conf):
            raise TakeError(f"joint_confidences must be {J} integers 0..3 "
                            f"(NONE, LOW, MEDIUM, HIGH)", path, bw)
        S = CONF_TO_STATE[np.array(conf, np.int64)]
    return bid, P, S


def load_azure(paths, docs, fps=None) -> Take:
    """One take from one JSON document per device; ``docs`` yields the parsed documents
    in the order of ``paths`` (load_take parses each file only when it is needed)."""
    fps = C.check_fps(30.0 if fps is None else fps, paths[0])
    if len(paths) > C.MAX_CAMERAS:
        raise TakeError(f"{len(paths)} files given, at most {C.MAX_CAMERAS} cameras per take",
                        paths[0])
    cameras, names, warnings = [], set(), []
    real = set()
    for p in paths:
        rp = os.path.realpath(p)
        if rp in real:
            raise TakeError("the same file is given twice", p)
        real.add(rp)
    docs = iter(docs)
    for p in paths:
        doc = next(docs)
        stream, K, calibrated = read_azure_doc(doc, p, fps)
        del doc   # converted: let the parsed JSON go before the next device is read
        name = C.sanitize_name(os.path.splitext(os.path.basename(p))[0], names)
        names.add(name)
        if not calibrated:
            warnings.append(f"camera {name}: no camera_calibration in {os.path.basename(p)}; "
                            f"default Azure Kinect depth intrinsics used")
        warnings.append(f"camera {name}: no depth or colour stream (body tracking JSON "
                        f"only); occlusion (O), surface normals (F) and face gating are "
                        f"skipped")
        cameras.append(Camera(name=name, skeleton=stream, depth_intrinsics=K, source=p))
    name = os.path.splitext(os.path.basename(paths[0]))[0] if len(paths) == 1 else \
        os.path.basename(os.path.dirname(os.path.abspath(paths[0]))) or "azure"
    return Take(name=name, joint_set=AZURE_KINECT, fps=fps, cameras=cameras,
                source=paths[0], warnings=warnings)
