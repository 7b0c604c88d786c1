"""Lazy, bounded depth and colour frame access.

Nothing here runs at load time: readers build closures ``frame -> array`` that open one
file when asked. Before any decoding, the image size is read from the file header (PNG
IHDR, JPEG SOFn) and compared with the camera's intrinsics, so a small file claiming a huge
image is refused without allocating it. Every problem is a TakeError naming the file.
"""
from __future__ import annotations

import os
import struct

import numpy as np

from ..errors import TakeError
from .checks import MAX_IMAGE_PIXELS, resolve_inside
from ..take import Intrinsics
from ..opencv import need_cv2

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
VIDEO_EXTS = (".mp4", ".avi")
IMAGE_EXTS = (".png", ".jpg", ".jpeg")
# JPEG start-of-frame markers (baseline, progressive, lossless...); C4/C8/CC are not frames.
_SOF = set(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def png_header(data: bytes, path="") -> tuple:
    """(width, height, bit_depth, colour_type) from a PNG's IHDR chunk."""
    if len(data) < 33 or data[:8] != PNG_SIGNATURE:
        raise TakeError("not a PNG file (bad signature or truncated header)", path)
    length, ctype = struct.unpack(">I4s", data[8:16])
    if ctype != b"IHDR" or length != 13:
        raise TakeError("PNG does not start with a valid IHDR chunk", path)
    w, h, bit_depth, colour_type = struct.unpack(">IIBB", data[16:26])
    if w == 0 or h == 0:
        raise TakeError(f"PNG header claims a {w}x{h} image", path)
    return w, h, bit_depth, colour_type


def jpeg_header(data: bytes, path="") -> tuple:
    """(width, height, components) from a JPEG's first SOFn marker."""
    n = len(data)
    if n < 4 or data[0] != 0xFF or data[1] != 0xD8:
        raise TakeError("not a JPEG file (no SOI marker)", path)
    i = 2
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise TakeError(f"corrupt JPEG: expected a marker at byte {i}", path)
        m = data[i + 1]
        if m == 0xFF:            # fill byte
            i += 1
            continue
        if m == 0x01 or 0xD0 <= m <= 0xD8:   # markers without a length
            i += 2
            continue
        if m in (0xD9, 0xDA):
            break                # end of image / start of scan before any frame header
        seg = (data[i + 2] << 8) | data[i + 3]
        if seg < 2:
            raise TakeError(f"corrupt JPEG: segment length {seg} at byte {i}", path)
        if m in _SOF:
            if i + 9 >= n:
                break
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            comps = data[i + 9]
            if w == 0 or h == 0:
                raise TakeError(f"JPEG header claims a {w}x{h} image", path)
            return w, h, comps
        i += 2 + seg
    raise TakeError("corrupt or truncated JPEG: no frame header (SOFn) found", path)


def _read_file(path: str, limit: int) -> bytes:
    try:
        size = os.path.getsize(path)
    except OSError:
        raise TakeError("frame file is missing", path) from None
    if size > limit:
        raise TakeError(f"frame file is {size} bytes, more than {limit} for this image size",
                        path)
    try:
        with open(path, "rb") as f:
            return f.read(limit + 1)
    except OSError as e:
        raise TakeError(f"cannot read frame file: {e.strerror or e}", path) from None


def _limit(K: Intrinsics, channels: int, bytes_per: int) -> int:
    # A compressed image is at most about its raw size plus container overhead.
    return K.width * K.height * channels * bytes_per * 2 + (1 << 20)


def _check_size(w, h, K: Intrinsics, path, what):
    if w * h > MAX_IMAGE_PIXELS:
        raise TakeError(f"{what} header claims a {w}x{h} image, larger than the "
                        f"{MAX_IMAGE_PIXELS} pixels we decode", path)
    if (w, h) != (K.width, K.height):
        raise TakeError(f"{what} is {w}x{h}, expected {K.width}x{K.height} as the camera's "
                        f"intrinsics say", path)


def decode_depth(path: str, K: Intrinsics) -> np.ndarray:
    """A 16-bit single-channel PNG of size K -> (H, W) uint16 millimetres."""
    data = _read_file(path, _limit(K, 1, 2))
    w, h, bit_depth, colour_type = png_header(data, path)
    _check_size(w, h, K, path, "depth PNG")
    if bit_depth != 16 or colour_type != 0:
        raise TakeError(f"depth PNG has bit depth {bit_depth}, colour type {colour_type}; "
                        f"expected a 16-bit single-channel (greyscale) PNG", path)
    cv2 = need_cv2()

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.shape != (K.height, K.width):
        raise TakeError("depth PNG is corrupt (could not be decoded)", path)
    return img


def decode_color(path: str, K: Intrinsics, gray: bool = False) -> np.ndarray:
    """An 8-bit JPEG or PNG of size K -> (H, W, 3) uint8 BGR, or (H, W) uint8 luminance
    with ``gray`` (the face search needs nothing else; libjpeg then skips the chroma
    upsampling and colour conversion, less than half the decode time)."""
    data = _read_file(path, _limit(K, 4, 2))
    if data[:8] == PNG_SIGNATURE:
        w, h, bit_depth, _ = png_header(data, path)
        kind = "colour PNG"
    else:
        w, h, _ = jpeg_header(data, path)
        kind = "colour JPEG"
    _check_size(w, h, K, path, kind)
    cv2 = need_cv2()

    img = cv2.imdecode(np.frombuffer(data, np.uint8),
                       cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    if img is None or img.shape != ((K.height, K.width) if gray else (K.height, K.width, 3)):
        raise TakeError(f"{kind} is corrupt (could not be decoded)", path)
    if img.dtype != np.uint8:
        img = (img >> 8).astype(np.uint8)   # a 16-bit PNG: keep the high byte
    return img


def frame_path(folder_real: str, pattern: str, frame: int, source) -> str:
    if frame < 0:
        raise TakeError(f"frame {frame} is negative", source)
    return resolve_inside(folder_real, pattern.format(frame=frame), source)


def depth_reader(folder_real: str, pattern: str, K: Intrinsics, source=""):
    """frame -> (H, W) uint16, decoding one PNG per call."""
    def read(frame: int) -> np.ndarray:
        return decode_depth(frame_path(folder_real, pattern, int(frame), source), K)
    return read


def color_reader(folder_real: str, pattern: str, K: Intrinsics, source=""):
    """frame -> (H, W, 3) uint8 BGR: one image file per frame, or frames of one video."""
    if pattern.lower().endswith(VIDEO_EXTS) and "{" not in pattern:
        return VideoReader(resolve_inside(folder_real, pattern, source), K)

    def read(frame: int, gray: bool = False) -> np.ndarray:
        return decode_color(frame_path(folder_real, pattern, int(frame), source), K, gray)
    read.supports_gray = True
    return read


class VideoReader:
    """Frames of one video file, read sequentially; seeks only when asked to go back."""

    def __init__(self, path: str, K: Intrinsics):
        self.path, self.K = path, K
        self._cap = None
        self._next = 0
        self._count = None

    def _open(self):
        cv2 = need_cv2()

        if not os.path.isfile(self.path):
            raise TakeError("colour video file is missing", self.path)
        cap = cv2.VideoCapture(self.path)
        if not cap.isOpened():
            raise TakeError("colour video could not be opened (corrupt or unknown codec)",
                            self.path)
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if (w, h) != (self.K.width, self.K.height):
            cap.release()
            raise TakeError(f"colour video is {w}x{h}, expected {self.K.width}x"
                            f"{self.K.height} as the camera's intrinsics say", self.path)
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self._count = n if n > 0 else None
        self._cap, self._next = cap, 0

    supports_gray = True

    def __call__(self, frame: int, gray: bool = False) -> np.ndarray:
        cv2 = need_cv2()

        frame = int(frame)
        if frame < 0:
            raise TakeError(f"frame {frame} is negative", self.path)
        if self._cap is None:
            self._open()
        if self._count is not None and frame >= self._count:
            raise TakeError(f"frame {frame} requested, the video has {self._count} frames",
                            self.path)
        if frame < self._next:
            if not self._cap.set(cv2.CAP_PROP_POS_FRAMES, frame) or \
                    int(self._cap.get(cv2.CAP_PROP_POS_FRAMES)) != frame:
                self._cap.release()   # a codec that cannot seek: start again
                self._open()
            else:
                self._next = frame
        while self._next < frame:
            if not self._cap.grab():
                raise TakeError(f"video ends at frame {self._next}, frame {frame} requested",
                                self.path)
            self._next += 1
        ok, img = self._cap.read()
        if not ok or img is None:
            raise TakeError(f"video frame {frame} could not be decoded", self.path)
        self._next = frame + 1
        if img.shape != (self.K.height, self.K.width, 3):
            raise TakeError(f"video frame {frame} is {img.shape}, expected "
                            f"({self.K.height}, {self.K.width}, 3)", self.path)
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if gray else img

    def close(self):
        if self._cap is not None:
            self._cap.release()
            self._cap = None
