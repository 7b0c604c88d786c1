"""Take readers: ``load_take(paths)`` turns what the user gives into a :class:`Take`.

Accepted: a take.json (format v1), a folder holding one, one or more NTU RGB+D ``.skeleton``
files of the same take, or one or more Azure Kinect body-tracking JSON files (one per
device), or a folder holding such files and no take.json (its files are the take). ``checks`` holds the bounds and validators every reader shares (the writer uses them
too); ``images`` decodes depth and colour frames on demand.
"""
from __future__ import annotations

import os

from ..errors import TakeError
from . import azure
from .azure import load_azure
from .ntu import load_ntu
from .take_v1 import MAX_MANIFEST_BYTES, load_take_v1, read_json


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
        # any entry named take.json (even a pipe or a link) makes it a take folder: its
        # reader says what is wrong with it
        if os.path.lexists(os.path.join(paths[0], "take.json")):
            return load_take_v1(paths[0])
        paths = folder_files(paths[0])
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
        return load_ntu(paths, fps=fps)
    # JSON: a take.json manifest or Azure Kinect body tracking output, told apart by content
    # (a manifest has "format"). Azure files are parsed and converted one at a time, so
    # only one device's parsed JSON is in memory at once.
    doc = _read_any_json(paths[0])   # refuses unreadable or oversized files
    size = os.path.getsize(paths[0])
    if _is_manifest(doc):
        if size > MAX_MANIFEST_BYTES:
            raise TakeError(f"take.json is {size} bytes, more than the "
                            f"{MAX_MANIFEST_BYTES} a manifest may have", paths[0])
        if len(paths) > 1:
            raise TakeError("a take.json must be given alone", paths[0])
        return load_take_v1(paths[0], manifest=doc)

    def docs():
        yield doc
        for p in paths[1:]:
            d = _read_any_json(p)
            if _is_manifest(d):
                raise TakeError("a take.json must be given alone", p)
            yield d
    return load_azure(paths, docs(), fps=fps)


MAX_FOLDER_FILES = 16      # a take has at most 16 cameras


def folder_files(folder) -> list:
    """The files of a folder without take.json that make one take: its NTU ``.skeleton``
    files, else its ``.json`` files (Azure Kinect, one per device), sorted by name. Only
    regular files directly inside the folder count; links and sub-folders are ignored."""
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError as e:
        raise TakeError(f"cannot list the folder ({e.strerror})", folder) from None
    found = {".skeleton": [], ".json": []}
    for e in entries:
        ext = os.path.splitext(e.name)[1].lower()
        if ext in found and e.is_file(follow_symlinks=False):
            found[ext].append(e.path)
    files = found[".skeleton"] or found[".json"]
    if not files:
        raise TakeError("folder has no take.json and no NTU .skeleton or Azure Kinect .json "
                        "files (expected a take folder, or a folder of one take's files)",
                        folder)
    if found[".skeleton"] and found[".json"]:
        raise TakeError("folder has no take.json and holds both NTU .skeleton and .json files; "
                        "give the files of one take explicitly", folder)
    if len(files) > MAX_FOLDER_FILES:
        raise TakeError(f"folder holds {len(files)} take files, more than the "
                        f"{MAX_FOLDER_FILES} cameras a take may have", folder)
    return files


def _is_manifest(doc) -> bool:
    return isinstance(doc, dict) and "format" in doc


def _read_any_json(path):
    # azure.MAX_JSON_BYTES is looked up at call time, so tests can lower the limit
    return read_json(path, azure.MAX_JSON_BYTES, "JSON file")


__all__ = ["load_take", "folder_files"]
