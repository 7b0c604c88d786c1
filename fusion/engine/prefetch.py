"""The image pass started before the clocks: per camera frame, while sync runs.

The per-frame image work of the evidence pass (the depth samples at the frame's own joints,
the face search around its head) depends on the camera frame and the actor's joints in it,
not on the timeline the clocks set (that only decides which camera frame lands in which
output slot). So ``fuse`` starts it on every skeleton row of every used camera on a pool of
threads and runs the clock stage (``sync.synchronise``, numpy, on the calling thread)
meanwhile; ``evidence.collect`` then gathers the rows into the slots of the final timeline
(``fill``). Only the small per-joint arrays are kept per row, never an image.

What the clocks can still change is checked there, never guessed: a row whose actor joints
changed (sync chose another body of a sensor that tracks several) is not served and collect
redoes that slot the usual way; after sync (``restrict``) the pass skips the rows the
timeline does not use and a refused duplicate's. A frame that fails (a corrupt image) or a
cancel stops the pass quietly: collect redoes every slot not served, so the error (naming
the file and frame) or the Cancelled comes from collect as without the early pass, and a
failing frame the timeline does not use raises nothing, as before.

The clock stage keeps its matrix products below the size where OpenBLAS runs them on
several threads (see clocks._consensus_batch): BLAS's idle threads spin, and would take
the decoding threads' cores. numpy's BLAS thread count is never changed at run time.
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..errors import Cancelled
from ..opencv import need_cv2
from . import faces as _faces
from . import normals as _normals
from .evidence import BLOCK, depth_frame, face_frame, used_cameras


def raw_rows(stream) -> np.ndarray:
    """(R, J, 3) the actor's joints in every row of a stream as Take.aligned(interpolate=
    False) gives them (NaN where the actor is absent or a joint is not finite)."""
    p = np.array(stream.actor_positions(), np.float64)
    if p.shape[1] > 0:
        p[~stream.actor_present()] = np.nan
    p[~np.isfinite(p).all(axis=-1)] = np.nan
    return p


class _Rows:
    """One camera's per-row results (R rows) and what the pass did of them."""

    def __init__(self, cam, J: int, search: bool):
        self.cam = cam
        self.frames = np.asarray(cam.skeleton.frames, np.int64)
        self.raw = raw_rows(cam.skeleton)       # the joints the images are sampled at
        R = len(self.frames)
        self.depth = cam.depth_reader is not None
        self.search = search
        self.surface = np.full((R, J), np.nan, np.float32) if self.depth else None
        self.mom = np.zeros((R, J, _normals.MOMENTS), np.float32) if self.depth else None
        self.fc = np.full((R, _faces.MAX_CANDIDATES, 4), np.nan, np.float32) \
            if search else None
        self.cdone = np.zeros(R, bool)
        self.done = np.zeros(R, bool)
        self.need = None                        # (R,) bool after restrict; None: every row
        self.timing = np.zeros(3)               # depth decode, colour decode, faces


