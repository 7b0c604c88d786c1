"""Checks shared by the take readers and the writer: names, paths, patterns, numbers."""
from __future__ import annotations

import math
import numbers
import os
import re
import string

import numpy as np

from ..errors import TakeError
# the regular-file reading helpers live a layer below (fused_csv uses them too)
from ..files import check_regular, open_regular, read_limited, read_upto  # noqa: F401
from ..take import Intrinsics

# Patterns are always applied with fullmatch: "$" alone also matches before a trailing
# newline, which let "cam1\n" through as a camera name.
NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,32}")
MAX_CAMERAS = 16
# The largest image we ever agree to decode (an 8K frame); anything bigger is hostile.
MAX_IMAGE_PIXELS = 8192 * 8192
MAX_IMAGE_SIDE = 16384


def check_name(name, path=None, where=None) -> str:
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise TakeError(f"camera name {name!r} is invalid, expected 1-32 characters of "
                        f"A-Z a-z 0-9 _ -", path, where)
    return name


def sanitize_name(stem: str, taken) -> str:
    """A camera name from a file stem: illegal characters -> '_', at most 32, unique."""
    base = re.sub(r"[^A-Za-z0-9_-]", "_", stem)[:32] or "camera"
    name, k = base, 2
    while name in taken:
        suffix = f"_{k}"
        name = base[:32 - len(suffix)] + suffix
        k += 1
    return name


