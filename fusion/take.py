"""The in-memory take: cameras, their skeleton streams, lazy image access, one timeline.

Readers (``fusion.readers``) build a :class:`Take`; every later stage reads it. Skeleton
streams are small arrays held in memory; depth and colour frames are *never* loaded up
front: ``Camera.read_depth(frame)`` / ``Camera.read_color(frame)`` decode one file on request.

Camera space is the Kinect SDK's (see docs/take-format.md): metres, +z into the scene,
+y up, +x to the sensor's left; ``u = cx + fx*x/z``, ``v = cy - fy*y/z``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .errors import TakeError
from .joints import JointSet
from .opencv import need_cv2

NOT_TRACKED, INFERRED, TRACKED = 0, 1, 2


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """Camera-space points (..., 3) -> pixel coordinates (..., 2); NaN where z <= 0."""
        xyz = np.asarray(xyz, dtype=np.float64)
        z = xyz[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(z > 1e-6, z, np.nan)
            u = self.cx + self.fx * xyz[..., 0] / z
            v = self.cy - self.fy * xyz[..., 1] / z
        return np.stack([u, v], axis=-1)

    def unproject(self, u, v, depth_m) -> np.ndarray:
        """Pixels and depth in metres -> camera-space points (..., 3)."""
        z = np.asarray(depth_m, dtype=np.float64)
        x = (np.asarray(u, dtype=np.float64) - self.cx) * z / self.fx
        y = -(np.asarray(v, dtype=np.float64) - self.cy) * z / self.fy
        return np.stack([x, y, z], axis=-1)

    def as_dict(self) -> dict:
        return dict(width=self.width, height=self.height, fx=self.fx, fy=self.fy,
                    cx=self.cx, cy=self.cy)


@dataclass
class SkeletonStream:
    """One camera's skeletons. F camera frames (rows), B bodies, J joints.

    positions: (F, B, J, 3) float64 camera space, NaN where not tracked or body absent
    states:    (F, B, J) int8, 0/1/2; 0 where the body is absent
    present:   (F, B) bool, the body has rows in that frame
    frames:    (F,) int64 camera frame index (names the depth/colour file), non-decreasing
    timestamps_us: (F,) int64 strictly increasing
    body_ids:  (B,) int64 tracker ids
    actor:     index into body_ids of the body treated as the actor (see ``pick_actor``)
    depth_uv:  optional (F, B, J, 2) the SDK's own depth-image coordinates (NTU depthX/Y)
    color_uv:  optional (F, B, J, 2) the SDK's own colour-image coordinates (NTU colorX/Y)
    """
    frames: np.ndarray
    timestamps_us: np.ndarray
    body_ids: np.ndarray
    positions: np.ndarray
    states: np.ndarray
    present: np.ndarray
    actor: int = 0
    depth_uv: Optional[np.ndarray] = None
    color_uv: Optional[np.ndarray] = None
    # (F,) body index per row (-1: the actor is not in that row), when the actor is followed
    # across body ids (see fusion.engine.actors); None: ``actor`` in every row
    actor_rows: Optional[np.ndarray] = None

    def __len__(self):
        return int(self.frames.shape[0])

    def pick_actor(self) -> int:
        """The actor is the body tracked in most frames (ties: the lower body id).

        A documented choice: callers may set ``actor`` to another body index instead.
        """
        if self.present.shape[1] == 0:
            return 0
        tracked = (self.states == TRACKED).any(axis=2) & self.present
        counts = tracked.sum(axis=0)
        self.actor = int(np.argmax(counts))
        return self.actor

    def actor_body(self) -> np.ndarray:
        """(F,) body index of the actor in each row, -1 where the actor is not there."""
        F = len(self)
        if self.present.shape[1] == 0:
            return np.full(F, -1, np.int64)
        if self.actor_rows is not None:
            b = np.asarray(self.actor_rows, np.int64)
        else:
            b = np.full(F, self.actor, np.int64)
        ok = b >= 0
        ok[ok] = self.present[np.flatnonzero(ok), b[ok]]
        return np.where(ok, b, -1)

    def actor_present(self) -> np.ndarray:
        return self.actor_body() >= 0

    def actor_positions(self) -> np.ndarray:
        """(F, J, 3) positions of the actor body (NaN where it is absent)."""
        if self.positions.shape[1] == 0:
            return np.full(self.positions.shape[:1] + self.positions.shape[2:], np.nan)
        if self.actor_rows is None:
            return self.positions[:, self.actor]
        b = self.actor_body()
        out = self.positions[np.arange(len(self)), np.maximum(b, 0)].copy()
        out[b < 0] = np.nan
        return out

    def actor_states(self) -> np.ndarray:
        if self.states.shape[1] == 0:
            return np.zeros(self.states.shape[:1] + self.states.shape[2:], np.int8)
        if self.actor_rows is None:
            return self.states[:, self.actor]
        b = self.actor_body()
        out = self.states[np.arange(len(self)), np.maximum(b, 0)].copy()
        out[b < 0] = 0
        return out


@dataclass(frozen=True)
class Clock:
    """How a camera's timestamps map onto the take's clock.

    take time (us) = timestamp + offset_s * 1e6 + drift * (timestamp - ref_us)

    ``offset_s`` is take-format ``time_offset_s`` (seconds added to the camera's
    timestamps); ``drift`` the fractional rate error of the camera's clock against the
    take's (1e-3: 1000 ppm, a camera stamping 30 fps that really ran at 30.03), zero unless
    estimated on a long take; ``ref_us`` the camera timestamp where ``offset_s`` holds
    (its first frame). ``source``: "recorded" (shared clock, nothing changed), "file"
    (take.json), "user" (set by the caller), "estimated" (from the skeletons).
    """
    offset_s: float = 0.0
    drift: float = 0.0
    ref_us: int = 0
    source: str = "recorded"

    @property
    def identity(self) -> bool:
        return self.offset_s == 0.0 and self.drift == 0.0

    def to_take_us(self, ts_us) -> np.ndarray:
        ts = np.asarray(ts_us, np.float64)
        return ts + self.offset_s * 1e6 + self.drift * (ts - float(self.ref_us))

    def as_dict(self) -> dict:
        return dict(time_offset_s=float(self.offset_s), drift_ppm=float(self.drift * 1e6),
                    source=self.source)


@dataclass
class Camera:
    name: str
    skeleton: SkeletonStream
    depth_intrinsics: Intrinsics
    color_intrinsics: Optional[Intrinsics] = None   # None: colour registered to depth
    depth_to_color: np.ndarray = field(default_factory=lambda: np.eye(4))
    extrinsics: Optional[np.ndarray] = None         # 4x4 camera-to-world, or None
    # Lazy frame access, set by the reader: frame index -> array. None: stream absent.
    depth_reader: Optional[Callable[[int], np.ndarray]] = None
    color_reader: Optional[Callable[[int], np.ndarray]] = None
    source: str = ""                                 # file or folder it came from
    # take.json ``time_offset_s`` (None: absent, the clocks are taken as shared)
    time_offset_s: Optional[float] = None
    # the mapping in use from this camera's timestamps to the take's clock (see Clock)
    clock: Clock = field(default_factory=Clock)

    def take_times_us(self) -> np.ndarray:
        """(F,) float64 take-clock time of each skeleton row."""
        return self.clock.to_take_us(self.skeleton.timestamps_us)

    @property
    def streams(self) -> list:
        out = ["skeleton"]
        if self.depth_reader is not None:
            out.append("depth")
        if self.color_reader is not None:
            out.append("color")
        return out

    @property
    def color_K(self) -> Intrinsics:
        return self.color_intrinsics or self.depth_intrinsics

    def read_depth(self, frame: int) -> np.ndarray:
        """(H, W) uint16 millimetres of camera frame ``frame``; raises TakeError if absent."""
        if self.depth_reader is None:
            raise TakeError("this camera has no depth stream", self.source or self.name)
        return self.depth_reader(int(frame))

    def read_color(self, frame: int) -> np.ndarray:
        """(H, W, 3) uint8 BGR image of camera frame ``frame``; raises TakeError if absent."""
        if self.color_reader is None:
            raise TakeError("this camera has no colour stream", self.source or self.name)
        return self.color_reader(int(frame))

    def read_gray(self, frame: int) -> np.ndarray:
        """(H, W) uint8 luminance of camera frame ``frame`` (the colour stream decoded
        straight to grey where the reader can, else converted)."""
        if self.color_reader is None:
            raise TakeError("this camera has no colour stream", self.source or self.name)
        if getattr(self.color_reader, "supports_gray", False):
            return self.color_reader(int(frame), gray=True)
        cv2 = need_cv2()
        img = self.color_reader(int(frame))
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img

    def depth_to_color_points(self, xyz: np.ndarray) -> np.ndarray:
        """Depth-camera-space points (..., 3) -> colour camera space."""
        T = self.depth_to_color
        return np.asarray(xyz) @ T[:3, :3].T + T[:3, 3]


@dataclass
class CameraTiming:
    frames: int            # skeleton rows the camera delivered
    dropped: int           # timeline frames in the camera's span with no frame within 1/2 period
    start_offset_us: int   # first timestamp minus the take's t0
    first_timestamp_us: int
    last_timestamp_us: int


@dataclass
class Timeline:
    """Output frame k is at ``t0_us + k * 1e6 / fps``. ``rows[c][k]`` is the row of camera
    c's skeleton stream nearest that time within half a period, or -1."""
    fps: float
    t0_us: int
    n_frames: int
    rows: np.ndarray                 # (C, T) int64
    timing: list                     # CameraTiming per camera

    @property
    def timestamps_us(self) -> np.ndarray:
        return self.t0_us + np.round(np.arange(self.n_frames) * 1e6 / self.fps).astype(np.int64)


