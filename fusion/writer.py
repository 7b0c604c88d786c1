"""Write a take in format v1 (docs/take-format.md), one frame at a time.

Used by the simulator and by anyone converting recordings::

    with TakeWriter("out/take", "kinect_v1", 30.0) as w:
        w.add_camera("north", extrinsics=T)
        w.write_skeleton("north", 0, 1_000_000, body=0, positions=P, states=S)
        w.write_depth("north", 0, depth_u16)
        w.write_color("north", 0, bgr_u8)
    # take.json is written on close (atomically), and only if no exception escaped.

Skeleton rows go straight to each camera's CSV (nothing of the take is buffered), so a long
take costs no memory. Floats are written with Python's shortest round-trip repr, so the reader
gets back exactly the float64 values given.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .errors import TakeError
from .joints import get_joint_set
from .readers.checks import (MAX_CAMERAS, check_fps, check_name, parse_intrinsics,
                              parse_rigid)
from .take import Intrinsics

CSV_HEADER = "frame,timestamp_us,body,joint,x,y,z,state\n"
DEPTH_PATTERN = "{name}/depth/{{frame:06d}}.png"
COLOR_PATTERN = "{name}/color/{{frame:06d}}{ext}"


@dataclass
class _Cam:
    name: str
    depth_K: Intrinsics
    color_K: Optional[Intrinsics]
    depth_to_color: Optional[np.ndarray]
    extrinsics: Optional[np.ndarray]
    depth: bool
    color: bool
    color_ext: str
    csv: object = None
    last_frame: int = -1
    last_ts: int = -1
    bodies_in_frame: set = field(default_factory=set)
    depth_written: int = 0
    color_written: int = 0


class TakeWriter:
    def __init__(self, folder, joint_set_name: str, fps: float):
        self.folder = os.fspath(folder)
        self.joint_set = get_joint_set(joint_set_name)
        self.fps = check_fps(fps, self.folder)
        os.makedirs(self.folder, exist_ok=True)
        self._cams: dict = {}
        self._closed = False

    # -- set-up --------------------------------------------------------------------------
    def add_camera(self, name, depth_intrinsics=None, color_intrinsics=None,
                   depth_to_color=None, extrinsics=None, depth=True, color=True,
                   color_ext=".jpg"):
        """Declare a camera. Intrinsics: Intrinsics, a dict or (w, h, fx, fy, cx, cy);
        depth intrinsics default to the joint set's sensor. Matrices: 4x4 rigid."""
        self._check_open()
        check_name(name, self.folder, "add_camera")
        if name in self._cams:
            raise TakeError(f"camera {name!r} added twice", self.folder)
        if len(self._cams) >= MAX_CAMERAS:
            raise TakeError(f"at most {MAX_CAMERAS} cameras per take", self.folder)
        if color_ext not in (".jpg", ".png"):
            raise TakeError(f"color_ext is {color_ext!r}, expected '.jpg' or '.png'")
        dK = parse_intrinsics(depth_intrinsics if depth_intrinsics is not None
                              else self.joint_set.default_depth, self.folder,
                              f"camera {name}: depth_intrinsics")
        cK = (parse_intrinsics(color_intrinsics, self.folder, f"camera {name}: color_intrinsics")
              if color_intrinsics is not None else None)
        d2c = (parse_rigid(depth_to_color, self.folder, f"camera {name}: depth_to_color")
               if depth_to_color is not None else None)
        ext = (parse_rigid(extrinsics, self.folder, f"camera {name}: extrinsics")
               if extrinsics is not None else None)
        cam = _Cam(name, dK, cK, d2c, ext, bool(depth), bool(color), color_ext)
        os.makedirs(os.path.join(self.folder, name), exist_ok=True)
        if cam.depth:
            os.makedirs(os.path.join(self.folder, name, "depth"), exist_ok=True)
        if cam.color:
            os.makedirs(os.path.join(self.folder, name, "color"), exist_ok=True)
        cam.csv = open(os.path.join(self.folder, name, "skeleton.csv"), "w",
                       encoding="utf-8", newline="")
        cam.csv.write(CSV_HEADER)
        self._cams[name] = cam
        return self

    # -- streams -------------------------------------------------------------------------
    def write_skeleton(self, name, frame, timestamp_us, body, positions, states):
        """One body of one camera frame: positions (J, 3) metres (NaN: not tracked), states
        (J,) 0/1/2. Rows with a non-finite position are written empty with state 0. Call
        once per body; frames non-decreasing, timestamps strictly increasing with frame."""
        cam = self._cam(name)
        frame, ts, body = int(frame), int(timestamp_us), int(body)
        J = len(self.joint_set)
        P = np.asarray(positions, dtype=np.float64)
        S = np.asarray(states)
        if P.shape != (J, 3) or S.shape != (J,):
            raise TakeError(f"camera {name} frame {frame}: positions {P.shape} / states "
                            f"{S.shape}, expected ({J}, 3) / ({J},) for {self.joint_set.name}")
        if frame < 0 or ts < 0:
            raise TakeError(f"camera {name}: frame {frame} / timestamp {ts} must be >= 0")
        if frame < cam.last_frame:
            raise TakeError(f"camera {name}: frame {frame} after frame {cam.last_frame}; "
                            f"frames must be non-decreasing")
        if frame == cam.last_frame:
            if ts != cam.last_ts:
                raise TakeError(f"camera {name} frame {frame}: timestamp {ts} differs from "
                                f"{cam.last_ts} given earlier for the same frame")
            if body in cam.bodies_in_frame:
                raise TakeError(f"camera {name} frame {frame}: body {body} written twice")
        else:
            if ts <= cam.last_ts:
                raise TakeError(f"camera {name} frame {frame}: timestamp {ts} is not after "
                                f"{cam.last_ts} (frame {cam.last_frame})")
            cam.bodies_in_frame = set()
        if not np.isin(S, (0, 1, 2)).all():
            raise TakeError(f"camera {name} frame {frame}: states must be 0, 1 or 2")
        cam.last_frame, cam.last_ts = frame, ts
        cam.bodies_in_frame.add(body)
        ok = np.isfinite(P).all(axis=1).tolist()
        pl, sl = P.tolist(), S.astype(int).tolist()
        prefix = f"{frame},{ts},{body},"
        out = []
        for j, jn in enumerate(self.joint_set.names):
            if ok[j]:
                x, y, z = pl[j]
                out.append(f"{prefix}{jn},{x!r},{y!r},{z!r},{sl[j]}\n")
            else:
                out.append(f"{prefix}{jn},,,,0\n")
        cam.csv.write("".join(out))

    def write_depth(self, name, frame, depth):
        """A (H, W) uint16 depth image in millimetres (0: no reading), H, W = intrinsics."""
        cam = self._cam(name)
        if not cam.depth:
            raise TakeError(f"camera {name} was added with depth=False")
        a = np.asarray(depth)
        K = cam.depth_K
        if a.dtype != np.uint16 or a.shape != (K.height, K.width):
            raise TakeError(f"camera {name} frame {frame}: depth is {a.dtype} {a.shape}, "
                            f"expected uint16 ({K.height}, {K.width})")
        self._write_image(os.path.join(cam.name, "depth", f"{int(frame):06d}.png"), a, ".png")
        cam.depth_written += 1

    def write_color(self, name, frame, bgr):
        """A (H, W, 3) uint8 BGR image, H, W = colour intrinsics (depth's when registered)."""
        cam = self._cam(name)
        if not cam.color:
            raise TakeError(f"camera {name} was added with color=False")
        a = np.asarray(bgr)
        K = cam.color_K or cam.depth_K
        if a.dtype != np.uint8 or a.shape != (K.height, K.width, 3):
            raise TakeError(f"camera {name} frame {frame}: colour is {a.dtype} {a.shape}, "
                            f"expected uint8 ({K.height}, {K.width}, 3)")
        self._write_image(os.path.join(cam.name, "color", f"{int(frame):06d}{cam.color_ext}"),
                          a, cam.color_ext)
        cam.color_written += 1

    def _write_image(self, rel, a, ext):
        import cv2  # only needed when images are written

        params = [cv2.IMWRITE_JPEG_QUALITY, 95] if ext == ".jpg" else []
        ok, buf = cv2.imencode(ext, np.ascontiguousarray(a), params)
        if not ok:
            raise TakeError(f"could not encode {ext} image", rel)
        path = os.path.join(self.folder, rel)
        with open(path, "wb") as f:
            f.write(buf.tobytes())

    # -- manifest ------------------------------------------------------------------------
    def manifest(self) -> dict:
        cams = []
        for c in self._cams.values():
            d = {"name": c.name, "skeleton": f"{c.name}/skeleton.csv"}
            # A stream declared but never written is left out, so the manifest never
            # promises files that do not exist.
            if c.depth and c.depth_written:
                d["depth"] = DEPTH_PATTERN.format(name=c.name)
            if c.color and c.color_written:
                d["color"] = COLOR_PATTERN.format(name=c.name, ext=c.color_ext)
            d["depth_intrinsics"] = c.depth_K.as_dict()
            if c.color_K is not None:
                d["color_intrinsics"] = c.color_K.as_dict()
            if c.depth_to_color is not None:
                d["depth_to_color"] = c.depth_to_color.tolist()
            if c.extrinsics is not None:
                d["extrinsics"] = c.extrinsics.tolist()
            cams.append(d)
        return {"format": "multi-kinect-take", "version": 1,
                "joint_set": self.joint_set.name, "fps": self.fps, "cameras": cams}

    def close(self):
        """Finish the CSVs and write take.json (temp file + os.replace)."""
        if self._closed:
            return
        if not self._cams:
            raise TakeError("a take needs at least one camera (add_camera)", self.folder)
        self._close_files()
        m = self.manifest()
        final = os.path.join(self.folder, "take.json")
        tmp = final + ".tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(m, f, indent=2)
            f.write("\n")
        os.replace(tmp, final)
        self._closed = True

    def abort(self):
        """Close the files without writing take.json (the folder is then not a take)."""
        self._close_files()
        self._closed = True

    def _close_files(self):
        for c in self._cams.values():
            if c.csv is not None:
                c.csv.close()
                c.csv = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    def _cam(self, name) -> _Cam:
        self._check_open()
        try:
            return self._cams[name]
        except KeyError:
            raise TakeError(f"no camera {name!r}; call add_camera first "
                            f"(cameras: {', '.join(self._cams) or 'none'})") from None

    def _check_open(self):
        if self._closed:
            raise TakeError("the take writer is closed", self.folder)
