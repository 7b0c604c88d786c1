"""Headless batch: import, fuse and bake takes, save a .blend plus BVH and FBX per take.

    blender -b --factory-startup --python-exit-code 1 --python tools/batch.py -- TAKE... --out DIR
    python tools/batch.py TAKE... --out DIR              (a Python with the bpy module)

A TAKE is a take.json or take folder, or several NTU .skeleton / Azure .json files joined
with commas (``a.skeleton,b.skeleton``: one take seen by several cameras). Per take it runs
the add-on's File > Import operator (``import_scene.multikinect_fused``) in an emptied file,
then writes ``DIR/<take>.blend``, ``DIR/<take>.bvh`` (Blender's io_anim_bvh exporter) and
``DIR/<take>.fbx`` (io_scene_fbx), and prints one summary line::

    OK   walk  4 sensors  200 frames  fuse+bake 1.9 s  -> out/walk.blend .bvh .fbx
    FAIL bad/take.json: <the reader's message>

The exit status is 1 when any take failed. The add-on is used as installed and enabled in
this Blender when it is; otherwise it is loaded from this source tree (then OpenCV must be
importable for takes with colour frames).
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
SOURCE_PKG = "skeleton_fusion_src"


def _argv():
    argv = sys.argv
    if "--" in argv:                        # inside a Blender binary: our args follow --
        return argv[argv.index("--") + 1:]
    return argv[1:]


def addon(bpy):
    """The add-on's package: the enabled extension, else this source tree registered now."""
    for name in bpy.context.preferences.addons.keys():
        if name.endswith("skeleton_fusion"):
            return importlib.import_module(name)
    if SOURCE_PKG in sys.modules:
        return sys.modules[SOURCE_PKG]
    spec = importlib.util.spec_from_file_location(
        SOURCE_PKG, ROOT / "__init__.py", submodule_search_locations=[str(ROOT)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[SOURCE_PKG] = mod
    spec.loader.exec_module(mod)
    mod.register()
    return mod


def _enable_exporters():
    import addon_utils
    for m in ("io_anim_bvh", "io_scene_fbx"):
        addon_utils.enable(m, default_set=False)


def _empty_file(bpy):
    """Remove every object and data block a previous take (or the startup file) left."""
    kinds = ("objects", "armatures", "actions", "cameras", "meshes", "collections",
             "materials", "lights")
    ids = [i for k in kinds for i in getattr(bpy.data, k)]
    if ids:
        bpy.data.batch_remove(ids)
    bpy.context.scene.timeline_markers.clear()
    # an import only grows the range: start each take's file from a one-frame range
    bpy.context.scene.frame_start = bpy.context.scene.frame_end = 1


def run_take(bpy, spec: str, out: pathlib.Path, args) -> tuple:
    """(ok, summary line) for one take."""
    paths = [os.path.abspath(p) for p in spec.split(",") if p]
    t0 = time.perf_counter()
    _empty_file(bpy)
    # each take gets a file of its own: run it at the take's rate (no resampling)
    kw = dict(method=args.method, residuals=not args.rigid, scene_rate='TAKE')
    if args.sigma is not None:
        kw["sigma"] = args.sigma
    if args.rho is not None:
        kw["rho"] = args.rho
    try:
        if len(paths) == 1:
            res = bpy.ops.import_scene.multikinect_fused(filepath=paths[0], **kw)
        else:
            res = bpy.ops.import_scene.multikinect_fused(
                directory=os.path.dirname(paths[0]),
                files=[{"name": os.path.basename(p)} for p in paths], **kw)
    except RuntimeError as e:             # background Blender raises the operator's report
        msg = str(e).strip().splitlines()[0].removeprefix("Error: ")
        # the reader's message already starts with the file's path
        return False, f"FAIL {msg}" if msg.startswith(paths[0]) else f"FAIL {spec}: {msg}"
    if res != {'FINISHED'}:
        return False, f"FAIL {spec}: import returned {res}"
    t_import = time.perf_counter() - t0
    ob = bpy.context.view_layer.objects.active
    s = ob.skeleton_fusion
    name = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in s.take_name) or "take"
    blend, bvh, fbx = (out / f"{name}{ext}" for ext in (".blend", ".bvh", ".fbx"))
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    sc = bpy.context.scene
    try:
        bpy.ops.export_anim.bvh(filepath=str(bvh), frame_start=s.frame_start,
                                frame_end=s.frame_start + s.n_frames_scene - 1,
                                rotate_mode='NATIVE',
                                root_transform_only=False)
        bpy.ops.export_scene.fbx(filepath=str(fbx), use_selection=True,
                                 object_types={'ARMATURE'}, add_leaf_bones=False,
                                 bake_anim=True, bake_anim_use_all_actions=False,
                                 bake_anim_use_nla_strips=False)
        bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False)
    except (RuntimeError, OSError) as e:
        return False, f"FAIL {spec}: export failed: {str(e).strip().splitlines()[0]}"
    return True, (f"OK   {s.take_name}  {len(s.sensors)} sensors  {s.n_frames} frames  "
                  f"fuse+bake {t_import:.1f} s  -> {blend.with_suffix('')}.blend .bvh .fbx")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="tools/batch.py", description=__doc__.splitlines()[0])
    p.add_argument("takes", nargs="+", help="take.json / folder, or comma-joined NTU/Azure files")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--method", default="paper", choices=("paper", "average"))
    p.add_argument("--sigma", type=float, default=None)
    p.add_argument("--rho", type=float, default=None)
    p.add_argument("--rigid", action="store_true",
                   help="no per-bone location residuals (rotations + root location only)")
    a = p.parse_args(_argv() if argv is None else argv)
    out = pathlib.Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    import bpy
    addon(bpy)
    _enable_exporters()
    failed = 0
    for spec in a.takes:
        try:
            ok, line = run_take(bpy, spec, out, a)
        except Exception as e:              # a bug, not bad input: still finish the batch
            ok, line = False, f"FAIL {spec}: internal error {type(e).__name__}: {e}"
        print(line, flush=True)
        failed += not ok
    print(f"batch: {len(a.takes) - failed} of {len(a.takes)} takes done, {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    # inside Blender, --python-exit-code 1 turns the SystemExit of a failed batch into 1
    sys.exit(main())