class EarlyPass:
    """See the module doc. Starts on construction; ``close`` always (it joins the pool)."""

    def __init__(self, take, params, faces=True, cancel=None, workers=None):
        self.cams_idx = used_cameras(take, params)
        J = len(take.joint_set)
        self.rows = [_Rows(take.cameras[i], J, take.cameras[i].color_reader is not None
                           and bool(faces)) for i in self.cams_idx]
        if any(r.depth or r.cam.color_reader is not None for r in self.rows):
            need_cv2()
        self.head = take.joint_set.named("head")
        self.opts = (float(params.normal_radius_m), int(params.occlusion_window_px),
                     float(params.face_region_scale), int(params.face_min_neighbors))
        self.cancel = cancel
        self.stop = threading.Event()
        self.cond = threading.Condition()
        self.finished = 0
        self.local = threading.local()          # one set of cascades per thread
        R = [len(r.frames) for r in self.rows]
        work = [k for k, r in enumerate(self.rows) if r.depth or r.search]
        self.blocks = [(k, a, min(R[k], a + BLOCK)) for a in range(0, max(R, default=0), BLOCK)
                       for k in work if a < R[k]]
        # the last round of blocks as single rows: the threads then finish within about one
        # frame of each other, not one block (a core idle for up to BLOCK frames at the end)
        last = max((i for i, (k, a, b) in enumerate(self.blocks) if a + BLOCK < R[k]),
                   default=-1)
        self.blocks = self.blocks[:last + 1] + [(k, r, r + 1) for k, a, b in
                                                self.blocks[last + 1:] for r in range(a, b)]
        cpus = os.cpu_count() or 1
        n = max(1, min(len(self.rows), int(workers if workers is not None else cpus)))
        # a block runs holding one of n slots. While the clock stage runs on the calling
        # thread it holds one where the threads would outnumber the cores (3 busy threads
        # on 2 cores measured slower than 2: the clock stage and the decoders preempting
        # each other); ``restrict`` gives it back
        self.slots = threading.Semaphore(n)
        self.reserved = n > 1 and n >= cpus
        if self.reserved:
            self.slots.acquire()
        self.pool = ThreadPoolExecutor(n) if self.blocks else None
        for blk in self.blocks:
            self.pool.submit(self._block, *blk)

    def _block(self, k, a, b):
        with self.slots:
            try:
                self._rows(self.rows[k], a, b)
            finally:
                with self.cond:
                    self.finished += 1
                    self.cond.notify_all()

    def _rows(self, rw: _Rows, a: int, b: int) -> None:
        tm = np.zeros(3)
        radius, window, scale, neighbours = self.opts
        try:
            for r in range(a, b):
                if self.stop.is_set():
                    return
                if self.cancel is not None and self.cancel():
                    self.stop.set()
                    return
                f = int(rw.frames[r])
                need = rw.need
                if f < 0 or (need is not None and not need[r]):
                    continue
                if rw.depth:
                    rw.surface[r], rw.mom[r] = depth_frame(rw.cam, f, rw.raw[r], radius,
                                                           window, tm)
                if rw.search:
                    got = face_frame(rw.cam, f, rw.raw[r, self.head], scale, neighbours,
                                     self.local, tm)
                    if got is not None:
                        rw.fc[r] = got
                        rw.cdone[r] = True
                rw.done[r] = True
        except Exception:
            # collect redoes this frame (and every one not done) and raises there
            self.stop.set()
        finally:
            with self.cond:
                rw.timing += tm

    def _release(self) -> None:
        if self.reserved:
            self.reserved = False
            self.slots.release()

    def restrict(self, take, refused=()) -> None:
        """After the clock stage: only the rows the timeline uses, none of a refused
        camera's; the slot held for the clock stage goes back to the pool."""
        for k, i in enumerate(self.cams_idx):
            need = np.zeros(len(self.rows[k].frames), bool)
            if take.cameras[i].name not in refused:
                r = take.timeline.rows[i]
                need[r[r >= 0]] = True
            self.rows[k].need = need
        self._release()

    def wait(self, progress, cancel, T: int, upto: float) -> None:
        """Until every block has finished, reporting progress (0..upto) on the calling
        thread as blocks finish; Cancelled as soon as ``cancel()`` says so."""
        self._release()
        n = len(self.blocks)
        total = max(n, 1)
        C = max(len(self.rows), 1)
        seen = 0
        while True:
            if cancel is not None and cancel():
                self.stop.set()
                raise Cancelled()
            if seen >= n:
                return
            with self.cond:
                while self.finished == seen:
                    self.cond.wait()
                now = self.finished
            for done in range(seen + 1, now + 1):
                if progress is not None:
                    progress(upto * done / total, f"frame {min(T, (done // C) * BLOCK)}/{T}")
            seen = now

    def fill(self, take, cams_idx, raw, ip) -> np.ndarray:
        """The rows into collect's slots (``ip``: its evidence._ImagePass, filled in place)
        where the pass did the slot's row of the timeline at the slot's joints ``raw``
        (C, T, J, 3). Returns (C, T) bool: served (or no frame there)."""
        served = ip.fr < 0
        for c, i in enumerate(cams_idx):
            rw = self.rows[self.cams_idx.index(i)]
            ip.timing[c] += rw.timing
            rw.timing = np.zeros(3)             # counted once
            rows = take.timeline.rows[i]
            t = np.flatnonzero(rows >= 0)
            r = rows[t]
            a, b = rw.raw[r], raw[c, t]
            same = ((a == b) | (np.isnan(a) & np.isnan(b))).all(axis=(1, 2))
            good = rw.done[r] & same
            t, r = t[good], r[good]
            served[c, t] = True
            if rw.depth:
                ip.surface[c, t], ip.mom[c, t] = rw.surface[r], rw.mom[r]
                ip.ddone[c, t] = True
            if rw.search:
                ip.fc[c, t] = rw.fc[r]
                ip.cdone[c, t] = rw.cdone[r]
        return served

    def close(self) -> None:
        """Stop and join the pool (every thread has ended when this returns); the per-row
        arrays are dropped."""
        self.stop.set()
        self._release()
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None
        self.rows = []

