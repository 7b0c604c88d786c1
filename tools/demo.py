"""`make demo`: import a sample take into headless Blender through the installed extension.

    python tools/demo.py [--zip dist/skeleton_fusion-0.1.0.zip] [--out demo/out] [TAKE ...]

With a Python that has the ``bpy`` module (.venv/5.0). Writes a small sample take with
tools/make_sample.py (unless TAKE paths are given: a take.json, NTU .skeleton files, ...),
installs the extension zip with Blender's own installer into a throw-away user folder (your
Blender configuration is not touched), runs File > Import > Multi-Kinect Take on it, saves
``demo/out/demo.blend`` and prints a summary. Open the .blend in Blender and press play.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tools"), str(ROOT / "tests" / "blender")]
import make_sample  # noqa: E402
import scenarios  # noqa: E402  (isolate + install: the same code path the tests use)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("takes", nargs="*", help="take(s) to import instead of the sample")
    p.add_argument("--zip", default=str(ROOT / "dist" / "skeleton_fusion-0.1.0.zip"))
    p.add_argument("--out", default=str(ROOT / "demo" / "out"))
    p.add_argument("--frames", type=int, default=90, help="sample take length")
    a = p.parse_args(argv)
    out = pathlib.Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    zip_path = pathlib.Path(a.zip)
    if not zip_path.is_file():
        print(f"demo: {zip_path} not found; run `make extension` first", file=sys.stderr)
        return 1
    t0 = time.perf_counter()
    if a.takes:
        takes = [os.path.abspath(t) for t in a.takes]
        what = ", ".join(os.path.basename(t) for t in takes)
    else:
        take_json = make_sample.make_sample(out / "sample_take", frames=a.frames, cameras=3)
        takes = [str(take_json)]
        what = f"generated sample take {take_json.parent} (3 cameras, {a.frames} frames)"
    print(f"demo: {what}")

    with tempfile.TemporaryDirectory(prefix="skeleton_fusion_demo_") as tmp:
        scenarios.isolate(tmp)
        import bpy
        print(f"demo: Blender {bpy.app.version_string} (bpy module), installing {zip_path.name}")
        scenarios.install(zip_path)
        cube = bpy.data.objects.get("Cube")
        if cube is not None:  # the factory scene's cube is in the way
            bpy.data.objects.remove(cube)
        t1 = time.perf_counter()
        if len(takes) == 1:
            res = bpy.ops.import_scene.multikinect_take(filepath=takes[0])
        else:
            res = bpy.ops.import_scene.multikinect_take(
                directory=os.path.dirname(takes[0]),
                files=[{"name": os.path.basename(t)} for t in takes])
        t_import = time.perf_counter() - t1
        if res != {'FINISHED'}:
            print(f"demo: import failed: {res}", file=sys.stderr)
            return 1
        top = bpy.context.scene.collection.children[-1]
        blend = out / "demo.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False)
        scene = bpy.context.scene
        n_obj = sum(len(c.objects) for c in top.children)
        n_keys = sum(len(fc.keyframe_points) for act in bpy.data.actions
                     for fc in _fcurves(act))
        print(f"demo: collection {top.name!r}: {len(top.children)} cameras, {n_obj} objects, "
              f"{len(bpy.data.actions)} actions, {n_keys} keys; frames "
              f"{scene.frame_start}-{scene.frame_end} at {scene.render.fps / scene.render.fps_base:g} fps")
        print(f"demo: import {t_import:.2f} s, total {time.perf_counter() - t0:.1f} s")
        print(f"demo: saved {blend}")
    return 0


def _fcurves(action):
    compat = sys.modules[f"{scenarios.PKG}.operators.compat"]
    return compat.action_fcurves(action)


if __name__ == "__main__":
    sys.exit(main())
