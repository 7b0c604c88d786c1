"""Headless batch: import, fuse and bake takes, save a .blend plus BVH and FBX per take.

    blender -b --factory-startup --python-exit-code 1 --python tools/batch.py -- TAKE... --out DIR
    python tools/batch.py TAKE... --out DIR              (a Python with the bpy module)
    python tools/batch.py TAKE... --out DIR --retarget hero.blend --export fbx,bvh --report

``--retarget CHARACTER.blend`` appends the character's armature (``--character NAME`` when
the file has several) and retargets the fused motion onto it (Retarget to Character, bone
map detected); the exports are then the character's new action. ``--export`` picks the
formats (default fbx,bvh; ``none`` for the .blend only), written with the add-on's Export
Motion settings (baked keys, no leaf bones, the take's range and fps, BVH Y up in
``--bvh-unit``). ``--sensors a,b`` and ``--preset NAME`` go to the import, ``--overrides
FILE`` (a JSON list of {first, last, sensor, mode, joints}, take frames) is applied as the
panel's override rules with a Re-fuse, ``--report`` writes DIR/<take>.report.json.

A TAKE is a take.json or take folder, or several NTU .skeleton / Azure .json files joined
with commas (``a.skeleton,b.skeleton``: one take seen by several cameras). Per take it runs
the add-on's File > Import operator (``import_scene.multikinect_fused``) in an emptied file,
then writes ``DIR/<take>.blend``, ``DIR/<take>.bvh`` (Blender's io_anim_bvh exporter) and
``DIR/<take>.fbx`` (io_scene_fbx), and prints one summary line::

    OK   walk  4 sensors  200 frames  fuse+bake 1.9 s  -> out/walk.blend .bvh .fbx
    FAIL bad/take.json: <the reader's message>

A take fused with a sensor refused or unreachable by the registration still counts as done;
its line names those sensors (``not registered: cam3``). ``--registration take|frame`` and
``--registration-frames all|faced`` choose the registration (docs/method.md, 3).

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
    if getattr(args, "sensors", None):
        kw["sensors"] = args.sensors
    if getattr(args, "preset", None):
        kw["preset"] = args.preset
    if args.sigma is not None:
        kw["sigma"] = args.sigma
    if args.rho is not None:
        kw["rho"] = args.rho
    for name in ("registration", "registration_frames"):
        if getattr(args, name, None):
            kw[name] = getattr(args, name)
    try:
        if len(paths) == 1:
            res = bpy.ops.import_scene.multikinect_fused(filepath=paths[0], **kw)
        else:
            res = bpy.ops.import_scene.multikinect_fused(
                directory=os.path.dirname(paths[0]),
                files=[{"name": os.path.basename(p)} for p in paths], **kw)
    except TypeError as e:                # an option value the operator does not take
        return False, f"FAIL {spec}: {str(e).strip().splitlines()[0]}"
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
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    return run_take_extras(bpy, spec, ob, name, out, args, t_import)


def _append_character(bpy, path: str, name=None):
    """Append the armature(s) of ``path`` (and their children) into the scene; the one named
    ``name`` (or the only / first armature) is returned."""
    path = os.path.abspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such character file")
    with bpy.data.libraries.load(path, link=False) as (src, dst):
        dst.objects = list(src.objects)
    obs = [o for o in dst.objects if o is not None]
    for o in obs:
        bpy.context.scene.collection.objects.link(o)
    arms = [o for o in obs if o.type == 'ARMATURE']
    if name:
        arms = [o for o in arms if o.name == name]
    if not arms:
        raise ValueError(f"{path}: no armature" + (f" named {name!r}" if name else ""))
    return arms[0]


def _apply_overrides(bpy, ob, path):
    """The JSON rules of ``path`` as the panel's override rules, then a Re-fuse."""
    import json
    with open(path, encoding="utf-8") as f:
        rules = json.load(f)
    if not isinstance(rules, list):
        raise ValueError(f"{path}: expected a JSON list of override rules")
    s = ob.skeleton_fusion
    s.overrides.clear()
    for k, r in enumerate(rules):
        if not isinstance(r, dict) or "sensor" not in r or "first" not in r:
            raise ValueError(f"{path}: rule {k + 1} needs at least 'first' and 'sensor'")
        it = s.overrides.add()
        it.first = int(r["first"]) + s.frame_start
        it.last = int(r.get("last", r["first"])) + s.frame_start
        it.sensor = str(r["sensor"])
        it.mode = str(r.get("mode", "force"))
        joints = r.get("joints", "all")
        if joints == "all":
            it.scope = 'ALL'
        elif isinstance(joints, str) and joints in ("torso", "head", "left_arm", "right_arm",
                                                     "left_leg", "right_leg"):
            it.scope, it.group = 'GROUP', joints
        elif isinstance(joints, str):
            it.scope, it.joint = 'JOINT', joints
        else:
            it.scope, it.joint = 'LIST', ",".join(joints)
    bpy.context.view_layer.objects.active = ob
    res = bpy.ops.skeleton_fusion.refuse()
    if res != {'FINISHED'}:
        raise RuntimeError(f"Re-fuse with the overrides returned {res}")
    return len(rules)


