"""The function-length check (``make test`` runs it): no function in ``fusion/``,
``operators/`` or ``ui/`` is longer than ``MAX_LINES`` lines unless its docstring says why.

    python -m tools.check_functions [--list]

A long function passes when its docstring has a line starting with ``Why long:`` followed by
the reason (e.g. "Why long: one pass over the frames; split, it would copy the take").
``--list`` prints every function over the limit, excused or not. Exit status 1 with one
line per offence.
"""
from __future__ import annotations

import ast
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
FOLDERS = ("fusion", "operators", "ui")
MAX_LINES = 100
REASON = re.compile(r"^\s*Why long:\s*\S", re.IGNORECASE | re.MULTILINE)


def long_functions(folders=FOLDERS, root=ROOT, max_lines=MAX_LINES):
    """[(path:line, qualified name, lines, excused)] of every function over max_lines."""
    out = []
    for folder in folders:
        for path in sorted((root / folder).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
            out += _walk(tree, path.relative_to(root).as_posix(), "", max_lines)
    return out


def _walk(node, where, prefix, max_lines):
    out = []
    for child in ast.iter_child_nodes(node):
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            name = f"{prefix}{child.name}"
            if not isinstance(child, ast.ClassDef):
                n = child.end_lineno - child.lineno + 1
                if n > max_lines:
                    doc = ast.get_docstring(child) or ""
                    out.append((f"{where}:{child.lineno}", name, n, bool(REASON.search(doc))))
            out += _walk(child, where, name + ".", max_lines)
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    found = long_functions()
    bad = [f for f in found if not f[3]]
    for where, name, n, excused in (found if "--list" in argv else bad):
        note = "excused by its docstring" if excused else \
            f"over {MAX_LINES} lines: split it, or give the reason ('Why long: ...') in its docstring"
        print(f"{where}: {name} is {n} lines, {note}")
    if bad:
        print(f"check_functions: {len(bad)} function(s) too long")
        return 1
    print(f"check_functions: no function over {MAX_LINES} lines without a reason "
          f"({len(found)} excused)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
