"""Take readers: ``load_take(paths)`` turns what the user gives into a :class:`Take`.

Accepted: a take.json (format v1), a folder holding one, one or more NTU RGB+D ``.skeleton``
files of the same take, or one or more Azure Kinect body-tracking JSON files (one per
device). Submodules are imported on use so that ``fusion.images`` and the writer can share
``_common`` without import cycles.
"""
from __future__ import annotations

import os

from ..errors import TakeError


def _as_list(paths) -> list:
    if isinstance(paths, (str, bytes, os.PathLike)):
        paths = [paths]
    try:
        out = [os.fsdecode(p) for p in paths]
    except TypeError:
        raise TakeError(f"expected a path or a list of paths, got {paths!r}") from None
    if not out:
        raise TakeError("no input given (expected a take.json, a take folder, NTU "
                        ".skeleton files or Azure Kinect JSON files)")
    return out


def load_take(paths, *, fps=None):
    """Load a take. ``paths``: a path or a list of paths (see the module docstring).

    ``fps`` overrides the nominal frame rate for formats without one (NTU: 30, Azure: 30).
    """
    paths = _as_list(paths)
    for p in paths:
        if not os.path.exists(p):
            raise TakeError("no such file or folder", p)
    if len(paths) == 1 and os.path.isdir(paths[0]):
        from .take_v1 import load_take_v1
        return load_take_v1(paths[0])
    kinds = set()
    for p in paths:
        if os.path.isdir(p):
            raise TakeError("a folder can only be given alone (a take folder with "
                            "take.json)", p)
        ext = os.path.splitext(p)[1].lower()
        if ext == ".skeleton":
            kinds.add("ntu")
        elif ext == ".json":
            kinds.add("json")
        else:
            raise TakeError(f"unknown file type {ext or '(no extension)'!r}, expected "
                            f"take.json, .skeleton (NTU RGB+D) or .json (Azure Kinect)", p)
    if len(kinds) > 1:
        raise TakeError("cannot mix NTU .skeleton files and JSON files in one take",
                        paths[0])
    if kinds == {"ntu"}:
        from .ntu import load_ntu
        return load_ntu(paths, fps=fps)
    # JSON: a take.json manifest or Azure Kinect body tracking output; tell them apart by
    # content (a manifest has "format"), reading each file only once.
    from .take_v1 import MAX_MANIFEST_BYTES, load_take_v1, parse_json
    from . import _common as C
    from .azure import load_azure, MAX_JSON_BYTES
    docs = []
    for p in paths:
        size = os.path.getsize(p)
        small = size <= MAX_MANIFEST_BYTES
        doc = parse_json(C.read_limited(p, MAX_JSON_BYTES, "JSON file"), p, "JSON file")
        if isinstance(doc, dict) and "format" in doc:
            if not small:
                raise TakeError(f"take.json is {size} bytes, more than the "
                                f"{MAX_MANIFEST_BYTES} a manifest may have", p)
            if len(paths) > 1:
                raise TakeError("a take.json must be given alone", p)
            return load_take_v1(p, manifest=doc)
        docs.append(doc)
    return load_azure(paths, docs, fps=fps)


__all__ = ["load_take"]
