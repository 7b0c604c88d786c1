"""The one streaming pass over a take's frames: per-joint evidence, nothing else kept.

For each output frame and each camera, the depth and colour images of that camera frame are
decoded once, reduced to small per-joint arrays and dropped:

- ``surface_z`` (C, T, J): robust depth at each joint's projection (occlusion term O);
- ``moments`` (C, T, J, 10): the depth points near each joint (normals, see normals.py);
- ``faces`` (C, T, K, 4): face candidates near the projected head (faces.py).

Memory is therefore O(C * T * J) small numbers (about 70 bytes per camera, frame and joint:
a 4-camera, 10-minute, 20-joint take holds ~100 MB), independent of the image size, and
``refuse`` never decodes again.
"""
from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..errors import TakeError, Cancelled
from ..opencv import need_cv2
from ..params import DEFAULTS
from . import faces as _faces
from . import normals as _normals

BLOCK = 8   # frames of one camera per task (see collect)


@dataclass
class Evidence:
    sensor_names: list
    joint_set: object
    fps: float
    timestamps_us: np.ndarray        # (T,)
    positions: np.ndarray            # (C, T, J, 3) float64 camera space, NaN: none
    states: np.ndarray               # (C, T, J) int8
    frames: np.ndarray               # (C, T) int64 camera frame, -1: none
    has_depth: np.ndarray            # (C,) bool
    has_color: np.ndarray            # (C,) bool
    depth_done: np.ndarray           # (C, T) bool: a depth frame was decoded
    color_done: np.ndarray           # (C, T) bool: a colour frame was searched for faces
    surface_z: np.ndarray            # (C, T, J) float32
    moments: np.ndarray              # (C, T, J, 10) float32
    faces: np.ndarray                # (C, T, K, 4) float32
    extrinsics: Optional[np.ndarray]  # (C, 4, 4) when every used camera has them
    # image-dependent parameters the evidence was gathered with
    normal_radius_m: float = DEFAULTS["normal_radius_m"]
    occlusion_window_px: int = DEFAULTS["occlusion_window_px"]
    face_region_scale: float = DEFAULTS["face_region_scale"]
    face_min_neighbors: int = DEFAULTS["face_min_neighbors"]
    faces_searched: bool = True      # False: collect(faces=False) skipped the face search
    timing_s: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    # (C, T) int64 the timestamp of the camera frame in each output slot, -1: none (the
    # robust method interpolates each sensor to the output frame's exact time)
    sample_us: Optional[np.ndarray] = None
    # what fusion.engine.sync found before the pass (clocks, duplicates, actors); None: not run
    sync: Optional[dict] = None

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, k).nbytes for k in (
            "positions", "states", "frames", "surface_z", "moments", "faces",
            "depth_done", "color_done"))


def used_cameras(take, params) -> list:
    """Indices of the take's cameras named in params.sensors (all when empty)."""
    if not take.cameras:
        raise TakeError("the take has no cameras", take.source)
    if not params.sensors:
        return list(range(len(take.cameras)))
    names = [c.name for c in take.cameras]
    out = []
    for s in params.sensors:
        if s not in names:
            raise TakeError(f"unknown sensor {s!r} (sensors: {', '.join(names)})", take.source)
        if names.index(s) not in out:
            out.append(names.index(s))
    return out


def _aligned(take, cams_idx):
    """The used cameras' skeletons on the take's timeline: (pos, states, frames, raw,
    sample_us). pos: the joints at the output times (interpolated between camera frames, see
    Take.aligned), what registration and fusion use; raw: the nearest frame's joints, where
    that frame's depth and colour images are sampled (the images show the actor at the
    frame's own time); sample_us: the time each slot's joints stand for. They are already at
    the output time, so the robust method's own sub-frame resampling finds nothing left to
    move (interpolating the interpolated joints again would shift them twice)."""
    tl = take.timeline
    C, T, J = len(cams_idx), tl.n_frames, len(take.joint_set)
    pos = np.full((C, T, J, 3), np.nan)
    st = np.zeros((C, T, J), np.int8)
    fr = np.full((C, T), -1, np.int64)
    raw = np.full((C, T, J, 3), np.nan)
    sample = np.full((C, T), -1, np.int64)
    for k, i in enumerate(cams_idx):
        pos[k], st[k], fr[k] = take.aligned(i)
        raw[k] = take.aligned(i, interpolate=False)[0]
        r = tl.rows[i]
        sample[k, r >= 0] = tl.timestamps_us[r >= 0]
    pos[~np.isfinite(pos).all(axis=-1)] = np.nan
    raw[~np.isfinite(raw).all(axis=-1)] = np.nan
    return pos, st, fr, raw, sample