# A take longer than this (one day at 30 fps) is refused rather than allocated.
MAX_TIMELINE_FRAMES = 30 * 60 * 60 * 24


def build_timeline(streams: list, fps: float, clocks: Optional[list] = None) -> Timeline:
    """Put every camera on one timeline by timestamp (nearest frame within half a period).

    ``clocks``: one :class:`Clock` per stream (None: the timestamps as recorded)."""
    if not fps > 0:
        raise TakeError(f"fps must be > 0, got {fps!r}")
    if clocks is None:
        clocks = [Clock()] * len(streams)
    times = [np.round(k.to_take_us(s.timestamps_us)).astype(np.int64) if not k.identity
             else s.timestamps_us for s, k in zip(streams, clocks)]
    nonempty = [t for s, t in zip(streams, times) if len(s)]
    if not nonempty:
        return Timeline(fps, 0, 0, np.zeros((len(streams), 0), np.int64),
                        [CameraTiming(0, 0, 0, 0, 0) for _ in streams])
    t0 = int(min(int(t[0]) for t in nonempty))
    t1 = int(max(int(t[-1]) for t in nonempty))
    period = 1e6 / fps
    n = int(np.floor((t1 - t0) / period + 0.5)) + 1
    if n > MAX_TIMELINE_FRAMES:
        raise TakeError(f"the timeline would be {n} frames long ({(t1 - t0) / 1e6:.0f} s at "
                        f"{fps} fps); timestamps are probably not in microseconds")
    grid = t0 + np.arange(n) * period
    rows = np.full((len(streams), n), -1, np.int64)
    timing = []
    for c, s in enumerate(streams):
        if not len(s):
            timing.append(CameraTiming(0, 0, 0, 0, 0))
            continue
        ts = times[c].astype(np.float64)
        j = np.searchsorted(ts, grid)
        lo = np.clip(j - 1, 0, len(ts) - 1)
        hi = np.clip(j, 0, len(ts) - 1)
        pick = np.where(np.abs(ts[lo] - grid) <= np.abs(ts[hi] - grid), lo, hi)
        ok = np.abs(ts[pick] - grid) <= period / 2
        rows[c] = np.where(ok, pick, -1)
        span = (grid >= ts[0] - period / 2) & (grid <= ts[-1] + period / 2)
        timing.append(CameraTiming(
            frames=len(s), dropped=int((span & ~ok).sum()),
            start_offset_us=int(times[c][0]) - t0,
            first_timestamp_us=int(s.timestamps_us[0]),
            last_timestamp_us=int(s.timestamps_us[-1])))
    return Timeline(fps, t0, n, rows, timing)


