"""Retarget benchmark (issue 11), with the bpy module (.venv/5.0/bin/python bench/bench_retarget.py):

Retarget 9,000 frames (5 minutes at 30 fps) of a fused armature onto a Rigify rig generated
from Rigify's human metarig, with the Retarget to Character code (operators/retarget.py:
read the source keys, solve in numpy against the rig's evaluation, write one new action
through operators/compat), against our bake of the same frames (fusion.armature.bake +
building the armature + writing its keys, as bench_bake.py times it). Target: retarget
under 2x the bake. Also records the limb-direction error of the deform bones against the
source on 30 frames spread over the take (Blender's own evaluation, constraints and all).

The motion is the simulator's walk360 (fusion.sim.motion, seed 0) as Kinect v1 joints plus
4 mm of tracking noise. Prints the figures and writes bench/results/retarget.json. Set
BENCH_RETARGET_FRAMES to change 9000.
"""
import json
import os
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tools")]

FRAMES = int(os.environ.get("BENCH_RETARGET_FRAMES", "9000"))


def best_of(n, fn):
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out), out


def main():
    import bpy
    import addon_utils
    import batch
    pkg = batch.addon(bpy)
    import importlib
    mod = lambda n: importlib.import_module(f"{pkg.__name__}.{n}")   # noqa: E731
    B, RTo = mod("operators.bake"), mod("operators.retarget")
    A, RT = mod("fusion.armature"), mod("fusion.retarget")
    js = mod("fusion.joints").KINECT_V1
    motion = mod("fusion.sim.motion")
    mot = motion.builtin("walk360", (FRAMES - 1) / 30.0 + 0.01, fps=30.0, seed=0)
    pos = mot.joints(js)[:FRAMES]
    pos = pos + np.random.default_rng(0).normal(scale=0.004, size=pos.shape)
    res = {"frames": FRAMES, "blender": bpy.app.version_string, "motion": "walk360 seed 0"}

    col = bpy.data.collections.new("bench")
    bpy.context.scene.collection.children.link(col)

    def bake():
        for o in [o for o in bpy.data.objects if o.name.startswith("bench.Fused")]:
            bpy.data.objects.remove(o)
        b = A.bake(pos, js)
        ob = B.build_armature(bpy.context, col, "bench.Fused", b.rig)
        B.write_action(ob, b, "bench", 1)
        bake.ob = ob
    t_bake, runs = best_of(3, bake)
    res["bake_s"] = round(t_bake, 4)
    res["bake_runs_s"] = [round(x, 4) for x in runs]
    src = bake.ob

    addon_utils.enable("rigify", default_set=True)
    t = time.perf_counter()
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    rig = bpy.context.view_layer.objects.active
    res["rigify_generate_s"] = round(time.perf_counter() - t, 2)
    res["rigify_bones"] = len(rig.data.bones)

    def retarget():
        retarget.action, retarget.res = RTo.retarget_objects(bpy.context, src.name, rig.name)
    t_rt, runs = best_of(3, retarget)
    res["retarget_s"] = round(t_rt, 4)
    res["retarget_runs_s"] = [round(x, 4) for x in runs]
    res["ratio_retarget_over_bake"] = round(t_rt / t_bake, 3)
    res["target_ratio"] = 2.0
    res["retarget_scale"] = round(retarget.res.scale, 4)
    res["warnings"] = retarget.res.warnings

    # directions on 30 frames, as Blender evaluates the deform bones
    sc = bpy.context.scene
    frames = np.unique(np.linspace(1, FRAMES, 30).astype(int))
    names_s = [b.name for b in src.data.bones]
    _k, smap = RT.detect_map(names_s)
    deform = RT._apply_table(RT._RIGIFY_DEF, [b.name for b in rig.data.bones])

    def lm(ob, m):
        names = [b.name for b in ob.data.bones]
        idx = {n: i for i, n in enumerate(names)}
        par = [idx[b.parent.name] if b.parent else -1 for b in ob.data.bones]
        segs = RT.chains(m, names, par)
        H = np.zeros((len(frames), len(names), 3))
        Tl = np.zeros_like(H)
        for i, f in enumerate(frames):
            sc.frame_set(int(f))
            for bi in {b for v in segs.values() for b in v}:
                pb = ob.pose.bones[names[bi]]
                H[i, bi] = tuple(ob.matrix_world @ pb.head)
                Tl[i, bi] = tuple(ob.matrix_world @ pb.tail)
        return RT.landmarks(H, Tl, segs)
    err = RT.angle_errors(RT.segment_directions(lm(rig, deform)), RT.segment_directions(lm(src, smap)))
    res["direction_error_deg"] = {k: [round(float(np.median(v)), 2), round(float(np.percentile(v, 95)), 2)]
                                  for k, v in err.items()}
    print(f"bake {len(js)} joints x {FRAMES} frames: {t_bake:.3f} s")
    print(f"retarget onto Rigify ({len(rig.data.bones)} bones) x {FRAMES} frames: {t_rt:.3f} s "
          f"(runs {', '.join(f'{x:.3f}' for x in runs)})")
    print(f"ratio retarget / bake: {t_rt / t_bake:.3f} (target < 2)")
    print("limb directions, deform bones vs source (median, 95th pct, deg):",
          res["direction_error_deg"])
    (ROOT / "bench" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "bench" / "results" / "retarget.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