def depth_frame(cam, f: int, joints, radius: float, window: int, tm):
    """(surface (J,), moments (J, 10)) of camera frame ``f``'s depth image sampled at
    ``joints`` (J, 3), the frame's own joints; the decode time is added to ``tm[0]``."""
    t0 = time.perf_counter()
    depth = cam.read_depth(f)
    tm[0] += time.perf_counter() - t0
    if depth.ndim != 2:
        raise TakeError(f"depth frame {f} is not a single-channel image",
                        cam.source or cam.name, f"frame {f}")
    return _normals.depth_samples(depth, cam.depth_intrinsics, joints, radius, window)


def face_frame(cam, f: int, head, scale: float, neighbours: int, local, tm):
    """Face candidates (K, 4) around the projected ``head`` (3,) in camera frame ``f``'s
    colour image, or None where the head is not in it (nothing searched); ``local`` holds
    the thread's cascades; the colour decode and search times are added to ``tm[1]``,
    ``tm[2]``."""
    if not np.isfinite(head).all():
        return None
    uv, hp = _faces.head_in_color(cam, head)
    if not (np.isfinite(uv).all() and np.isfinite(hp)):
        return None
    det = getattr(local, "det", None)
    if det is None:
        det = local.det = _faces.FaceDetector()
    t0 = time.perf_counter()
    img = cam.read_gray(f)      # the cascades only look at luminance
    t1 = time.perf_counter()
    out = det.detect(img, uv, hp, scale, neighbours)
    tm[2] += time.perf_counter() - t1
    tm[1] += t1 - t0
    return out


class _ImagePass:
    """The per-frame image work of ``collect`` and the take-long arrays it fills: each
    block of frames of one camera writes only that camera's slices, from a worker thread."""

    def __init__(self, cams, fr, raw, params, search, js):
        C, T, J = raw.shape[:3]
        self.cams, self.fr, self.raw, self.search = cams, fr, raw, search
        self.has_depth = np.array([c.depth_reader is not None for c in cams])
        self.surface = np.full((C, T, J), np.nan, np.float32)
        self.mom = np.zeros((C, T, J, _normals.MOMENTS), np.float32)
        self.fc = np.full((C, T, _faces.MAX_CANDIDATES, 4), np.nan, np.float32)
        self.ddone = np.zeros((C, T), bool)
        self.cdone = np.zeros((C, T), bool)
        self.head = js.named("head")
        self.radius = float(params.normal_radius_m)
        self.window = int(params.occlusion_window_px)
        self.scale = float(params.face_region_scale)
        self.neighbours = int(params.face_min_neighbors)
        self.timing = np.zeros((C, 3))             # depth decode, colour decode, faces
        self.local = threading.local()              # one set of cascades per thread
        self.lock = threading.Lock()
        self.todo = None                            # (C, T) bool: the slots to do; None all

    def work(self, c, t, last, tm):
        """One camera frame; ``last`` is the camera's last decoded depth (frame, samples):
        a camera frame used twice on the timeline is decoded once; ``tm`` (3,) the block's
        own timing (two blocks of one camera may run at once). A slot ``todo`` does not
        want (served by the early pass, see collect) is skipped."""
        cam = self.cams[c]
        f = int(self.fr[c, t])
        if f < 0 or (self.todo is not None and not self.todo[c, t]):
            return last
        if self.has_depth[c]:
            if last[0] == f:
                self.surface[c, t], self.mom[c, t] = last[1], last[2]
            else:
                self.surface[c, t], self.mom[c, t] = depth_frame(
                    cam, f, self.raw[c, t], self.radius, self.window, tm)
                last = (f, self.surface[c, t].copy(), self.mom[c, t].copy())
            self.ddone[c, t] = True
        if self.search[c]:
            got = face_frame(cam, f, self.raw[c, t, self.head], self.scale, self.neighbours,
                             self.local, tm)
            if got is not None:
                self.fc[c, t] = got
                self.cdone[c, t] = True
        return last

    def run_block(self, c, a, b, cancel=None):
        last = (-1, None, None)
        tm = np.zeros(3)
        try:
            for t in range(a, b):
                if cancel is not None and cancel():
                    raise Cancelled()
                last = self.work(c, t, last, tm)
        finally:
            with self.lock:
                self.timing[c] += tm


