"""The one error type of the engine.

Every bad input (a corrupt file, a missing stream, NaN, a wrong joint name, a hostile path)
ends as a :class:`TakeError` whose message names the file, where in it, what is wrong and
what was expected. Callers (the CLI, the Blender operators) show ``str(err)`` and nothing else.
"""
from __future__ import annotations

import os


class TakeError(Exception):
    """Bad input, with a message a user can act on.

    ``path`` is the file (or folder) at fault, ``where`` a line / frame / key inside it.
    """

    def __init__(self, message: str, path: "str | os.PathLike | None" = None,
                 where: "str | None" = None):
        self.path = os.fspath(path) if path is not None else None
        self.where = where
        self.detail = message
        parts = []
        if self.path:
            parts.append(self.path)
        if where:
            parts.append(where)
        prefix = ": ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class Cancelled(Exception):
    """Raised when a ``cancel()`` callback asked a long run to stop. Not an input error."""
