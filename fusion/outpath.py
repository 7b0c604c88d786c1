"""Where the engine may write: the output policy of ``fuse -o``, ``fuse --report``,
``evaluate --json`` and ``simulate -o``.

A run reads a take and writes a few files; a mistyped path must never destroy the take or
write through a link. :func:`check_output` refuses, with a TakeError naming the path:

* the take's own files (take.json, every camera's skeleton or source file, NTU / Azure
  input files), whatever ``force`` says, and the same file under another name (a hard
  link); inside a take folder, anything in a subfolder (where the cameras' streams and a
  simulator's ground truth live) and any frame-like file (.png, .jpg, .jpeg, .mp4, .avi);
  a new file at the take folder's top level (``take/fused.csv``) is fine;
* a folder, a symbolic link (also a dangling one), a FIFO or a device at the output path;
* an existing regular file, unless ``force`` (``--force``);
* a missing parent folder.

:func:`atomic_output` then writes under a unique temporary name in the destination folder
(``tempfile.mkstemp``: created with O_EXCL, so nothing planted there is ever written
through), and renames it over the output only when everything was written; on any failure
the temporary is removed. A SIGKILL cannot be cleaned up after: it may leave a hidden
``.NAME.XXXXXXXX.part`` file, which no later run ever opens or trips on (every run picks a new
unique name) and which is safe to delete.
"""
from __future__ import annotations

import contextlib
import os
import stat
import tempfile

from .errors import TakeError

FRAME_EXTS = (".png", ".jpg", ".jpeg", ".mp4", ".avi")


class Protected:
    """The files (and take folders) of a run's input that no output may replace."""

    def __init__(self, files=(), folders=()):
        self.files = {}          # realpath -> (st_dev, st_ino) or None
        self.folders = []        # realpaths of take folders
        for f in files:
            self.add_file(f)
        for d in folders:
            self.folders.append(os.path.realpath(os.fspath(d)))

    def add_file(self, path):
        if not isinstance(path, (str, bytes, os.PathLike)):
            return
        real = os.path.realpath(os.fsdecode(path))
        try:
            st = os.stat(real)
            self.files[real] = (st.st_dev, st.st_ino)
        except OSError:
            self.files[real] = None

    @classmethod
    def of_take(cls, take) -> "Protected":
        """take.json and its folder for a take v1; the input files for NTU / Azure."""
        p = cls()
        src = getattr(take, "source", None)
        if isinstance(src, str) and src:
            p.add_file(src)
            if os.path.basename(src) == "take.json":
                p.folders.append(os.path.dirname(os.path.realpath(src)))
        for cam in getattr(take, "cameras", ()):
            p.add_file(getattr(cam, "source", None))
        return p

    def refuse(self, target_real: str, st, path, what):
        if target_real in self.files:
            raise TakeError(f"the {what} would replace a file of the input take; choose "
                            f"another path (even --force never does this)", path)
        if st is not None and (st.st_dev, st.st_ino) in set(v for v in self.files.values()
                                                            if v):
            raise TakeError(f"the {what} is a link to a file of the input take (the same "
                            f"file under another name); choose another path", path)
        for d in self.folders:
            if target_real.startswith(d.rstrip(os.sep) + os.sep):
                rel = target_real[len(d.rstrip(os.sep)) + 1:]
                if os.sep in rel or (os.altsep and os.altsep in rel):
                    raise TakeError(f"the {what} lies inside a subfolder of the input take "
                                    f"{d} (its cameras' data); write it at the take folder's "
                                    f"top level or elsewhere", path)
                if rel.lower().endswith(FRAME_EXTS):
                    raise TakeError(f"the {what} would be a frame-like file inside the input "
                                    f"take {d}; choose another name", path)