def run_take_extras(bpy, spec, ob, name, out, args, t_import):
    """The take after import with overrides, retarget, chosen exports and a report."""
    import json
    s = ob.skeleton_fusion
    pkg = addon(bpy)
    RT = importlib.import_module(pkg.__name__ + ".operators.retarget")
    formats = [f.strip().lower() for f in (args.export or "fbx,bvh").split(",") if f.strip()]
    formats = [] if formats == ["none"] else formats
    bad = [f for f in formats if f not in ("fbx", "bvh")]
    if bad:
        return False, f"FAIL {spec}: unknown export format(s) {', '.join(bad)} (fbx, bvh, none)"
    report = {"take": s.take_name, "sensors": [x.name for x in s.sensors if x.use],
              "frames": s.n_frames, "fps": s.fps, "import_seconds": round(t_import, 3),
              "exports": {}}
    try:
        if args.overrides:
            report["overrides"] = _apply_overrides(bpy, ob, args.overrides)
        target = ob
        if args.retarget:
            t0 = time.perf_counter()
            ch = _append_character(bpy, args.retarget, args.character)
            res = bpy.ops.skeleton_fusion.retarget(source=ob.name, target=ch.name)
            if res != {'FINISHED'}:
                raise RuntimeError(f"retarget returned {res}")
            act = ch.animation_data.action
            report["retarget"] = {"character": ch.name, "file": os.path.abspath(args.retarget),
                                  "action": act.name, "rig": act.get("sf_retarget_rig"),
                                  "scale": act.get("sf_retarget_scale"),
                                  "seconds": round(time.perf_counter() - t0, 3)}
            target = ch
        written = []
        for fmt in formats:
            path = out / f"{name}.{fmt}"
            RT.export_motion(bpy.context, target, str(path), fmt.upper(), args.bvh_unit)
            report["exports"][fmt] = str(path)
            written.append("." + fmt)
        blend = out / f"{name}.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False)
        if args.report:
            SES = importlib.import_module(pkg.__name__ + ".operators.session")
            eng = importlib.import_module(pkg.__name__ + ".fusion.engine")
            entry = SES.cached(ob)
            if entry is not None:
                report["fusion"] = eng.build_report(entry["result"])
            rp = out / f"{name}.report.json"
            rp.write_text(json.dumps(report, indent=1, default=str))
            written.append(".report.json")
    except (RuntimeError, OSError, ValueError) as e:
        return False, f"FAIL {spec}: {str(e).strip().splitlines()[0]}"
    except Exception as e:
        if type(e).__name__ != "TakeError":
            raise
        return False, f"FAIL {spec}: {e}"
    extra = f"  retarget {report['retarget']['character']}" if args.retarget else ""
    refused = [x.name for x in s.sensors if x.reg_state in ("refused", "unreachable")]
    note = f"  not registered: {', '.join(refused)}" if refused else ""
    return True, (f"OK   {s.take_name}  {len(s.sensors)} sensors{note}  {s.n_frames} frames  "
                  f"fuse+bake {t_import:.1f} s{extra}  -> {out / name}.blend "
                  + " ".join(written))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="tools/batch.py", description=__doc__.splitlines()[0])
    p.add_argument("takes", nargs="+", help="take.json / folder, or comma-joined NTU/Azure files")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--method", default="robust", choices=("robust", "paper", "average"),
                   help="fusion method (default robust)")
    p.add_argument("--sigma", type=float, default=None)
    p.add_argument("--rho", type=float, default=None)
    p.add_argument("--registration", default=None, choices=("take", "frame"),
                   help="one transform per sensor for the take (default) or per frame")
    p.add_argument("--registration-frames", dest="registration_frames", default=None,
                   choices=("all", "faced"), help="register from every tracked frame with "
                   "both label hypotheses (all, default) or from face-gated frames only")
    p.add_argument("--rigid", action="store_true",
                   help="no per-bone location residuals (rotations + root location only)")
    p.add_argument("--sensors", default=None, help="comma-separated sensors to fuse (default all)")
    p.add_argument("--preset", default=None,
                   help="parameter preset of the import (fusion.params.PRESETS, e.g. boxing)")
    p.add_argument("--overrides", default=None, metavar="FILE",
                   help="JSON list of override rules applied with a Re-fuse")
    p.add_argument("--retarget", default=None, metavar="CHARACTER.blend",
                   help="retarget the fused motion onto the armature in this .blend")
    p.add_argument("--character", default=None, help="armature name in --retarget's file")
    p.add_argument("--export", default=None,
                   help="formats to write: fbx,bvh (default), fbx, bvh or none")
    p.add_argument("--bvh-unit", default="M", choices=("M", "CM", "MM"), help="BVH length unit")
    p.add_argument("--report", action="store_true", help="write DIR/<take>.report.json")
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