def is_finite_number(v) -> bool:
    """A real number (not a bool) that is finite as a float. An int too large for a float
    (a 400-digit literal in a JSON file) is not: math.isfinite would raise OverflowError."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def check_fps(fps, path=None, where="fps") -> float:
    if not is_finite_number(fps) or not fps > 0 or fps > 10000:
        raise TakeError(f"fps is {fps!r}, expected a finite number > 0 (at most 10000)",
                        path, where)
    return float(fps)


def short_repr(v, n=40) -> str:
    """repr of a value from a file, cut so a hostile 10,000-digit number stays one short line."""
    r = repr(v)
    return r if len(r) <= n else f"{r[:n]}... ({len(r)} characters)"


def _num(v, what, path, where, positive=False):
    if not is_finite_number(v):
        raise TakeError(f"{what} is {short_repr(v)}, expected a finite number", path, where)
    if positive and not v > 0:
        raise TakeError(f"{what} is {v!r}, expected a number > 0", path, where)
    return float(v)


def parse_intrinsics(obj, path=None, where="intrinsics") -> Intrinsics:
    """A dict (or Intrinsics, or a 6-tuple w, h, fx, fy, cx, cy) -> validated Intrinsics."""
    if isinstance(obj, Intrinsics):
        obj = obj.as_dict()
    elif isinstance(obj, (tuple, list)) and len(obj) == 6:
        obj = dict(zip(("width", "height", "fx", "fy", "cx", "cy"), obj))
    if not isinstance(obj, dict):
        raise TakeError(f"expected an object with width, height, fx, fy, cx, cy, got "
                        f"{type(obj).__name__}", path, where)
    keys = ("width", "height", "fx", "fy", "cx", "cy")
    missing = [k for k in keys if k not in obj]
    extra = [k for k in obj if k not in keys]
    if missing or extra:
        raise TakeError(f"intrinsics keys must be exactly {', '.join(keys)}"
                        + (f"; missing {', '.join(missing)}" if missing else "")
                        + (f"; unknown {', '.join(map(str, extra))}" if extra else ""),
                        path, where)
    w, h = obj["width"], obj["height"]
    for k, v in (("width", w), ("height", h)):
        # numbers.Integral also admits numpy integers handed in by Python callers
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral) and not (
                isinstance(v, float) and math.isfinite(v) and v == int(v)):
            raise TakeError(f"{k} is {short_repr(v)}, expected a whole number of pixels",
                            path, where)
        if not 1 <= v <= MAX_IMAGE_SIDE:
            raise TakeError(f"{k} is {short_repr(v)}, expected 1..{MAX_IMAGE_SIDE} pixels",
                            path, where)
    if int(w) * int(h) > MAX_IMAGE_PIXELS:
        raise TakeError(f"image size {int(w)}x{int(h)} is larger than the {MAX_IMAGE_PIXELS} "
                        f"pixels we decode", path, where)
    fx = _num(obj["fx"], "fx", path, where, positive=True)
    fy = _num(obj["fy"], "fy", path, where, positive=True)
    cx = _num(obj["cx"], "cx", path, where)
    cy = _num(obj["cy"], "cy", path, where)
    return Intrinsics(int(w), int(h), fx, fy, cx, cy)


def parse_rigid(obj, path=None, where="matrix", tol=1e-4) -> np.ndarray:
    """A 4x4 row-major rigid transform (list of lists or array) -> float64 (4, 4)."""
    if isinstance(obj, np.ndarray):
        rows = obj.tolist() if obj.shape == (4, 4) else None
    else:
        rows = obj
    if not isinstance(rows, (list, tuple)) or len(rows) != 4 or not all(
            isinstance(r, (list, tuple)) and len(r) == 4 for r in rows):
        raise TakeError("expected a 4x4 matrix as 4 rows of 4 numbers", path, where)
    for r in rows:
        for v in r:
            if not isinstance(v, (int, float)) or not is_finite_number(v):
                raise TakeError(f"matrix entry {short_repr(v)} is not a finite number", path,
                                where)
    M = np.array(rows, dtype=np.float64)
    R = M[:3, :3]
    if not np.allclose(M[3], (0, 0, 0, 1), atol=1e-9):
        raise TakeError(f"last row is {M[3].tolist()}, expected [0, 0, 0, 1]", path, where)
    # entries of a rotation are within [-1, 1]; checked first, so R @ R.T of 1e308s never
    # overflows (numpy would print a RuntimeWarning beside our error)
    if np.abs(R).max() > 1 + tol or not np.allclose(R @ R.T, np.eye(3), atol=tol):
        raise TakeError("rotation part is not orthonormal (expected a rigid transform: "
                        "rotation + translation in metres, no scale or shear)", path, where)
    if not np.linalg.det(R) > 0:
        raise TakeError("rotation part has determinant -1 (a mirror), expected +1",
                        path, where)
    if np.abs(M[:3, 3]).max() > 1e4:
        raise TakeError("translation is larger than 10 km; expected metres", path, where)
    return M


def check_relative(rel, path=None, where=None) -> str:
    """A path inside the take folder, as written in take.json: relative, no '..'."""
    if not isinstance(rel, str) or not rel:
        raise TakeError(f"expected a non-empty relative path string, got {rel!r}", path, where)
    if "\x00" in rel or "\\" in rel:
        raise TakeError(f"path {rel!r} contains a NUL or a backslash; use '/' separators",
                        path, where)
    if rel.startswith("/") or os.path.isabs(rel) or re.match(r"[A-Za-z]:", rel):
        raise TakeError(f"path {rel!r} is absolute, expected a path relative to the take "
                        f"folder", path, where)
    if ".." in rel.split("/"):
        raise TakeError(f"path {rel!r} leaves the take folder ('..'), expected a path inside "
                        f"it", path, where)
    if len(rel) > 1024:
        raise TakeError("path is longer than 1024 characters", path, where)
    return rel


def resolve_inside(folder_real: str, rel: str, path=None, where=None) -> str:
    """Absolute path of ``rel`` under the take folder, refusing links that leave it."""
    check_relative(rel, path, where)
    full = os.path.join(folder_real, *rel.split("/"))
    real = os.path.realpath(full)
    if real != folder_real and not real.startswith(folder_real.rstrip(os.sep) + os.sep):
        raise TakeError(f"path {rel!r} resolves to {real}, outside the take folder "
                        f"{folder_real} (a link out of the take is refused)", path, where)
    return full


_SPEC_RE = re.compile(r"0?[0-9]{0,2}d?")   # used with fullmatch (see NAME_RE)


def check_pattern(pattern, path=None, where=None, need_frame=True) -> str:
    """A frame file pattern like ``north/depth/{frame:06d}.png``: only the ``frame`` field,
    a plain integer format spec, formatting to a safe relative path."""
    if not isinstance(pattern, str) or not pattern:
        raise TakeError(f"expected a file pattern string, got {short_repr(pattern)}", path,
                        where)
    if len(pattern) > 1024:
        raise TakeError(f"pattern {short_repr(pattern)} is longer than 1024 characters",
                        path, where)
    try:
        parts = list(string.Formatter().parse(pattern))
    except ValueError as e:
        raise TakeError(f"pattern {pattern!r} is not valid format syntax ({e})",
                        path, where) from None
    fields = [(f, spec, conv) for _, f, spec, conv in parts if f is not None]
    if need_frame and not fields:
        raise TakeError(f"pattern {pattern!r} has no {{frame}} field, expected e.g. "
                        f"'cam/depth/{{frame:06d}}.png'", path, where)
    for f, spec, conv in fields:
        # Refusing everything but {frame[:0Nd]} keeps attribute access, '!r' and
        # absurd widths ({frame:999999999d}) out.
        if f != "frame" or conv is not None or not _SPEC_RE.fullmatch(spec or ""):
            field = f"{{{f}{'!' + conv if conv else ''}{':' + spec if spec else ''}}}"
            raise TakeError(f"pattern {short_repr(pattern, 80)}: field {short_repr(field)} "
                            f"is not allowed, expected {{frame}} or {{frame:06d}}", path,
                            where)
    for probe in (0, 123456789):
        check_relative(pattern.format(frame=probe), path, where)
    return pattern


def decode_utf8(data: bytes, path, what) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise TakeError(f"{what} is not UTF-8 text (byte {e.start})", path,
                        f"line {line}") from None


def timestamps_from_fps(n: int, fps: float) -> np.ndarray:
    """Timestamps for files that have none: frame k at k / fps seconds."""
    return np.round(np.arange(n) * (1e6 / fps)).astype(np.int64)
