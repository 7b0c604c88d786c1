"""Reading files that may be hostile: only regular files, sizes known before reading,
reads bounded (used by every reader, and by fused_csv)."""
from __future__ import annotations

import os
import stat

from .errors import TakeError

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


def _kind(mode) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def check_regular(path: str, what: str, missing: "str | None" = None) -> os.stat_result:
    """stat ``path`` (links followed) and refuse anything but a regular file: reading a FIFO
    blocks forever and /dev/zero never ends. ``missing``: the message for a missing file."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise TakeError(missing or f"{what} is missing", path) from None
    except OSError as e:
        raise TakeError(f"cannot read {what}: {e.strerror or e}", path) from None
    if not stat.S_ISREG(st.st_mode):
        raise TakeError(f"{what} is {_kind(st.st_mode)}, expected a regular file", path)
    return st


_O_READ = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0) \
    | getattr(os, "O_CLOEXEC", 0)


def open_regular(path: str, what: str, limit: "int | None" = None, missing=None):
    """Open a regular file for reading (binary), refusing anything else *on the opened
    descriptor*, so a file swapped for a FIFO between a check and the open cannot block us:
    O_NONBLOCK makes the open itself return at once on a FIFO (it changes nothing for a
    regular file). ``limit``: refuse files larger than this many bytes."""
    check_regular(path, what, missing)        # the clear message in the common case
    try:
        fd = os.open(path, _O_READ)
    except FileNotFoundError:
        raise TakeError(missing or f"{what} is missing", path) from None
    except OSError as e:
        raise TakeError(f"cannot read {what}: {e.strerror or e}", path) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise TakeError(f"{what} is {_kind(st.st_mode)}, expected a regular file", path)
        if limit is not None and st.st_size > limit:
            raise TakeError(f"{what} is {st.st_size} bytes, more than the {limit} bytes we "
                            f"accept", path)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_upto(f, limit: int) -> bytes:
    """At most ``limit`` + 1 bytes of an open file. Sized by the file, not by the limit:
    ``f.read(limit + 1)`` allocates its whole argument up front (1 GiB of address space
    for every small JSON file); a file growing while it is read is read on in 1 MB steps."""
    try:
        size = os.fstat(f.fileno()).st_size
    except OSError:
        size = 0
    data = f.read(min(size, limit) + 1)
    if len(data) <= size or len(data) > limit:
        return data                   # the usual case: the whole file, one copy
    buf = bytearray(data)
    del data
    while len(buf) <= limit:
        more = f.read(min(1 << 20, limit + 1 - len(buf)))
        if not more:
            break
        buf += more
    return bytes(buf)


def read_limited(path: str, limit: int, what: str, missing=None) -> bytes:
    """The whole file, refusing it (before reading) when larger than ``limit`` bytes or not
    a regular file; the read itself stops at ``limit`` + 1 bytes whatever the file says."""
    f = open_regular(path, what, limit, missing)
    try:
        with f:
            data = read_upto(f, limit)
    except OSError as e:
        raise TakeError(f"cannot read {what}: {e.strerror or e}", path) from None
    if len(data) > limit:
        raise TakeError(f"{what} is more than the {limit} bytes we accept", path)
    return data