def collect(take, params, progress=None, cancel=None, faces=True, workers=None,
            early=None) -> Evidence:
    """Decode every needed depth and colour frame once. ``workers``: threads of the pool
    that runs the blocks of BLOCK frames of one camera (default: the CPU count, at most the
    cameras); 1 runs the blocks one after another on the calling thread. ``early``: a
    prefetch.EarlyPass started on this take before its clocks were set; its per-frame
    results are gathered into the slots, and only the slots it did not serve are done here."""
    cams_idx = used_cameras(take, params)
    cams = [take.cameras[i] for i in cams_idx]
    js = take.joint_set
    tl = take.timeline
    C, T = len(cams), tl.n_frames
    pos, st, fr, raw, sample = _aligned(take, cams_idx)
    has_depth = np.array([c.depth_reader is not None for c in cams])
    has_color = np.array([c.color_reader is not None for c in cams])
    if (has_depth | has_color).any():
        need_cv2()      # a missing OpenCV fails here, once, before any frame is decoded
    ip = _ImagePass(cams, fr, raw, params, has_color & bool(faces), js)
    lo, span = 0.0, 0.95
    if early is not None:
        # the early pass's rows into their slots (prefetch.py); what it did not serve (a
        # row whose actor joints sync changed, the rows after a frame that failed or a
        # cancel) is done below as without it, so errors and Cancelled come from here
        early.wait(progress, cancel, T, 0.9)
        ip.todo = ~early.fill(take, cams_idx, raw, ip)
        lo, span = 0.9, 0.05

    # Work is cut into blocks of BLOCK frames of one camera, run by a pool of threads
    # (OpenCV's decoders and cascades release the GIL). Within a block frames are decoded
    # one at a time, so at most one frame per thread is in memory. Blocks, not single
    # frames with a wait after every frame: the cameras of one frame cost very different
    # times (a frontal face ends the search after one cascade, a back view runs three), and
    # waiting for the slowest camera of every frame left a core idle (measured). Each block
    # writes only its own camera's slices of the arrays. At most 2 blocks per thread are
    # queued, so a cancel or an error stops the pass quickly.
    n_workers = max(1, min(C, int(workers if workers is not None else (os.cpu_count() or 1))))
    blocks = [(c, a, min(T, a + BLOCK)) for a in range(0, T, BLOCK) for c in range(C)
              if ip.todo is None or ip.todo[c, a:a + BLOCK].any()]
    total = max(len(blocks), 1)

    def report(done):
        if progress is not None:
            progress(lo + span * done / total,
                     f"frame {min(T, (done // max(C, 1)) * BLOCK)}/{T}")

    _run_blocks(lambda c, a, b: ip.run_block(c, a, b, cancel), blocks,
                1 if C == 1 else n_workers, report)
    surface = ip.surface
    # The surface was read at the frame's own joint; the occlusion test compares it with the
    # interpolated joint, so it moves with the joint along the camera axis (the joint's
    # depth relative to the surface is what the frame measured).
    dz = (pos[..., 2] - raw[..., 2]).astype(np.float32)
    moved = np.isfinite(dz) & np.isfinite(surface)
    surface[moved] += dz[moved]
    t_depth, t_color, t_faces = ip.timing.sum(axis=0)
    ext = None
    if all(c.extrinsics is not None for c in cams):
        ext = np.stack([np.asarray(c.extrinsics, np.float64) for c in cams])
    return Evidence(
        sensor_names=[c.name for c in cams], joint_set=js, fps=float(take.fps),
        timestamps_us=tl.timestamps_us, positions=pos, states=st, frames=fr,
        has_depth=has_depth, has_color=has_color, depth_done=ip.ddone, color_done=ip.cdone,
        surface_z=surface, moments=ip.mom, faces=ip.fc, extrinsics=ext,
        normal_radius_m=ip.radius, occlusion_window_px=ip.window, face_region_scale=ip.scale,
        face_min_neighbors=ip.neighbours, faces_searched=bool(faces),
        timing_s=dict(depth_decode=t_depth, color_decode=t_color, faces=t_faces),
        warnings=list(getattr(take, "warnings", []) or []), sample_us=sample)


def _run_blocks(run_block, blocks, n_workers: int, report) -> None:
    """Run ``run_block(c, a, b)`` for every block, on a pool of n_workers threads (1: one
    after another on the calling thread); ``report(done)`` after each finished block. At
    most 2 blocks per thread are queued, so a cancel or an error stops the pass quickly;
    the first error (TakeError, Cancelled) is re-raised."""
    done = 0
    if n_workers == 1:
        for blk in blocks:
            run_block(*blk)
            done += 1
            report(done)
        return
    pool = ThreadPoolExecutor(n_workers)
    pending = []
    try:
        for blk in blocks:
            pending.append(pool.submit(run_block, *blk))
            while len(pending) >= 2 * n_workers:
                pending.pop(0).result()       # re-raises a TakeError / Cancelled
                done += 1
                report(done)
        for fut in pending:
            fut.result()
            done += 1
            report(done)
    finally:
        for fut in pending:
            fut.cancel()
        pool.shutdown(wait=True)
