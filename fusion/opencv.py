"""OpenCV for the image stages, loaded on first need, with one clear error when it is absent
or broken.

Skeleton-only takes never need it. Colour and depth frames do (decoding, face detection),
and inside Blender the only supported way to have it is the extension zip built for the
user's platform, which bundles the matching OpenCV wheel: a zip for another platform installs
without complaint but leaves ``cv2`` unimportable. Every image stage calls :func:`need_cv2`
instead of ``import cv2``, so that case (or a damaged install) ends as one
:class:`~fusion.errors.TakeError` the operators report, never a traceback.
"""
from __future__ import annotations

import platform
import threading

from .errors import TakeError

MESSAGE = "colour/depth takes need OpenCV: install the platform's zip"

_cv2 = None
# The evidence pass decodes on a thread pool; OpenCV's package bootstrap re-imports itself,
# and a second thread arriving mid-import would see a module without its attributes.
_lock = threading.Lock()


def platform_zip_suffix() -> str:
    """The suffix of the extension zip for this computer (``linux_x64``, ``macos_arm64``...)."""
    system = {"Linux": "linux", "Windows": "windows", "Darwin": "macos"}.get(
        platform.system(), platform.system().lower())
    machine = platform.machine().lower()
    arch = "arm64" if machine in ("arm64", "aarch64") else (
        "x64" if machine in ("x86_64", "amd64") else machine)
    return f"{system}_{arch}"


def need_cv2():
    """The ``cv2`` module, or a TakeError saying which zip to install."""
    global _cv2
    if _cv2 is not None:
        return _cv2
    with _lock:
        if _cv2 is None:
            _cv2 = _load()
    return _cv2


def _load():
    try:
        import cv2
        # a half-installed or mismatched package can import yet lack these
        cv2.imdecode, cv2.CascadeClassifier, cv2.data.haarcascades  # noqa: B018
    except Exception as e:   # ImportError, a numpy ABI mismatch, a stray cv2 folder ...
        raise TakeError(f"{MESSAGE} (skeleton_fusion-*-{platform_zip_suffix()}.zip for this "
                        f"computer); OpenCV could not be loaded: {type(e).__name__}: {e}") \
            from None
    return cv2


def forget() -> None:
    """Drop the cached module (tests that hide OpenCV)."""
    global _cv2
    _cv2 = None