def _kind(mode) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_output(path, *, force: bool = False, protect: "Protected | None" = None,
                 what: str = "output") -> str:
    """Refuse ``path`` as an output file unless it is safe to write (module docstring);
    returns it as given. ``what`` names the output in messages ("output", "report")."""
    if path is None or not os.fspath(path):
        raise TakeError(f"no {what} path given")
    path = os.fspath(path)
    parent = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    if not base or base in (".", ".."):
        raise TakeError(f"the {what} path names a folder, expected a file name", path)
    if not os.path.isdir(parent):
        raise TakeError(f"the {what} folder does not exist", parent)
    try:
        lst = os.lstat(path)
    except FileNotFoundError:
        lst = None
    except OSError as e:
        raise TakeError(f"cannot use the {what} path: {e.strerror or e}", path) from None
    target_real = os.path.join(os.path.realpath(parent), base)
    if protect is not None:
        protect.refuse(target_real, lst, path, what)
    if lst is None:
        return path
    if stat.S_ISLNK(lst.st_mode):
        raise TakeError(f"the {what} is a symbolic link; refusing to write through it (remove "
                        f"the link or choose another path)", path)
    if not stat.S_ISREG(lst.st_mode):
        raise TakeError(f"the {what} is {_kind(lst.st_mode)}, expected a file name", path)
    if not force:
        raise TakeError(f"the {what} exists; use --force to replace it", path)
    return path


def check_distinct(*paths):
    """Refuse two outputs of one run naming the same file (the second would replace the
    first)."""
    seen = {}
    for p in paths:
        if p is None:
            continue
        parent = os.path.realpath(os.path.dirname(os.path.abspath(p)))
        key = os.path.normcase(os.path.join(parent, os.path.basename(p)))
        if key in seen:
            raise TakeError(f"two outputs name the same file ({seen[key]} and {p})", p)
        seen[key] = p


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_output(path, mode: str = "w", *, encoding="utf-8", newline=None,
                  what: str = "output"):
    """``with atomic_output(path) as f: ...``: write ``path`` all or nothing (module
    docstring). ``mode`` "w" (text) or "wb"."""
    path = os.fspath(path)
    parent = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{base[:64]}.", suffix=".part", dir=parent)
    except OSError as e:
        raise TakeError(f"cannot create a temporary file for the {what}: "
                        f"{e.strerror or e}", parent) from None
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, 0o666 & ~_umask())   # mkstemp's 0600 -> what open() would give
        if "b" in mode:
            f = os.fdopen(fd, mode)
        else:
            f = os.fdopen(fd, mode, encoding=encoding, newline=newline)
    except BaseException:
        os.close(fd)
        os.unlink(tmp)
        raise
    try:
        with f:
            yield f
        try:
            lst = os.lstat(path)
        except FileNotFoundError:
            lst = None
        # the output may have changed while we wrote: never replace a link or a folder
        if lst is not None and not stat.S_ISREG(lst.st_mode):
            kind = "a symbolic link" if stat.S_ISLNK(lst.st_mode) else _kind(lst.st_mode)
            raise TakeError(f"the {what} became {kind} while it was written; not replaced",
                            path)
        os.replace(tmp, path)
    except OSError as e:
        _remove(tmp)
        raise TakeError(f"cannot write the {what}: {e.strerror or e}", path) from None
    except BaseException:
        _remove(tmp)
        raise


def _remove(tmp):
    try:
        os.unlink(tmp)
    except OSError:
        pass


def check_output_folder(out_dir, *, force: bool = False, inputs=()) -> str:
    """``simulate -o TAKE_DIR``: the folder is replaced as a whole (with ``force``), so it
    must not be a link, and must not hold a file the run reads (a BVH, a mapping, a face
    image). The rest of the policy (non-empty needs --force, only an earlier take is ever
    replaced) is the simulator's."""
    out_dir = os.fspath(out_dir)
    if os.path.islink(out_dir):
        raise TakeError("the output folder is a symbolic link; refusing to replace it or "
                        "write through it", out_dir)
    real = os.path.realpath(out_dir)
    for p in inputs:
        if not isinstance(p, (str, os.PathLike)) or not os.path.exists(p):
            continue
        rp = os.path.realpath(os.fspath(p))
        if rp == real or rp.startswith(real.rstrip(os.sep) + os.sep):
            raise TakeError(f"the output folder holds an input of this run ({os.fspath(p)}); "
                            f"choose another output folder", out_dir)
    return out_dir
