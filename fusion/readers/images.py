"""Lazy, bounded depth and colour frame access.

Nothing here runs at load time: readers build closures ``frame -> array`` that open one
file when asked. Before any decoding, the image size is read from the file header (PNG
IHDR, JPEG SOFn) and compared with the camera's intrinsics, and a PNG's chunks are walked
(every declared length must fit in the file), so a small file claiming a huge image or a huge
chunk is refused without allocating it. Only regular files are opened (a FIFO would block).
Every problem is a TakeError naming the file; OpenCV's own warnings are silenced, so bad
input gives exactly that one message.
"""
from __future__ import annotations

import contextlib
import os
import struct
import sys
import tempfile
import threading
import time
import zlib

import numpy as np

from ..errors import TakeError
from .checks import (MAX_IMAGE_PIXELS, check_regular, open_regular, read_upto,
                     resolve_inside)
from ..take import Intrinsics
from ..opencv import need_cv2

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
VIDEO_EXTS = (".mp4", ".avi")
IMAGE_EXTS = (".png", ".jpg", ".jpeg")
# JPEG start-of-frame markers (baseline, progressive, lossless...); C4/C8/CC are not frames.
_SOF = set(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# Animation chunks: a depth or colour frame is one still image (OpenCV 4.11 would decode
# APNG frames with their own sizes, which the IHDR check does not cover).
_APNG = {b"acTL", b"fcTL", b"fdAT"}
_cv2_module = None


def _cv2():
    """cv2, with its log level at ERROR: its ``[ WARN ... grfmt_png]`` lines about a corrupt
    file would otherwise precede our one-line error (we report every decoding failure)."""
    global _cv2_module
    cv2 = need_cv2()           # absent or broken: the one "install the platform's zip" error
    if _cv2_module is not cv2:
        try:
            cv2.setLogLevel(2)    # 2 = ERROR (0 silent, 3 warning, 4 info)
        except Exception:         # an OpenCV build without the logging API: keep going
            pass
        _cv2_module = cv2
    return cv2


# (bit depths allowed) per PNG colour type, and its channels
_PNG_TYPES = {0: ((1, 2, 4, 8, 16), 1), 2: ((8, 16), 3), 3: ((1, 2, 4, 8), 1),
              4: ((8, 16), 2), 6: ((8, 16), 4)}
def png_chunks(data: bytes, path="") -> bytes:
    """Check a PNG's structure before OpenCV sees it, and return it with only its critical
    chunks (IHDR, PLTE, IDAT, IEND).

    OpenCV allocates a chunk's declared length before reading it (an IDAT claiming 2^31-1
    bytes in a 79 kB file cost 2 GB), and libpng prints its own "libpng error" / "[ WARN ]"
    lines for a damaged file. So here: every declared length must fit in the file, every
    CRC must match, IHDR must be valid and first, the IDATs consecutive and starting with a
    zlib header, IEND empty; animation chunks and unknown critical chunks are refused and
    ancillary chunks dropped (nothing we read needs them). Damage inside the compressed
    data is left to libpng (which inflates no more than the image size), decoding inside
    ``_quiet_native_stderr`` so its message is not printed; checking it here would mean
    inflating every frame twice.
    """
    n = len(data)
    if n < 8 or data[:8] != PNG_SIGNATURE:
        raise TakeError("not a PNG file (bad signature or truncated header)", path)
    i = 8
    keep = [PNG_SIGNATURE]
    idat, idat_done, ihdr, plte = [], False, None, None
    while True:
        if i + 12 > n:
            raise TakeError(f"truncated PNG: chunk header at byte {i} runs past the end of "
                            f"the {n}-byte file (no IEND chunk)", path)
        length, ctype = struct.unpack(">I4s", data[i:i + 8])
        if not ctype.isalpha() or not ctype.isascii():
            raise TakeError(f"corrupt PNG: chunk type {ctype!r} at byte {i}", path)
        name = ctype.decode("ascii")
        if length > n - i - 12:
            raise TakeError(f"corrupt PNG: chunk {name} at byte {i} declares {length} bytes, "
                            f"but only {n - i - 12} remain in the file", path)
        body = data[i + 8:i + 8 + length]
        (crc,) = struct.unpack(">I", data[i + 8 + length:i + 12 + length])
        if zlib.crc32(ctype + body) != crc:
            raise TakeError(f"corrupt PNG: CRC mismatch in chunk {name} at byte {i}", path)
        whole = data[i:i + 12 + length]
        if (i == 8) != (ctype == b"IHDR"):
            raise TakeError("corrupt PNG: IHDR must be the first chunk, and only once", path)
        if ctype in _APNG:
            raise TakeError(f"animated PNG (chunk {name}), expected a single image", path)
        if idat and ctype != b"IDAT":
            idat_done = True
        if ctype == b"IHDR":
            if length != 13:
                raise TakeError("PNG does not start with a valid IHDR chunk", path)
            ihdr = struct.unpack(">IIBBBBB", body)
            w, h, bit_depth, colour_type, comp, filt, interlace = ihdr
            allowed = _PNG_TYPES.get(colour_type, ((), 0))[0]
            if bit_depth not in allowed or comp != 0 or filt != 0 or interlace not in (0, 1) \
                    or not 0 < w < 2 ** 31 or not 0 < h < 2 ** 31:
                raise TakeError(f"corrupt PNG: invalid IHDR ({w}x{h}, bit depth {bit_depth}, "
                                f"colour type {colour_type}, compression {comp}, filter "
                                f"{filt}, interlace {interlace})", path)
            keep.append(whole)
        elif ctype == b"PLTE":
            if plte is not None or idat or length % 3 or not 3 <= length <= 768:
                raise TakeError(f"corrupt PNG: invalid palette chunk at byte {i}", path)
            plte = whole
            if ihdr[3] in (2, 3, 6):      # greyscale palettes are refused by libpng
                keep.append(whole)
        elif ctype == b"IDAT":
            if idat_done:
                raise TakeError(f"corrupt PNG: IDAT chunks are not consecutive (byte {i})",
                                path)
            idat.append(body)
            keep.append(whole)
        elif ctype == b"IEND":
            if length:
                raise TakeError(f"corrupt PNG: IEND chunk holds {length} bytes, expected 0",
                                path)
            break
        elif name[0].isupper():
            raise TakeError(f"PNG has an unknown critical chunk {name}", path)
        i += 12 + length
    if not idat:
        raise TakeError("corrupt PNG: no image data (IDAT) before IEND", path)
    w, h, bit_depth, colour_type, _, _, interlace = ihdr
    if colour_type == 3 and (plte is None or len(plte) - 12 > 3 * (1 << bit_depth)):
        raise TakeError("corrupt PNG: a palette image without a valid palette", path)
    z = idat[0][:2] if len(idat[0]) >= 2 else b"".join(idat)[:2]
    if len(z) < 2 or z[0] & 0x0F != 8 or z[0] >> 4 > 7 or (z[0] << 8 | z[1]) % 31 \
            or z[1] & 0x20:
        raise TakeError("corrupt PNG: the image data does not start with a zlib header",
                        path)
    keep.append(data[i:i + 12])     # IEND
    return b"".join(keep)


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
    f = open_regular(path, "frame file", missing="frame file is missing")
    try:
        with f:
            size = os.fstat(f.fileno()).st_size
            if size > limit:
                raise TakeError(f"frame file is {size} bytes, more than {limit} for this "
                                f"image size", path)
            data = read_upto(f, limit)
    except OSError as e:
        raise TakeError(f"cannot read frame file: {e.strerror or e}", path) from None
    if len(data) > limit:
        raise TakeError(f"frame file is more than {limit} bytes for this image size", path)
    return data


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
    data = png_chunks(data, path)
    cv2 = _cv2()

    with _quiet_native_stderr():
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
    if kind == "colour PNG":
        data = png_chunks(data, path)
    cv2 = _cv2()

    with _quiet_native_stderr():
        img = cv2.imdecode(np.frombuffer(data, np.uint8),
                           cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    if img is None or img.shape != ((K.height, K.width) if gray else (K.height, K.width, 3)):
        raise TakeError(f"{kind} is corrupt (could not be decoded)", path)
    if img.dtype != np.uint8:
        img = (img >> 8).astype(np.uint8)   # a 16-bit PNG: keep the high byte
    return img


# libjpeg and libpng write their own lines for damaged data straight to the C stderr
# ("Corrupt JPEG data: 33 extraneous bytes before marker 0xc4", "libpng error: IDAT:
# invalid distance too far back"), which OpenCV's log level does not reach and no cheap
# pre-check can foresee (it is in the compressed data). While images decode, the descriptor 2 is sent to a temporary file; when the last
# concurrent decode is done, whatever else was written meanwhile is put back, minus the
# decoder's lines, so bad input still gives exactly our one message. Decodes running in
# parallel share one such window, but a window is never held open longer than
# MAX_WINDOW_S (a new decode then waits for it to close), so other output (the progress
# bar) is held back at most that long.
_LIB_NOISE = (b"Corrupt JPEG", b"Premature end of JPEG", b"Invalid JPEG", b"Invalid SOS",
              b"Not a JPEG", b"Bogus ", b"Unsupported JPEG", b"Unsupported marker",
              b"Inconsistent progression", b"Huffman", b"JPEG datastream", b"Warning: ",
              b"libpng ", b"[ WARN", b"[ERROR")
MAX_WINDOW_S = 0.2
_native = {"cond": threading.Condition(), "depth": 0, "opened": 0.0, "saved": None,
           "tmp": None}


@contextlib.contextmanager
def _quiet_native_stderr(enabled=True):
    if not enabled:
        yield
        return
    st = _native
    with st["cond"]:
        while st["depth"] > 0 and time.monotonic() - st["opened"] > MAX_WINDOW_S:
            st["cond"].wait(0.5)
        if st["depth"] == 0:
            st["opened"] = time.monotonic()
            try:
                if sys.stderr is not None:
                    sys.stderr.flush()
                tmp = tempfile.TemporaryFile()
                saved = os.dup(2)
                os.dup2(tmp.fileno(), 2)
                st["saved"], st["tmp"] = saved, tmp
            except (OSError, ValueError, AttributeError):
                st["saved"] = None        # no usable descriptor 2 (a GUI): nothing to hide
        st["depth"] += 1
    try:
        yield
    finally:
        with st["cond"]:
            st["depth"] -= 1
            if st["depth"] == 0:
                if st["saved"] is not None:
                    _restore_stderr(st)
                st["cond"].notify_all()


def _restore_stderr(st):
    try:
        if sys.stderr is not None:
            sys.stderr.flush()
    except (OSError, ValueError):
        pass
    saved, tmp = st["saved"], st["tmp"]
    st["saved"] = st["tmp"] = None
    os.dup2(saved, 2)
    os.close(saved)
    try:
        tmp.seek(0)
        data = tmp.read(1 << 20)
    finally:
        tmp.close()
    if data:
        keep = [ln for ln in data.split(b"\n") if not ln.lstrip(b"\r").startswith(_LIB_NOISE)]
        out = b"\n".join(keep)
        if out.strip(b"\n"):
            try:
                os.write(2, out if out.endswith(b"\n") or not data.endswith(b"\n")
                         else out + b"\n")
            except OSError:
                pass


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
        cv2 = _cv2()
        # VideoCapture takes a path, so this check cannot be made on the opened file; a
        # FIFO swapped in between is the one race left (documented in take-format.md).
        check_regular(self.path, "colour video file", missing="colour video file is missing")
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
        cv2 = _cv2()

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
