"""NTU RGB+D ``.skeleton`` files (Kinect v2, 25 joints): one file is one camera.

Layout (line by line): frame count; per frame a body count; per body an info line
``bodyID clippedEdges handLeftConfidence handLeftState handRightConfidence handRightState
isRestricted leanX leanY trackingState``, the joint count (25) and 25 joint lines
``x y z depthX depthY colorX colorY orientationW orientationX orientationY orientationZ
trackingState``.

Files named ``SsssCcccPpppRrrrAaaa`` that differ only in the camera code ``Cccc`` are the
same moment seen by different cameras and form one take; the camera is named ``C001`` etc.
NTU stores no timestamps: frame k is placed at k / 30 s (``fps`` overrides 30), so cameras
of one take are assumed to start together.
"""
from __future__ import annotations

import os
import re

import numpy as np

from ..errors import TakeError
from ..joints import KINECT_V2
from ..take import Camera, SkeletonStream, Take
from . import checks as C

# fullmatch: "$" would also match before a trailing newline in a file name
NTU_NAME = re.compile(r"S(\d{3})C(\d{3})P(\d{3})R(\d{3})A(\d{3})", re.ASCII)
INT64 = (-(2 ** 63), 2 ** 63 - 1)
MAX_INT_CHARS = 24           # a sign and 20 digits, with room for blanks
MAX_NTU_BYTES = 64 << 20     # the largest NTU files are a few MB
MAX_NTU_FRAMES = 100_000
MAX_BODIES_PER_FRAME = 8     # Kinect v2 tracks at most 6
MAX_BODIES = 64
J = 25


class _Lines:
    def __init__(self, lines, path):
        self.lines, self.path, self.i = lines, path, 0

    def next(self, what):
        if self.i >= len(self.lines):
            raise TakeError(f"file ends early, expected {what}", self.path,
                            f"line {self.i + 1}")
        s = self.lines[self.i]
        self.i += 1
        return s

    def integer(self, what, lo, hi):
        s = self.next(what).strip()
        try:
            if len(s) > MAX_INT_CHARS:    # int() of a long digit string is slow
                raise ValueError
            v = int(s)
        except ValueError:
            raise TakeError(f"{what} is {s[:40]!r}, expected an integer", self.path,
                            f"line {self.i}") from None
        if not lo <= v <= hi:
            raise TakeError(f"{what} is {v}, expected {lo}..{hi}", self.path, f"line {self.i}")
        return v


def _body_id(line: str, path, line_no: int) -> int:
    """The bodyID of a body info line (its other nine values only checked for numbers)."""
    info = line.split()
    if len(info) != 10:
        raise TakeError(f"body info line has {len(info)} values, expected 10 "
                        f"(bodyID clippedEdges ... trackingState)", path, f"line {line_no}")
    try:
        if len(info[0]) > MAX_INT_CHARS:
            raise ValueError
        bid = int(info[0])
        [float(v) for v in info[1:]]
    except ValueError:
        raise TakeError(f"body info line holds a non-number (bodyID "
                        f"{C.short_repr(info[0])})", path, f"line {line_no}") from None
    if not INT64[0] <= bid <= INT64[1]:
        # the ids are held as int64: a larger one would overflow there
        raise TakeError(f"bodyID {bid} does not fit in 64 bits", path, f"line {line_no}")
    return bid


