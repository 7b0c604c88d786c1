"""The import-graph check (``make test`` runs it): no import arrow runs back up the layers
and no import circle exists.

    python -m tools.check_layers [--graph]

``fusion/`` must not import bpy, mathutils, the add-on's ``operators`` or ``ui``; inside it
every module belongs to one layer of ``LAYERS`` and imports only from its own layer or lower
ones. Deferred imports inside functions count like top-level ones (they are the usual way a
cycle gets hidden). Circles between modules are reported even inside one layer. Exit status
1 with one line per offence.
"""
from __future__ import annotations

import ast
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = "fusion"

# Lowest first. A module is in the layer of the longest prefix listed; a module imports
# only from its own layer or a lower one.
LAYERS = (
    # the vocabulary every stage shares
    ("fusion.errors", "fusion.joints", "fusion.take", "fusion.rigid", "fusion.parallel",
     "fusion.blas", "fusion.params", "fusion.bvh", "fusion.fused_csv", "fusion.files",
     "fusion.outpath", "fusion.opencv", "fusion.scene_time"),
    # reading takes and other formats
    ("fusion.readers",),
    # the fusion stages, on the evidence of a read take (cleanup: the robust method's
    # temporal stages on the fused motion)
    ("fusion.result", "fusion.engine", "fusion.cleanup"),
    # what uses a fused result: writing takes, baking maths, grading
    ("fusion.writer", "fusion.armature", "fusion.evaluate", "fusion.retarget",
     "fusion.bvh_axes", "fusion.keyreduce"),
    # the simulator (writes takes, grades them)
    ("fusion.sim",),
    # the command line
    ("fusion.cli", "fusion.cli_fuse", "fusion.cli_inspect", "fusion.__main__", "fusion"),
)
FORBIDDEN = ("bpy", "mathutils", "operators", "ui", "bl_ext")


def module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: pathlib.Path):
    """(line, imported module, relative?) for every import in the file, relative ones
    resolved."""
    mod = module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, False
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # "from . import x" may name a submodule: count the submodule when it exists
            for a in node.names:
                sub = f"{target}.{a.name}"
                yield node.lineno, (sub if _exists(sub) else target), bool(node.level)


def _exists(mod: str) -> bool:
    p = ROOT.joinpath(*mod.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def layer_of(mod: str) -> int:
    best, layer = -1, None
    for k, names in enumerate(LAYERS):
        for n in names:
            if (mod == n or mod.startswith(n + ".")) and len(n) > best:
                best, layer = len(n), k
    if layer is None:
        raise SystemExit(f"check_layers: {mod} is in no layer; add it to LAYERS")
    return layer


def graph() -> dict:
    """module -> {imported module: first line}."""
    return {m: {t: line for line, t, _ in reversed(list(imports(p)))}
            for m, p in _modules()}


def _modules():
    for path in sorted((ROOT / PACKAGE).rglob("*.py")):
        yield module_name(path), path


def absolute_imports() -> list:
    """fusion imports itself relatively only (it runs as ``bl_ext....fusion`` in Blender)."""
    out = []
    for mod, path in _modules():
        for line, target, rel in imports(path):
            if not rel and target.split(".")[0] == PACKAGE:
                out.append(f"{mod.replace('.', '/')}:{line}: absolute import of {target} "
                           "(use a relative import inside fusion)")
    return out


def _cycles(g: dict) -> list:
    """Every strongly connected component of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g.get(v, {}):
            if w not in g:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in g:
        if v not in index:
            visit(v)
    return out


def _package_edge(src: str, dst: str) -> bool:
    """A module importing its own package's __init__ (or a parent's) is not an arrow: the
    package is being initialised anyway."""
    return src.startswith(dst + ".")


def check(g: "dict | None" = None) -> list:
    """Every offence as a line of text (empty: the graph is clean)."""
    g = graph() if g is None else g
    problems = []
    for src, edges in g.items():
        path = src.replace(".", "/")
        for dst, line in edges.items():
            top = dst.split(".")[0]
            if top in FORBIDDEN:
                problems.append(f"{path}:{line}: imports {dst} (fusion must not import "
                                f"Blender or the add-on)")
                continue
            if top != PACKAGE or _package_edge(src, dst):
                continue
            if layer_of(dst) > layer_of(src):
                problems.append(f"{path}:{line}: {src} (layer {layer_of(src)}) imports "
                                f"{dst} (layer {layer_of(dst)}): the arrow runs back up")
    inner = {s: {d: v for d, v in e.items() if not _package_edge(s, d)} for s, e in g.items()}
    for comp in _cycles(inner):
        problems.append("import circle: " + " <-> ".join(comp))
    return problems


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--graph" in argv:
        for src, edges in sorted(graph().items()):
            inner = sorted(d for d in edges if d.split(".")[0] == PACKAGE)
            print(f"{src} [{layer_of(src)}] -> {', '.join(inner)}")
    problems = check() + absolute_imports()
    for p in problems:
        print(p)
    if problems:
        print(f"check_layers: {len(problems)} problem(s)")
        return 1
    print(f"check_layers: {len(graph())} modules in {len(LAYERS)} layers, no arrow back up, "
          "no circle")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
