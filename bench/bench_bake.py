"""Baking benchmark, with the bpy module (.venv/4.5/bin/python bench/bench_bake.py):

1. Bake 20 joints x 9,000 frames (5 minutes at 30 fps) onto an armature: the numpy rig and
   rotations (fusion.armature.bake) plus building the armature and writing the keys through
   operators/compat (keyframe_points.add + foreach_set). The same motion is exported as BVH
   with Blender's exporter and imported back with Blender's own importer
   (bpy.ops.import_anim.bvh, io_anim_bvh); figure: our time / the importer's (target <= 0.5).
2. Re-fuse + re-bake of a 200-frame, 4-sensor simulated take with depth and colour: the
   fusion from the cached evidence (fusion.engine.refuse, no image decoded) and the re-bake
   of the armature's action (operators.session.refuse_armature, the Re-fuse button's code).

Prints the figures and writes bench/results/bake.json. Set BENCH_BAKE_FRAMES to change 9000.
"""
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tools")]

FRAMES = int(os.environ.get("BENCH_BAKE_FRAMES", "9000"))


def motion(js, T, rng):
    """A smooth, non-trivial motion of the kinect_v1 rig (Kinect world, y up), walking."""
    from fusion import armature as A
    J = len(js)
    lengths = np.array([0.0 if p < 0 else 0.12 + 0.2 * rng.random() for p in js.parents])
    rig = A.build_rig(js, lengths)
    t = np.arange(T) / 30.0
    axis = rng.normal(size=(1, J, 3))
    freq = 0.3 + rng.random((1, J, 1))
    ang = 0.5 * np.sin(2 * np.pi * freq * t[:, None, None]) * axis
    th = np.linalg.norm(ang, axis=-1, keepdims=True)
    q = np.concatenate([np.cos(th / 2), np.sin(th / 2) * ang / np.maximum(th, 1e-12)], -1)
    loc = np.zeros((T, J, 3))
    loc[:, 0, 0] = 1.5 * np.sin(2 * np.pi * t / 20.0)
    loc[:, 0, 1] = 1.5 * np.cos(2 * np.pi * t / 20.0)
    heads = A.forward_kinematics(rig, q, loc)[..., :3, 3]
    kin = heads @ A.KINECT_TO_BLENDER + [0.0, -0.9, 2.5]
    return kin + rng.normal(scale=0.004, size=kin.shape)        # tracking noise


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
    pkg = batch.addon(bpy)                     # the add-on from this source tree
    import importlib
    mod = lambda n: importlib.import_module(f"{pkg.__name__}.{n}")   # noqa: E731
    B, IF, RF = mod("operators.bake"), mod("operators.import_fused"), mod("operators.session")
    A = mod("fusion.armature")
    js = mod("fusion.joints").KINECT_V1
    addon_utils.enable("io_anim_bvh", default_set=False)
    rng = np.random.default_rng(0)
    pos = motion(js, FRAMES, rng)
    res = {"frames": FRAMES, "joints": len(js), "blender": bpy.app.version_string}

    def clean():
        ids = [i for k in ("objects", "armatures", "actions", "collections")
               for i in getattr(bpy.data, k)]
        if ids:
            bpy.data.batch_remove(ids)

    def ours():
        clean()
        t = time.perf_counter()
        b = A.bake(pos, js)
        t_np = time.perf_counter() - t
        col = bpy.data.collections.new("bench")
        bpy.context.scene.collection.children.link(col)
        ob = B.build_armature(bpy.context, col, "bench.Fused", b.rig)
        t1 = time.perf_counter()
        B.write_action(ob, b, "bench", 1)
        ours.parts = dict(numpy_s=t_np, armature_s=t1 - t - t_np,
                          keys_s=time.perf_counter() - t1)
        ours.ob, ours.b = ob, b

    t_ours, runs = best_of(3, ours)
    res["ours_s"] = round(t_ours, 4)
    res["ours_runs_s"] = [round(x, 4) for x in runs]
    res["ours_parts_s"] = {k: round(v, 4) for k, v in ours.parts.items()}
    # faithfulness of the benchmark bake (Blender's evaluation vs the targets)
    ob, b = ours.ob, ours.b
    sc = bpy.context.scene
    err = 0.0
    for f in (0, FRAMES // 3, FRAMES - 1):
        sc.frame_set(1 + f)
        for j, n in enumerate(js.names):
            h = np.array(ob.matrix_world @ ob.pose.bones[n].head)
            err = max(err, float(np.abs(h - b.targets[f, j]).max()))
    res["bake_max_head_error_mm"] = round(1000 * err, 5)

    # the same motion as BVH, through Blender's own exporter, then its importer (timed)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_bake_"))
    bvh = tmp / "motion.bvh"
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    sc.frame_start, sc.frame_end = 1, FRAMES
    bpy.ops.export_anim.bvh(filepath=str(bvh), frame_start=1, frame_end=FRAMES)
    res["bvh_mb"] = round(bvh.stat().st_size / 1e6, 2)

    def theirs():
        clean()
        bpy.ops.import_anim.bvh(filepath=str(bvh), update_scene_fps=False,
                                update_scene_duration=False)
    t_bvh, runs = best_of(2, theirs)
    res["bvh_import_s"] = round(t_bvh, 4)
    res["bvh_import_runs_s"] = [round(x, 4) for x in runs]
    res["ratio_ours_over_bvh_import"] = round(t_ours / t_bvh, 4)
    res["target_ratio"] = 0.5
    print(f"bake {len(js)} joints x {FRAMES} frames: {t_ours:.3f} s "
          f"(numpy {ours.parts['numpy_s']:.3f}, armature {ours.parts['armature_s']:.3f}, "
          f"keys {ours.parts['keys_s']:.3f}); heads within {1000 * err:.4f} mm")
    print(f"Blender's BVH importer, same motion ({res['bvh_mb']} MB): {t_bvh:.3f} s")
    print(f"ratio ours / BVH import: {t_ours / t_bvh:.3f} (target <= 0.5)")

    # 2. re-fuse + re-bake, 200 frames with depth and colour
    clean()
    from fusion.sim import simulate
    take_dir = tmp / "take200"
    t = time.perf_counter()
    simulate(take_dir, "boxing", sensors=4, frames=200, seed=1, image_scale=0.5)
    res["sim_200_s"] = round(time.perf_counter() - t, 2)
    t = time.perf_counter()
    out = IF.import_take(bpy.context, [str(take_dir / "take.json")],
                         params=mod("fusion.params").FusionParams())
    res["import_fuse_bake_200_s"] = round(time.perf_counter() - t, 2)
    ob = bpy.data.objects[out["armature"]]
    s = ob.skeleton_fusion
    times = []
    for k, (sig, rho) in enumerate(((1.1, 1.8), (1.5, 2.5), (1.2, 2.0))):
        s.sigma, s.rho = sig, rho
        t = time.perf_counter()
        _r, how, _dt = RF.refuse_armature(bpy.context, ob)
        times.append(time.perf_counter() - t)
        assert how == "cache", how
    res["refuse_rebake_200_s"] = round(min(times), 4)
    res["refuse_rebake_200_runs_s"] = [round(x, 4) for x in times]
    print(f"200-frame 4-sensor take (depth+colour at half size): import+fuse+bake "
          f"{res['import_fuse_bake_200_s']} s; Re-fuse + re-bake from the cache "
          f"{min(times):.3f} s (runs {', '.join(f'{x:.3f}' for x in times)})")
    (ROOT / "bench" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "bench" / "results" / "bake.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