@dataclass
class Take:
    name: str
    joint_set: JointSet
    fps: float
    cameras: list                    # list[Camera]
    source: str = ""                 # take.json, folder or first file
    warnings: list = field(default_factory=list)
    _timeline: Optional[Timeline] = field(default=None, repr=False)

    @property
    def timeline(self) -> Timeline:
        if self._timeline is None:
            self._timeline = build_timeline([c.skeleton for c in self.cameras], self.fps,
                                            [c.clock for c in self.cameras])
        return self._timeline

    def set_clocks(self, clocks: list) -> None:
        """Use these :class:`Clock` s (one per camera); the timeline is rebuilt."""
        if len(clocks) != len(self.cameras):
            raise TakeError(f"{len(clocks)} clocks for {len(self.cameras)} cameras")
        for cam, k in zip(self.cameras, clocks):
            cam.clock = k
        self._timeline = None

    def reset_timeline(self) -> None:
        """Forget the timeline (after a change of a camera's clock or actor)."""
        self._timeline = None

    def camera(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise TakeError(f"no camera named {name!r} (cameras: "
                        f"{', '.join(c.name for c in self.cameras)})", self.source)

    @property
    def calibrated(self) -> bool:
        return all(c.extrinsics is not None for c in self.cameras)

    def aligned(self, c: int, interpolate: bool = True):
        """Camera c's actor on the timeline: positions (T, J, 3) NaN-filled, states (T, J),
        camera frame index (T,) with -1 where the camera has no frame.

        ``interpolate``: the joints at the output times, interpolated between the camera's
        two frames around each (see ``_interpolate_onto``); False: the nearest frame's
        joints as they are (what the images of ``frames`` show). The states and the frame
        index are the nearest frame's either way."""
        tl = self.timeline
        s = self.cameras[c].skeleton
        r = tl.rows[c]
        J = len(self.joint_set)
        pos = np.full((tl.n_frames, J, 3), np.nan)
        st = np.zeros((tl.n_frames, J), np.int8)
        fr = np.full(tl.n_frames, -1, np.int64)
        ok = r >= 0
        if ok.any() and s.positions.shape[1] > 0:
            present = s.actor_present()[r[ok]]
            p = s.actor_positions()[r[ok]]
            q = s.actor_states()[r[ok]]
            p[~present] = np.nan
            q[~present] = 0
            pos[ok] = p
            st[ok] = q
            if interpolate:
                # Every camera samples at its own phase of the output frames (free-running
                # clocks, or a corrected clock): the nearest frame is up to half a period
                # off, and for a turning actor that lag looks like a rotation of the sensor
                # to registration. The skeleton is interpolated onto the output times; the
                # frame index, which names the images, stays the nearest frame.
                pos, st = _interpolate_onto(pos, st, ok, self.cameras[c].take_times_us(), s,
                                            tl)
        fr[ok] = s.frames[r[ok]]
        return pos, st, fr


def _interpolate_onto(pos, st, ok, times_us, s: SkeletonStream, tl: Timeline):
    """Linear interpolation of the actor's joints between the two camera frames bracketing
    each output time; elsewhere the nearest frame's value in ``pos`` is kept. Returns
    (positions, states); the states are the nearest frame's, unchanged.

    A joint is interpolated only where both frames are no more than 1.5 periods apart (no
    dropped frame between them: across a gap the motion is unknown) and both have the actor
    and the joint (tracked or inferred). Across a change of tracking state it is still
    interpolated and keeps the nearest frame's state: the tracker's inferred joints are
    still its estimate at their own time, and a glitch is the fusion scores' business (D),
    not the timeline's. (Keeping the nearest frame at a state change, or giving the blend
    the lower state, measured no better: see docs/method.md, registration, "Time".)"""
    if len(times_us) < 2:
        return pos, st
    grid = tl.timestamps_us.astype(np.float64)
    period = 1e6 / tl.fps
    times_us = np.asarray(times_us, np.float64)
    i1 = np.clip(np.searchsorted(times_us, grid, side="right"), 1, len(times_us) - 1)
    i0 = i1 - 1
    gap = times_us[i1] - times_us[i0]
    present = s.actor_present()
    use = ok & (gap <= 1.5 * period) & present[i0] & present[i1] & \
        (grid >= times_us[i0]) & (grid <= times_us[i1])
    if not use.any():
        return pos, st
    k = np.flatnonzero(use)
    P = s.actor_positions()
    S = s.actor_states()
    w = ((grid[k] - times_us[i0[k]]) / gap[k])[:, None, None]
    lerp = (1.0 - w) * P[i0[k]] + w * P[i1[k]]
    good = np.isfinite(lerp).all(axis=-1) & (S[i0[k]] > 0) & (S[i1[k]] > 0)
    out = pos.copy()
    sub = out[k]
    sub[good] = lerp[good]
    out[k] = sub
    return out, st
