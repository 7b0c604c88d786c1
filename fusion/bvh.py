"""BVH motion capture files: the project's own reader with forward kinematics.

``read_bvh(path) -> Bvh`` parses the hierarchy (any channel order, any rotation order,
End Sites, position channels on any joint) and the motion block, with bounded sizes and a
TakeError naming the line for anything malformed. ``Bvh.positions()`` runs forward
kinematics for every frame at once and returns world positions of all joints and End Sites
in metres: the unit is detected from the figure's height (``Bvh.unit``).

Conventions (those of the BVH format as written by MotionBuilder, CMU, Blender): a joint's
rotation channels compose in the listed order, ``R = R_1 @ R_2 @ R_3`` acting on column
vectors in the joint's frame; the root's position channels are added to its OFFSET; on
other joints position channels replace the OFFSET (exporters that give every joint six
channels write the offset there).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .errors import TakeError

MAX_BVH_BYTES = 300_000_000
MAX_JOINTS = 2000
MAX_FRAMES = 2_000_000
_AXES = {"X": 0, "Y": 1, "Z": 2}
# Length units tried when detecting the scale (metres per unit), with the name reported.
# "cmu_asf" is the CMU ASF/AMC unit (1/0.45 inch) that CMU-derived BVH files keep.
UNITS = (("m", 1.0), ("dm", 0.1), ("cmu_asf", 0.0254 / 0.45), ("inch", 0.0254),
         ("cm", 0.01), ("mm", 0.001))
TYPICAL_HEIGHT_M = 1.7


@dataclass
class Bvh:
    path: str
    names: list            # joints in file order, then "<parent>_End" for End Sites
    parents: list          # parent index (-1 root)
    offsets: np.ndarray    # (K, 3) file units
    channels: list         # per joint: list of channel names ("Xrotation", ...)
    is_end: list           # per point: True for End Sites
    frame_time: float
    motion: np.ndarray     # (N, C) channel values
    warnings: list = field(default_factory=list)
    _scale: "float | None" = None
    _unit: str = ""

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def n_joints(self) -> int:
        """Joints with channels (ROOT and JOINT entries), End Sites not counted."""
        return sum(1 for e in self.is_end if not e)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise TakeError(f"no joint {name!r} in the BVH hierarchy", self.path) from None

    def positions(self, frames=None, scale: "float | None" = None) -> np.ndarray:
        """(N, K, 3) positions in metres (scale: metres per file unit; default detected)."""
        if scale is None:
            scale = self.scale
        pos, _ = self.fk(frames)
        return pos * scale

    def fk(self, frames=None):
        """Forward kinematics in file units: positions (N, K, 3), rotations (N, K, 3, 3)."""
        M = self.motion if frames is None else self.motion[frames]
        N = M.shape[0]
        K = len(self.names)
        pos = np.zeros((N, K, 3))
        rot = np.zeros((N, K, 3, 3))
        col = 0
        for k in range(K):
            ch = self.channels[k]
            local_t = np.broadcast_to(self.offsets[k], (N, 3)).copy()
            R = np.broadcast_to(np.eye(3), (N, 3, 3)).copy()
            for c in ch:
                v = M[:, col]
                col += 1
                ax = _AXES[c[0]]
                if c.endswith("position"):
                    if self.parents[k] < 0:
                        local_t[:, ax] += v
                    else:
                        local_t[:, ax] = v
                else:
                    R = R @ _axis_rot(ax, np.radians(v))
            p = self.parents[k]
            if p < 0:
                pos[:, k] = local_t
                rot[:, k] = R
            else:
                pos[:, k] = pos[:, p] + np.einsum("nij,nj->ni", rot[:, p], local_t)
                rot[:, k] = rot[:, p] @ R
        return pos, rot

    @property
    def scale(self) -> float:
        if self._scale is None:
            self._detect_unit()
        return self._scale

    @property
    def unit(self) -> str:
        if self._scale is None:
            self._detect_unit()
        return self._unit

    def figure_height_units(self) -> float:
        """The figure's height in file units: the largest extent of its bounding box, median
        over up to 20 frames spread over the clip (standing, the largest extent is the
        height; in a T-pose the arm span, about the same)."""
        idx = np.unique(np.linspace(0, self.n_frames - 1, min(20, self.n_frames)).astype(int))
        pos, _ = self.fk(idx)
        ext = (pos.max(1) - pos.min(1)).max(1)
        return float(np.median(ext))

    def _detect_unit(self):
        h = self.figure_height_units()
        if not h > 0:
            raise TakeError("the figure has zero size (all offsets zero?)", self.path)
        best = None
        for name, s in UNITS:
            hm = h * s
            if 1.2 <= hm <= 2.3:
                d = abs(np.log(hm / TYPICAL_HEIGHT_M))
                if best is None or d < best[0]:
                    best = (d, name, s)
        if best is None:
            s = TYPICAL_HEIGHT_M / h
            self.warnings.append(f"{os.path.basename(self.path)}: figure height {h:.4g} file "
                                 f"units fits no known unit; scaled to {TYPICAL_HEIGHT_M} m")
            self._scale, self._unit = s, "scaled"
        else:
            self._scale, self._unit = best[2], best[1]


def _axis_rot(ax: int, a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][ax]
    R[..., ax, ax] = 1
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


class _Tokens:
    def __init__(self, lines, path):
        self.lines = lines
        self.path = path
        self.li = 0
        self.buf = []

    def _fill(self):
        while not self.buf and self.li < len(self.lines):
            self.buf = self.lines[self.li].split()
            self.li += 1
            self.buf.reverse()

    def next(self, what="a token"):
        self._fill()
        if not self.buf:
            raise TakeError(f"unexpected end of file, expected {what}", self.path,
                            f"line {self.li}")
        return self.buf.pop()

    def peek(self):
        self._fill()
        return self.buf[-1] if self.buf else None

    def where(self):
        return f"line {self.li}"

    def expect(self, word):
        t = self.next(repr(word))
        if t != word:
            raise TakeError(f"found {t!r}, expected {word!r}", self.path, self.where())

    def number(self, what):
        t = self.next(what)
        try:
            v = float(t)
        except ValueError:
            raise TakeError(f"found {t!r}, expected {what} (a number)", self.path,
                            self.where()) from None
        if not np.isfinite(v):
            raise TakeError(f"{what} is not finite", self.path, self.where())
        return v


def read_bvh(path) -> Bvh:
    """Parse a BVH file (see the module docstring)."""
    path = os.fspath(path)
    try:
        size = os.path.getsize(path)
    except OSError as e:
        raise TakeError(f"cannot read BVH file: {e.strerror}", path) from None
    if size > MAX_BVH_BYTES:
        raise TakeError(f"BVH file is {size} bytes, more than {MAX_BVH_BYTES}", path)
    try:
        with open(path, "rb") as f:
            raw = f.read()
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        try:
            text = raw.decode("latin-1")
        except Exception:   # pragma: no cover - latin-1 decodes any bytes
            raise TakeError("not a text file", path) from None
    except OSError as e:
        raise TakeError(f"cannot read BVH file: {e.strerror}", path) from None
    head, sep, motion_text = text.partition("MOTION")
    if not sep:
        raise TakeError("no MOTION section (is this a BVH file?)", path)
    hlines = head.splitlines()
    tk = _Tokens(hlines, path)
    if tk.next("HIERARCHY") != "HIERARCHY":
        raise TakeError("the file must start with HIERARCHY", path, "line 1")
    names, parents, offsets, channels, is_end = [], [], [], [], []
    t = tk.next("ROOT")
    if t != "ROOT":
        raise TakeError(f"found {t!r}, expected ROOT", path, tk.where())
    stack = []

    def parse_joint(parent, kind):
        if len(names) >= MAX_JOINTS:
            raise TakeError(f"more than {MAX_JOINTS} joints", path, tk.where())
        if kind == "End":
            tk.expect("Site")
            name = (names[parent] if parent >= 0 else "root") + "_End"
        else:
            name = tk.next("a joint name")
        me = len(names)
        names.append(name)
        parents.append(parent)
        is_end.append(kind == "End")
        channels.append([])
        offsets.append((0.0, 0.0, 0.0))
        tk.expect("{")
        got_offset = False
        while True:
            w = tk.next("OFFSET, CHANNELS, JOINT, End or }")
            if w == "OFFSET":
                offsets[me] = tuple(tk.number("an OFFSET value") for _ in range(3))
                got_offset = True
            elif w == "CHANNELS" and kind != "End":
                n = tk.next("the channel count")
                if not n.isdigit() or not 0 <= int(n) <= 6:
                    raise TakeError(f"channel count {n!r}, expected 0-6", path, tk.where())
                for _ in range(int(n)):
                    c = tk.next("a channel name")
                    if c not in ("Xposition", "Yposition", "Zposition", "Xrotation",
                                 "Yrotation", "Zrotation"):
                        raise TakeError(f"unknown channel {c!r} (expected X/Y/Z position "
                                        f"or rotation)", path, tk.where())
                    channels[me].append(c)
                if len(set(channels[me])) != len(channels[me]):
                    raise TakeError(f"joint {name!r} lists a channel twice", path, tk.where())
            elif w == "JOINT" and kind != "End":
                if len(stack) > 200:
                    raise TakeError("hierarchy nested deeper than 200", path, tk.where())
                stack.append(me)
                parse_joint(me, "JOINT")
                stack.pop()
            elif w == "End" and kind != "End":
                parse_joint(me, "End")
            elif w == "}":
                break
            else:
                raise TakeError(f"unexpected {w!r} in joint {name!r}", path, tk.where())
        if not got_offset:
            raise TakeError(f"joint {name!r} has no OFFSET", path, tk.where())

    parse_joint(-1, "ROOT")
    if tk.peek() is not None:
        raise TakeError(f"unexpected {tk.peek()!r} after the hierarchy (one ROOT is read)",
                        path, tk.where())
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise TakeError(f"joint names used twice: {', '.join(dup[:5])}", path)
    n_ch = sum(len(c) for c in channels)
    dt, motion, warnings = _read_motion(motion_text, len(hlines), n_ch, path)
    return Bvh(path, names, parents, np.array(offsets, np.float64), channels, is_end, dt,
               motion, warnings)


def _read_motion(motion_text: str, base: int, n_ch: int, path):
    """(frame time, motion (N, n_ch), warnings) of the text after "MOTION"; ``base`` the
    line number of "MOTION" in the file (for the messages)."""
    mlines = motion_text.splitlines()
    # "MOTION" / "Frames: N" / "Frame Time: dt", then one line per frame
    li = 0

    def next_line():
        nonlocal li
        while li < len(mlines) and not mlines[li].strip():
            li += 1
        if li >= len(mlines):
            raise TakeError("the MOTION section ends early", path, f"line {base + li}")
        s = mlines[li].strip()
        li += 1
        return s

    if mlines and mlines[0].strip():
        raise TakeError("unexpected text after MOTION", path, f"line {base}")
    li = 1
    s = next_line()
    k, _, v = s.partition(":")
    if k.strip() != "Frames" or not v.strip().isdigit():
        raise TakeError(f"found {s[:40]!r}, expected 'Frames: N'", path, f"line {base + li}")
    n_frames = int(v)
    if not 1 <= n_frames <= MAX_FRAMES:
        raise TakeError(f"{n_frames} frames, expected 1-{MAX_FRAMES}", path,
                        f"line {base + li}")
    s = next_line()
    k, _, v = s.partition(":")
    try:
        dt = float(v)
    except ValueError:
        dt = float("nan")
    if k.strip() != "Frame Time" or not (1e-5 <= dt <= 10):
        raise TakeError(f"found {s[:40]!r}, expected 'Frame Time: seconds' (1e-5 to 10)",
                        path, f"line {base + li}")
    # One line per frame, parsed line by line into a preallocated array: memory stays a
    # small multiple of the file size whatever the header claims.
    rows = [k for k in range(li, len(mlines)) if mlines[k].strip()]
    warnings = []
    if len(rows) < n_frames:
        raise TakeError(f"{len(rows)} frames of motion, the header says {n_frames}", path)
    if len(rows) > n_frames:
        # some exporters write one frame more than they declare: keep the declared ones
        warnings.append(f"{os.path.basename(path)}: {len(rows)} frames of motion, the "
                        f"header says {n_frames}; the extra frames are ignored")
    vals = np.empty((n_frames, n_ch))
    for n, k in enumerate(rows[:n_frames]):
        parts = mlines[k].split()
        if len(parts) != n_ch:
            raise TakeError(f"frame {n} has {len(parts)} values, expected {n_ch} (one per "
                            f"channel)", path, f"line {base + k + 1}")
        try:
            vals[n] = [float(x) for x in parts]
        except ValueError:
            raise TakeError("motion values must be numbers", path,
                            f"line {base + k + 1}") from None
    if not np.isfinite(vals).all():
        raise TakeError("motion values must be finite", path)
    return dt, vals.reshape(n_frames, n_ch), warnings