def read_ntu_file(path: str, fps: float = 30.0) -> SkeletonStream:
    data = C.read_limited(path, MAX_NTU_BYTES, "NTU skeleton file")
    text = C.decode_utf8(data, path, "NTU skeleton file")
    lines = text.replace("\r\n", "\n").split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    L = _Lines(lines, path)
    n = L.integer("the frame count", 0, MAX_NTU_FRAMES)
    # Every frame needs at least its body-count line: a header claiming more frames than
    # the file has lines is refused before anything is allocated.
    if n > len(lines) - 1:
        raise TakeError(f"header claims {n} frames but the file has only {len(lines)} lines",
                        path, "line 1")
    rec_f, rec_id, blocks = [], [], []
    for f in range(n):
        nb = L.integer(f"the body count of frame {f}", 0, MAX_BODIES_PER_FRAME)
        seen = set()
        for b in range(nb):
            bid = _body_id(L.next(f"body {b} of frame {f}"), path, L.i)
            if bid in seen:
                raise TakeError(f"body {bid} appears twice in frame {f}", path, f"line {L.i}")
            seen.add(bid)
            L.integer("the joint count", J, J)
            start = L.i
            block = lines[start:start + J]
            if len(block) < J:
                raise TakeError(f"file ends inside frame {f}, expected {J} joint lines", path,
                                f"line {len(lines) + 1}")
            counts = [len(s.split()) for s in block]
            if counts != [12] * J:
                k = next(i for i, c in enumerate(counts) if c != 12)
                raise TakeError(f"joint line has {counts[k]} values, expected 12 (x y z depthX "
                                f"depthY colorX colorY orientationWXYZ trackingState)", path,
                                f"line {start + k + 1}")
            try:
                arr = np.array(" ".join(block).split(), dtype=np.float64).reshape(J, 12)
            except ValueError:
                raise TakeError(f"joint lines of frame {f} hold a non-number", path,
                                f"line {start + 1}") from None
            finite = np.isfinite(arr).all(axis=1)
            if not finite.all():
                k = int(np.argmin(finite))
                raise TakeError("joint line holds NaN or infinity, expected finite numbers",
                                path, f"line {start + k + 1}")
            st = arr[:, 11]
            ok = np.isin(st, (0, 1, 2))
            if not ok.all():
                k = int(np.argmin(ok))
                raise TakeError(f"trackingState is {st[k]:g}, expected 0, 1 or 2", path,
                                f"line {start + k + 1}")
            far = np.abs(arr[:, :3]).max(axis=1) > 100
            if far.any():
                k = int(np.argmax(far))
                raise TakeError("joint position beyond 100 m; expected metres", path,
                                f"line {start + k + 1}")
            L.i = start + J
            rec_f.append(f)
            rec_id.append(bid)
            blocks.append(arr)
    if L.i < len(lines):
        raise TakeError(f"unexpected data after the last of the {n} frames", path,
                        f"line {L.i + 1}")
    body_ids = np.unique(np.array(rec_id, np.int64))
    B = len(body_ids)
    if B > MAX_BODIES:
        raise TakeError(f"{B} different body ids, expected at most {MAX_BODIES}", path)
    positions = np.full((n, B, J, 3), np.nan)
    depth_uv = np.full((n, B, J, 2), np.nan)
    color_uv = np.full((n, B, J, 2), np.nan)
    states = np.zeros((n, B, J), np.int8)
    present = np.zeros((n, B), bool)
    if blocks:
        A = np.stack(blocks)                       # (R, 25, 12)
        fi = np.array(rec_f, np.int64)
        bi = np.searchsorted(body_ids, np.array(rec_id, np.int64))
        S = A[:, :, 11].astype(np.int8)
        P = A[:, :, 0:3].copy()
        P[S == 0] = np.nan                         # not tracked: no position, as in take v1
        positions[fi, bi] = P
        depth_uv[fi, bi] = A[:, :, 3:5]
        color_uv[fi, bi] = A[:, :, 5:7]
        states[fi, bi] = S
        present[fi, bi] = True
    s = SkeletonStream(frames=np.arange(n, dtype=np.int64),
                       timestamps_us=C.timestamps_from_fps(n, fps), body_ids=body_ids,
                       positions=positions, states=states, present=present,
                       depth_uv=depth_uv, color_uv=color_uv)
    s.pick_actor()
    return s


def load_ntu(paths, fps=None) -> Take:
    """One take from NTU files of the same setup/performer/replication/action."""
    fps = C.check_fps(30.0 if fps is None else fps, paths[0])
    if len(paths) > C.MAX_CAMERAS:
        raise TakeError(f"{len(paths)} files given, at most {C.MAX_CAMERAS} cameras per take",
                        paths[0])
    keys, names = [], []
    for p in paths:
        stem = os.path.splitext(os.path.basename(p))[0]
        m = NTU_NAME.fullmatch(stem)
        if m:
            keys.append((m.group(1), m.group(3), m.group(4), m.group(5)))
            names.append(f"C{m.group(2)}")
        elif len(paths) > 1:
            raise TakeError("file name is not SsssCcccPpppRrrrAaaa, so it cannot be matched "
                            "to the other cameras of a take; give it alone", p)
        else:
            keys.append(None)
            names.append(C.sanitize_name(stem, set()))
    if len(set(keys)) > 1:
        a, b = next((paths[0], p) for p, k in zip(paths, keys) if k != keys[0])
        raise TakeError(f"{os.path.basename(b)} is not the same take as "
                        f"{os.path.basename(a)}: NTU files of one take differ only in the "
                        f"camera code C (same S, P, R, A)", b)
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise TakeError(f"camera {dup} is given twice", paths[names.index(dup)])
    K = C.parse_intrinsics(KINECT_V2.default_depth)
    cameras = []
    for p, name in zip(paths, names):
        cameras.append(Camera(name=name, skeleton=read_ntu_file(p, fps), depth_intrinsics=K,
                              source=p))
    k = keys[0]
    take_name = (f"S{k[0]}P{k[1]}R{k[2]}A{k[3]}" if k else names[0])
    warnings = [f"NTU files have no timestamps: frame k is placed at k/{fps:g} s, so the "
                f"cameras are assumed to start together",
                "NTU skeleton files carry no depth or colour frames: occlusion (O), surface "
                "normals (F) and face gating are skipped"]
    return Take(name=take_name, joint_set=KINECT_V2, fps=fps, cameras=cameras,
                source=paths[0], warnings=warnings)
