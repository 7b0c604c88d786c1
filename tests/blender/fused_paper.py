"""Blender scenarios: the paper's path through the installed add-on. A simulated take with
colour and depth and *no* extrinsics goes through File > Import, so face gating, occlusion,
surface normals and the skeleton registration all run inside Blender; the result is graded
against the simulator's ground truth. And the same take without OpenCV: one clear message.

Executed by ``scenarios.py`` in its namespace (``_fused_import``, ``_counts`` ... are the
harness's and fused_scenarios.py's).

The take (4 Kinect v1 sensors around a 360-degree walk, 60 frames, seed 5, half-size depth,
full-size colour for the face cascades) takes ~20 s to simulate, so it is simulated once and
kept in a cache folder keyed by the simulator's source and arguments (every Blender version
of ``make test`` reuses it). The thresholds below were set from seed 3; seed 5, used here,
was held out (docs/blender.md, "The paper path in Blender").
"""

PAPER_TAKE = dict(motion="walk360", sensors=4, frames=60, seed=5, image_scale=0.5,
                  color_scale=1.0)


def _paper_take(ctx):
    """take.json of the cached colour + depth take (simulated on first use)."""
    import hashlib
    import json
    import os
    import pathlib
    import shutil
    import tempfile
    sim = ctx.mod("fusion.sim")
    pkg = pathlib.Path(sim.__file__).resolve().parent.parent
    h = hashlib.sha1(json.dumps(PAPER_TAKE, sort_keys=True).encode())
    for f in sorted([*(pkg / "sim").rglob("*.py"), pkg / "writer.py", pkg / "joints.py"]):
        h.update(f.read_bytes())
    base = pathlib.Path(os.environ.get("SKELETON_FUSION_TAKE_CACHE")
                        or pathlib.Path(tempfile.gettempdir()) / "skeleton_fusion_test_takes")
    final = base / f"paper-{h.hexdigest()[:12]}"
    if not (final / "take.json").is_file():
        base.mkdir(parents=True, exist_ok=True)
        tmp = pathlib.Path(tempfile.mkdtemp(prefix="paper-", dir=base))
        kw = dict(PAPER_TAKE)
        sim.simulate(tmp / "t", kw.pop("motion"), extrinsics=False, force=True, **kw)
        try:
            os.rename(tmp / "t", final)          # atomic: a parallel run may have won
        except OSError:
            pass
        shutil.rmtree(tmp, ignore_errors=True)
    return final / "take.json"


def _rig_error(ctx, take_dir, W):
    """Registration vs the true rig in sensor 0's space: (translations mm, rotations deg)."""
    import json
    import numpy as np
    rig = json.loads((take_dir / "ground_truth" / "rig.json").read_text())
    true = np.array([c["cam_to_world"] for c in rig["cameras"]])
    rel = np.linalg.inv(true[0]) @ true
    dt = np.linalg.norm(W[:, :3, 3] - rel[:, :3, 3], axis=-1) * 1000
    R = np.einsum("cba,cbd->cad", rel[:, :3, :3], W[:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return dt, ang


@scenario
def paper_path_colour_depth(ctx):
    """Colour + depth, no extrinsics, through the operator: faces are found and gate the
    sensors, occlusion and normals score the joints, the skeletons register the sensors
    (residuals and poses against the true rig), and the fused motion beats the best single
    sensor by far against the ground truth; the bake matches the engine."""
    import numpy as np
    bpy = ctx.bpy
    take_json = _paper_take(ctx)
    take = ctx.mod("fusion.readers").load_take([str(take_json)])
    assert not take.calibrated and all(c.depth_reader and c.color_reader for c in take.cameras)
    top, ob = _fused_import(ctx, [take_json])
    res = _check_fused(ctx, top, ob, top.name.split(".")[0], 4)
    REASONS = ctx.mod("fusion.engine.faces").REASONS
    frac = {r: float((res.face_reason == i).mean()) for i, r in enumerate(REASONS)}
    print("paper path: face reasons", {k: round(v, 3) for k, v in frac.items()})
    # faces: colour everywhere, faces found on every sensor at some frame, a real share of
    # the sensor-frames gated by a face (measured 0.17-0.19), and not by fallback alone
    assert frac["no_color"] == 0.0, frac
    assert frac["face"] > 0.08 and frac["face"] + frac["continuity"] > 0.2, frac
    assert frac["fallback"] < 0.1, frac
    for c, name in enumerate(res.sensor_names):
        assert (res.face_reason[c] == REASONS.index("face")).any(), f"no face seen by {name}"
        assert 0.0 < res.faced[c].mean() < 1.0, (name, res.faced[c].mean())
    # occlusion and normals ran: O and F have values on most joint-frames, and O marks some
    # joints as occluded (a walk around 4 sensors hides limbs behind the body)
    O, F = res.terms["O"], res.terms["F"]
    assert np.isfinite(O).mean() > 0.6 and np.isfinite(F).mean() > 0.6
    assert (O[np.isfinite(O)] < 1).any(), "no joint was ever occluded"
    # registration from the skeletons: a residual for pairs that tie every sensor in, each
    # small (RMS over the pair's common frames, measured 35-43 mm); poses near the truth
    # (measured 155 mm, 3.7 deg at the farthest sensor)
    paired = {n for k in res.residuals_mm for n in k.split("->")}
    assert paired == set(res.sensor_names), res.residuals_mm
    assert all(v < 60.0 for v in res.residuals_mm.values()), res.residuals_mm
    dt, ang = _rig_error(ctx, take_json.parent, res.world_from_camera)
    print("paper path: rig error mm", np.round(dt, 1), "deg", np.round(ang, 2))
    assert dt.max() < 350 and ang.max() < 10, (dt, ang)
    # the panel shows them
    s = ob.skeleton_fusion
    assert all(k in s.residuals_text for k in res.residuals_mm), s.residuals_text
    # against the simulator's truth
    rep = ctx.mod("fusion.evaluate").evaluate_take(res, str(take_json.parent))
    best = rep["best_sensor"]
    fused, single = rep["fused"]["mpjpe_mm"], rep["sensors"][best]["mpjpe_mm"]
    print(f"paper path: fused {fused:.1f} mm, best single sensor {best} {single:.1f} mm")
    assert fused < 60.0 and fused < 0.5 * single, (fused, best, single)


@scenario
def opencv_missing_one_message(ctx):
    """Without OpenCV (an extension zip for another platform), a colour/depth take fails
    with one clear message and no traceback, and the scene is untouched; a skeleton-only
    take still imports."""
    import sys
    bpy = ctx.bpy
    opencv = ctx.mod("fusion.opencv")
    take_json = _paper_take(ctx)
    saved = sys.modules.get("cv2")
    sys.modules["cv2"] = None          # import cv2 -> ImportError, as with no wheel installed
    opencv.forget()
    try:
        before = _counts(bpy)
        try:
            bpy.ops.import_scene.multikinect_fused(filepath=str(take_json))
        except RuntimeError as e:
            msg = str(e)
        else:
            raise AssertionError("the import succeeded without OpenCV")
        assert "colour/depth takes need OpenCV: install the platform's zip" in msg, msg
        assert "Traceback" not in msg and "internal error" not in msg, msg
        assert _counts(bpy) == before
        _fused_import(ctx, [_sim(ctx, "no_opencv_skeleton", frames=10, seed=51)])
    finally:
        if saved is not None:
            sys.modules["cv2"] = saved
        else:
            sys.modules.pop("cv2", None)
        opencv.forget()
