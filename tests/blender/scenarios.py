"""Blender test scenarios, run against the extension as a user gets it.

Each scenario runs in a Blender whose user folders (config, scripts, extensions) all point
into a temporary directory, so the developer's own ~/.config/blender is never read or
written. The extension zip (built by Blender's own ``blender_ext.py``) is installed there
with Blender's real installer, ``bpy.ops.extensions.package_install_files``, and enabled;
the scenarios then drive the installed add-on (``bl_ext.user_default.skeleton_fusion``)
through its operators, never the source tree.

Two ways to run them:

- ``python tests/blender/scenarios.py --zip Z --work DIR [--json OUT] [NAME ...]`` with a
  Python that has the ``bpy`` module (what ``tests/blender/test_install.py`` does, one
  subprocess per pytest session because bpy can be imported only once per process);
- inside a Blender binary via ``tests/blender_run.py``.

A scenario passes by returning, fails by raising, and is skipped by raising ``Skip``.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import pathlib
import sys
import time
import traceback

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent.parent
if str(ROOT / "tools") not in sys.path:
    sys.path.insert(0, str(ROOT / "tools"))
from blender_env import PKG, USER_DIRS, install, isolate  # noqa: E402,F401
NTU_DATA = pathlib.Path(os.environ.get("SKELETON_FUSION_DATA", ROOT.parent / "shared" / "data")) / "ntu"


# The documented axis conversion, written out independently of the add-on: Kinect (x left,
# y up, z forward) -> Blender (sensor looking along +Y, Z up). A proper rotation (det +1).
KINECT_TO_BLENDER = ((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0))


def k2b(p):
    import numpy as np
    return np.asarray(p, float) @ np.array(KINECT_TO_BLENDER).T


class Skip(Exception):
    """The scenario cannot run here (e.g. the real data is absent)."""


SCENARIOS = {}   # name -> function(ctx); run in this order, register_cycle last


def scenario(fn):
    SCENARIOS[fn.__name__] = fn
    return fn


class Ctx:
    """What scenarios share: bpy, the installed add-on's modules, a scratch folder."""

    def __init__(self, work):
        import bpy
        self.bpy = bpy
        self.work = pathlib.Path(work)
        self.work.mkdir(parents=True, exist_ok=True)

    @property
    def addon(self):
        return importlib.import_module(PKG)

    def mod(self, name):
        return importlib.import_module(f"{PKG}.{name}")


# --- helpers ------------------------------------------------------------------------------

def _counts(bpy) -> dict:
    names = ("objects", "meshes", "actions", "collections", "cameras", "armatures",
             "materials", "images")
    return {n: len(getattr(bpy.data, n)) for n in names}


def _close(a, b, atol, what):
    import numpy as np
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise AssertionError(f"{what}: shape {a.shape} != {b.shape}")
    err = np.abs(a - b)
    if not (err <= atol).all():
        i = np.unravel_index(np.argmax(err), err.shape)
        raise AssertionError(f"{what}: max error {err[i]:.3g} at {i} ({a[i]} vs {b[i]}), "
                             f"tolerance {atol}")


def _objects(collection, camera) -> dict:
    """A camera's objects by role ('rig', 'sensor', 'bones') or joint name."""
    out = {}
    for o in collection.objects:
        assert o.get("sf_camera") == camera, f"{o.name} in {collection.name} is not {camera}'s"
        out[o["sf_joint"] if o["sf_role"] == "joint" else o["sf_role"]] = o
    return out


def _import(ctx, paths, operator="multikinect_take", label="import", **kw):
    """Run an import_scene take operator on one path or several files of one folder (as
    the file browser passes them); return the one new top-level collection it made.

    The scene is set to the take's rate (keys on every take frame, as these checks expect)
    unless ``scene_rate`` says otherwise; tests/blender/fused_scene.py checks the default."""
    bpy = ctx.bpy
    op = getattr(bpy.ops.import_scene, operator)
    kw.setdefault("scene_rate", "TAKE")
    before = set(c.name for c in bpy.data.collections)
    if len(paths) == 1:
        res = op(filepath=os.fspath(paths[0]), **kw)
    else:
        d = os.path.dirname(os.fspath(paths[0]))
        res = op(directory=d, files=[{"name": os.path.basename(os.fspath(p))} for p in paths],
                 **kw)
    assert res == {'FINISHED'}, f"{label} returned {res}"
    new = [c for c in bpy.data.collections if c.name not in before]
    tops = [c for c in new if c.name in bpy.context.scene.collection.children]
    assert len(tops) == 1, f"expected one new top-level collection, got {[c.name for c in tops]}"
    return tops[0]


def _check_raw_import(ctx, top, take, frame_start=1, spacing=3.0):
    """The collection holds, per camera, a rig, a sensor, J keyed joint empties and a hooked
    bones mesh; keys sit on every timeline frame where the camera saw the joint, with the
    take's positions after the axis conversion; returns world positions (C, T, J, 3)."""
    import numpy as np
    bpy = ctx.bpy
    compat = ctx.mod("operators.compat")
    imp = ctx.mod("operators.import_raw")
    js = take.joint_set
    T = take.timeline.n_frames
    assert top.name.startswith(take.name), f"collection {top.name!r} not named after {take.name!r}"
    assert len(top.children) == len(take.cameras), \
        f"{len(top.children)} camera collections for {len(take.cameras)} cameras"
    _close(imp.KINECT_TO_BLENDER, KINECT_TO_BLENDER, 0, "the add-on's axis conversion")
    assert abs(np.linalg.det(imp.KINECT_TO_BLENDER) - 1.0) < 1e-12, "not a proper rotation"
    R4 = np.eye(4)
    R4[:3, :3] = KINECT_TO_BLENDER
    if take.calibrated:  # the sensor pose is R E R^T (see operators/import_raw.py)
        mats = [R4 @ np.asarray(cam.extrinsics) @ R4.T for cam in take.cameras]
    else:                # side by side along X, centred
        n = len(take.cameras)
        mats = [np.eye(4) for _ in range(n)]
        for i, m in enumerate(mats):
            m[0, 3] = (i - (n - 1) / 2.0) * spacing
    frames = frame_start + np.arange(T)
    world = np.full((len(take.cameras), T, len(js), 3), np.nan)
    for c, cam in enumerate(take.cameras):
        sub = top.children[c]
        obs = _objects(sub, cam.name)
        rig = obs["rig"]
        _close(np.array(rig.matrix_world), mats[c], 1e-5, f"{cam.name} sensor matrix")
        assert obs["sensor"].type == 'CAMERA'
        pos, states, _ = take.aligned(c, interpolate=False)   # the raw import: recorded frames
        expect = k2b(pos)
        have = ~np.isnan(pos).any(axis=2)
        for j, jn in enumerate(js.names):
            ob = obs[jn]
            assert ob.parent == rig
            act = ob.animation_data.action
            fcs = {(f.data_path, f.array_index): f for f in compat.action_fcurves(act, ob)}
            for axis in range(3):
                kf, kv = compat.read_keys(fcs[("location", axis)])
                _close(kf, frames[have[:, j]], 0, f"{cam.name}.{jn} location[{axis}] key frames")
                _close(kv, expect[have[:, j], j, axis], 2e-6 * max(1.0, np.nanmax(np.abs(expect))),
                       f"{cam.name}.{jn} location[{axis}] values")
            kf, kv = compat.read_keys(fcs[('["state"]', 0)])
            _close(kf, frames, 0, f"{cam.name}.{jn} state key frames (every timeline frame)")
            _close(kv, states[:, j], 0, f"{cam.name}.{jn} states")
        # World positions, evaluated by Blender (parenting + keys), at a few frames.
        sticks = obs["bones"]
        assert len(sticks.modifiers) == len(js) and len(sticks.data.edges) == len(js) - 1
        for k in sorted({0, T // 2, T - 1}):
            bpy.context.scene.frame_set(int(frames[k]))
            dg = bpy.context.evaluated_depsgraph_get()
            for j, jn in enumerate(js.names):
                if have[k, j]:
                    world[c, k, j] = np.array(obs[jn].matrix_world.translation)
            ev = sticks.evaluated_get(dg)
            me = ev.to_mesh()
            vw = np.array([tuple(ev.matrix_world @ v.co) for v in me.vertices])
            ev.to_mesh_clear()
            ok = have[k]
            _close(vw[ok], world[c, k][ok], 1e-5, f"{cam.name} bones mesh vertices at frame {k}")
            want = (mats[c][:3, :3] @ expect[k].T).T + mats[c][:3, 3]
            _close(world[c, k][ok], want[ok], 1e-5, f"{cam.name} joint world positions frame {k}")
    return world


def _sample(ctx, name, **kw):
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import make_sample
    finally:
        sys.path.pop(0)
    return make_sample.make_sample(ctx.work / name, **kw), make_sample


# --- scenarios ----------------------------------------------------------------------------

@scenario
def installed(ctx):
    """The zip installed into the isolated user folder, with its wheel, and is enabled."""
    bpy = ctx.bpy
    user_ext = pathlib.Path(os.environ["BLENDER_USER_EXTENSIONS"])
    mod_file = pathlib.Path(ctx.addon.__file__).resolve()
    assert user_ext.resolve() in mod_file.parents, f"add-on loaded from {mod_file}"
    assert pathlib.Path(bpy.utils.user_resource('CONFIG')).resolve().is_relative_to(
        pathlib.Path(os.environ["BLENDER_USER_CONFIG"]).resolve())
    pkg_dir = mod_file.parent
    for kept in ("blender_manifest.toml", "LICENSE", "fusion", "operators", "ui"):
        assert (pkg_dir / kept).exists(), f"{kept} missing from the installed package"
    for left_out in ("tests", "tools", "docs", "bench", "Makefile", "pytest.ini", ".venv",
                     "requirements", "dist"):
        assert not (pkg_dir / left_out).exists(), f"{left_out} was packaged"
    site = user_ext / ".local" / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
    assert (site / "cv2").is_dir(), f"the OpenCV wheel was not installed into {site}"
    assert hasattr(bpy.ops.import_scene, "multikinect_take")
    fh = getattr(bpy.types, "IO_FH_multikinect_take", None)
    assert fh is not None, "FileHandler not registered"
    # the operator it runs exists and takes the dropped paths
    mod_name, _, op_name = fh.bl_import_operator.partition(".")
    op = getattr(getattr(bpy.ops, mod_name), op_name)
    rna = op.get_rna_type().properties
    assert {"filepath", "files", "directory"} <= set(rna.keys()), fh.bl_import_operator
    assert set(fh.bl_file_extensions.split(";")) == {".json", ".skeleton"}
    assert _menu_entries(bpy) == 1


@scenario
def compat_api(ctx):
    """operators/compat.py on this Blender version: actions, slots, F-curves, bulk keys."""
    import numpy as np
    bpy = ctx.bpy
    compat = ctx.mod("operators.compat")
    scene = bpy.context.scene
    obs = []
    for name in ("compat_a", "compat_b"):
        ob = bpy.data.objects.new(name, None)
        scene.collection.objects.link(ob)
        obs.append(ob)
    a, b = obs
    act = compat.ensure_action(a, "compat_act")
    assert a.animation_data.action == act and compat.ensure_action(a, "compat_act") is act
    frames = np.arange(1, 21, dtype=float)
    vals = np.sin(frames / 3.0)
    vals[4] = np.nan                                   # skipped, not keyed as NaN
    fcs = [compat.fcurve(act, a, "location", i, group="Location") for i in range(3)]
    assert compat.fcurve(act, a, "location", 1) is fcs[1] or \
        compat.fcurve(act, a, "location", 1) == fcs[1], "fcurve() must find the existing curve"
    for i, fc in enumerate(fcs):
        assert compat.write_keys(fc, frames, vals + i) == 19
    assert all(fc.group is not None and fc.group.name == "Location" for fc in fcs)
    kf, kv = compat.read_keys(fcs[2])
    _close(kf, np.delete(frames, 4), 0, "key frames")
    _close(kv, np.delete(vals, 4) + 2, 1e-6, "key values")
    interp = {k.interpolation for k in fcs[0].keyframe_points}
    assert interp == {'LINEAR'}, interp
    scene.frame_set(10)
    _close(tuple(a.location), vals[9] + np.arange(3), 1e-6, "evaluated location")
    # A second write replaces the keys; CONSTANT interpolation is honoured.
    assert compat.write_keys(fcs[0], [1, 5], [0.0, 1.0], 'CONSTANT') == 2
    scene.frame_set(4)
    assert abs(a.location[0]) < 1e-9 and len(fcs[0].keyframe_points) == 2
    # The same action on a second object (a slot of its own on 4.4+) keeps curves apart.
    compat.assign_action(b, act)
    fb = compat.fcurve(act, b, "scale", 0)
    compat.write_keys(fb, [1, 2], [2.0, 3.0])
    names_a = {(f.data_path, f.array_index) for f in compat.action_fcurves(act, a)}
    names_b = {(f.data_path, f.array_index) for f in compat.action_fcurves(act, b)}
    if compat.SLOTTED:
        assert names_a == {("location", i) for i in range(3)} and names_b == {("scale", 0)}
        assert len(compat.action_fcurves(act)) == 4
        assert a.animation_data.action_slot != b.animation_data.action_slot
    else:  # one set of curves per action before 4.4
        assert names_a == names_b and len(names_a) == 4
    for bad in (lambda: compat.write_keys(fb, [1, 2], [1.0]),
                lambda: compat.write_keys(fb, [1], [1.0], 'SMOOTH')):
        try:
            bad()
        except ValueError:
            pass
        else:
            raise AssertionError("write_keys accepted bad input")
    compat.remove_action(act)
    assert a.animation_data.action is None and "compat_act" not in bpy.data.actions
    for ob in obs:
        bpy.data.objects.remove(ob)


@scenario
def import_sample(ctx):
    """A calibrated sample take: keys on every frame, matching the take after conversion,
    and every camera's skeleton lands on the same world positions (the extrinsics)."""
    import numpy as np
    bpy = ctx.bpy
    take_json, make_sample = _sample(ctx, "sample", frames=45, cameras=3)
    take = ctx.mod("fusion.readers").load_take([str(take_json)])
    top = _import(ctx, [take_json])
    world = _check_raw_import(ctx, top, take)
    scene = bpy.context.scene
    # the range grew to hold the take (it never shrinks), the rate is the take's
    assert scene.frame_start <= 1 and scene.frame_end >= take.timeline.n_frames
    assert scene.render.fps == 30
    # All cameras saw the same actor: their world positions must agree, and equal the
    # sample's own motion turned into Blender axes (frame k of every camera is motion row k).
    W = make_sample.world_motion(45, 30.0)
    imp = ctx.mod("operators.import_raw")
    for k in sorted({0, 22, 44}):
        for c in range(len(take.cameras)):
            ok = ~np.isnan(world[c, k]).any(axis=1)
            _close(world[c, k][ok], k2b(W[k])[ok], 1e-5,
                   f"camera {c} world vs the sample's motion at frame {k}")
    # Blender Z-up: the head is above the hips, the feet near the floor.
    js = take.joint_set
    assert world[0, 0, js.index["Head"], 2] > world[0, 0, js.index["HipCenter"], 2] + 0.5
    assert abs(world[0, 0, js.index["FootLeft"], 2]) < 0.1
    # Facing Blender -Y (toes ahead of the ankles) with the actor's left at +X, as Blender
    # characters stand: a rotation keeps left and right, a mirror would swap them.
    ix = js.index
    assert world[0, 0, ix["FootLeft"], 1] < world[0, 0, ix["AnkleLeft"], 1] - 0.05
    assert world[0, 0, ix["ShoulderLeft"], 0] > world[0, 0, ix["ShoulderRight"], 0] + 0.3


@scenario
def import_uncalibrated(ctx):
    """Without extrinsics the sensors stand side by side; a second import of the same take
    goes into a second collection and leaves the first alone."""
    import numpy as np
    take_json, _ = _sample(ctx, "uncal", frames=20, cameras=2, extrinsics=False)
    take = ctx.mod("fusion.readers").load_take([str(take_json)])
    assert not take.calibrated
    top = _import(ctx, [take_json], spacing=2.0, frame_start=10)
    _check_raw_import(ctx, top, take, frame_start=10, spacing=2.0)
    xs = [_objects(top.children[c], cam.name)["rig"].matrix_world.translation.x
          for c, cam in enumerate(take.cameras)]
    _close(xs, [-1.0, 1.0], 1e-6, "side-by-side sensor x")
    n_before = len(ctx.bpy.data.objects)
    top2 = _import(ctx, [take_json])
    assert top2.name != top.name and len(ctx.bpy.data.objects) > n_before
    assert ctx.bpy.context.scene.frame_start == 1


def _ntu_file(name):
    p = NTU_DATA / name
    if not p.is_file():
        raise Skip(f"real NTU data {p} is absent")
    return p


def _parse_ntu(path):
    """The file's own numbers: per body id, {frame: (25, 3) xyz, (25,) state}."""
    import numpy as np
    lines = path.read_text().split("\n")
    n, i = int(lines[0]), 1
    bodies = {}
    for f in range(n):
        nb = int(lines[i]); i += 1
        for _ in range(nb):
            bid = int(lines[i].split()[0]); i += 1
            nj = int(lines[i]); i += 1
            rows = np.array([[float(v) for v in lines[i + r].split()] for r in range(nj)])
            i += nj
            bodies.setdefault(bid, {})[f] = (rows[:, 0:3], rows[:, 11].astype(int))
    return n, bodies


def _check_ntu(ctx, path):
    import numpy as np
    n, bodies = _parse_ntu(path)
    take = ctx.mod("fusion.readers").load_take([str(path)])
    assert take.joint_set.name == "kinect_v2" and len(take.cameras) == 1
    assert take.timeline.n_frames == n, f"timeline {take.timeline.n_frames} frames, file {n}"
    # The actor: the body tracked in most frames (ties: lower id).
    tracked = {b: sum(1 for xyz, st in fr.values() if (st == 2).any()) for b, fr in bodies.items()}
    actor = sorted(tracked, key=lambda b: (-tracked[b], b))[0]
    top = _import(ctx, [path])
    _check_raw_import(ctx, top, take)
    imp = ctx.mod("operators.import_raw")
    compat = ctx.mod("operators.compat")
    cam = take.cameras[0]
    obs = _objects(top.children[0], cam.name)
    checked = 0
    for j, jn in enumerate(take.joint_set.names):
        ob = obs[jn]
        fcs = {(f.data_path, f.array_index): f
               for f in compat.action_fcurves(ob.animation_data.action, ob)}
        keyed = [dict(zip(*compat.read_keys(fcs[("location", a)]))) for a in range(3)]
        for f, (xyz, st) in bodies[actor].items():
            if st[j] == 2:  # the file's own tracked joint must be keyed at its value
                got = [keyed[a].get(float(1 + f)) for a in range(3)]
                assert None not in got, f"{jn} frame {f}: tracked in the file but not keyed"
                _close(got, k2b(xyz[j]), 2e-6, f"{path.name} {jn} frame {f}")
                checked += 1
    assert checked > 0.5 * n * 25, f"only {checked} tracked joints compared"
    return take, top


def _front_facing_left_is_plus_x(ctx, take, top):
    """An actor facing the sensor (NTU camera 1 is the frontal one): in Blender the actor's
    left shoulder is at +X of the right one, as for any Blender character facing -Y."""
    import numpy as np
    obs = _objects(top.children[0], take.cameras[0].name)
    ctx.bpy.context.scene.frame_set(1)
    lx = obs["ShoulderLeft"].matrix_world.translation.x
    rx = obs["ShoulderRight"].matrix_world.translation.x
    assert lx > rx + 0.1, f"ShoulderLeft x {lx:.3f} not right of ShoulderRight x {rx:.3f}"
    head_y = obs["Head"].matrix_world.translation.y
    assert head_y > 1.0, "the actor should stand in front of the sensor, along +Y"
    assert np.isfinite(head_y)


@scenario
def import_ntu(ctx):
    """A real NTU RGB+D file (one body): keys match the file's own x, y, z."""
    take, top = _check_ntu(ctx, _ntu_file("S001C001P001R001A011.skeleton"))
    _front_facing_left_is_plus_x(ctx, take, top)


@scenario
def import_ntu_two_bodies(ctx):
    """A real NTU file with two bodies: the actor (tracked in most frames) is imported."""
    _check_ntu(ctx, _ntu_file("S001C003P008R002A058.skeleton"))


@scenario
def import_ntu_multiselect(ctx):
    """Several files picked at once (the file browser's ``files`` + ``directory``): the
    same NTU recording under two camera codes is one take with two cameras."""
    import shutil
    import numpy as np
    src = _ntu_file("S001C001P001R001A011.skeleton")
    d = ctx.work / "ntu_multi"
    d.mkdir(parents=True, exist_ok=True)
    paths = [d / "S001C001P001R001A011.skeleton", d / "S001C002P001R001A011.skeleton"]
    for p in paths:  # scratch copies in the temporary folder, never in the repository
        shutil.copyfile(src, p)
    take = ctx.mod("fusion.readers").load_take([str(p) for p in paths])
    assert len(take.cameras) == 2, [c.name for c in take.cameras]
    top = _import(ctx, paths)
    world = _check_raw_import(ctx, top, take)
    ok = ~np.isnan(world[0]) & ~np.isnan(world[1])
    # Same numbers, sensors 3 m apart along X: identical up to that offset.
    _close((world[1] - world[0])[ok].reshape(-1, 3).mean(axis=0), [3.0, 0.0, 0.0], 1e-5,
           "offset between the two side-by-side copies")


@scenario
def undo_restores_scene(ctx):
    """Undo after an import restores bpy.data; redo brings the take back.

    Headless Blender pushes no undo steps for operators by itself, so the steps the UI would
    push around the import (the operator has the UNDO option) are pushed here."""
    bpy = ctx.bpy
    assert {'REGISTER', 'UNDO'} <= bpy.types.IMPORT_SCENE_OT_multikinect_take.bl_options
    take_json, _ = _sample(ctx, "undo", frames=8, cameras=2)
    bpy.ops.ed.undo_push(message="before import")
    before = _counts(bpy)
    top = _import(ctx, [take_json])
    name = top.name
    bpy.ops.ed.undo_push(message="Import Multi-Kinect Take")
    after = _counts(bpy)
    assert after["objects"] > before["objects"]
    bpy.ops.ed.undo()
    assert _counts(bpy) == before, f"undo left {_counts(bpy)} (before: {before})"
    assert bpy.data.collections.get(name) is None
    bpy.ops.ed.redo()
    assert _counts(bpy) == after and bpy.data.collections.get(name) is not None


@scenario
def import_azure(ctx):
    """Two Azure Kinect body-tracking JSON files (one per device) picked together: the SDK's
    millimetres, x right, y down become metres in Blender, end to end:
    (X, Y, Z)_sdk -> (X, Z, -Y) / 1000 in the sensor's frame (independent of the readers)."""
    import numpy as np
    rng = np.random.default_rng(3)
    d = ctx.work / "azure"
    d.mkdir(parents=True, exist_ok=True)
    paths, sdk = [], []
    for dev, t0 in (("left_dev", 5_000_000), ("right_dev", 5_011_000)):
        P = rng.uniform([-600, -900, 1800], [600, 900, 3200], (12, 32, 3))   # mm
        conf = rng.integers(1, 4, (12, 32))
        frames = [{"timestamp_usec": t0 + k * 33_333, "frame_id": k,
                   "bodies": [{"body_id": 7, "joint_positions": P[k].tolist(),
                               "joint_confidences": conf[k].tolist()}]} for k in range(12)]
        p = d / f"{dev}.json"
        p.write_text(json.dumps({"frames": frames}))
        paths.append(p)
        sdk.append((P, conf))
    take = ctx.mod("fusion.readers").load_take([str(p) for p in paths])
    assert take.joint_set.name == "azure_kinect" and len(take.cameras) == 2
    top = _import(ctx, paths)
    _check_raw_import(ctx, top, take)
    compat = ctx.mod("operators.compat")
    for c, (P, conf) in enumerate(sdk):
        obs = _objects(top.children[c], take.cameras[c].name)
        rows = take.timeline.rows[c]
        for j in (0, 7, 26):                       # PELVIS, WRIST_LEFT, HEAD
            ob = obs[take.joint_set.names[j]]
            fcs = {(f.data_path, f.array_index): f
                   for f in compat.action_fcurves(ob.animation_data.action, ob)}
            want = np.stack([P[:, j, 0], P[:, j, 2], -P[:, j, 1]], axis=1) / 1000.0
            for axis in range(3):
                kf, kv = compat.read_keys(fcs[("location", axis)])
                got = dict(zip(kf, kv))
                for k in np.flatnonzero(rows >= 0):
                    _close(got[float(1 + k)], want[rows[k], axis], 2e-6,
                           f"{paths[c].name} joint {j} axis {axis} timeline frame {k}")
            _, st = compat.read_keys(fcs[('["state"]', 0)])
            _close(st[rows >= 0], np.array([0, 1, 2, 2])[conf[rows[rows >= 0], j]], 0,
                   f"{paths[c].name} joint {j} states from confidences")


def _corrupt_inputs(ctx):
    """(label, paths) of bad takes: each must fail with the reader's own message."""
    import shutil
    out = []
    take_json, _ = _sample(ctx, "bad_joint", frames=5, cameras=2)
    csv = take_json.parent / "east" / "skeleton.csv"
    text = csv.read_text()
    assert ",ElbowLeft," in text
    csv.write_text(text.replace(",ElbowLeft,", ",Elbow_Left,", 1))
    out.append(("unknown joint name in a CSV", [take_json]))
    take_json2, _ = _sample(ctx, "bad_manifest", frames=5, cameras=1)
    take_json2.write_text(take_json2.read_text().replace('"version": 1', '"version": 7'))
    out.append(("wrong format version", [take_json2]))
    take_json3, _ = _sample(ctx, "escape", frames=5, cameras=1)
    take_json3.write_text(take_json3.read_text().replace('"north/skeleton.csv"',
                                                         '"../escape/north/skeleton.csv"'))
    out.append(("a path leaving the take folder", [take_json3]))
    src = NTU_DATA / "S002C001P003R001A003.skeleton"
    if src.is_file():
        bad = ctx.work / "truncated" / src.name
        bad.parent.mkdir(parents=True, exist_ok=True)
        lines = src.read_text().split("\n")
        bad.write_text("\n".join(lines[:len(lines) // 2]))  # ends mid-frame
        out.append(("a truncated NTU file", [bad]))
        junk = ctx.work / "junk" / "S009C002P001R001A001.skeleton"
        junk.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, junk)
        with open(junk, "r+b") as f:
            f.seek(200)
            f.write(b"\x00garbage\xff")
        out.append(("binary junk inside an NTU file", [junk]))
    return out


@scenario
def corrupt_take_untouched(ctx):
    """A corrupt take: the operator fails with the reader's message, bpy.data is unchanged."""
    bpy = ctx.bpy
    TakeError = ctx.mod("fusion.errors").TakeError
    load_take = ctx.mod("fusion.readers").load_take
    scene = bpy.context.scene
    for label, paths in _corrupt_inputs(ctx):
        try:
            load_take([str(p) for p in paths])
        except TakeError as e:
            expected = str(e)
        else:
            raise AssertionError(f"{label}: the reader accepted it")
        before = _counts(bpy)
        frame_range = (scene.frame_start, scene.frame_end)
        try:
            _import(ctx, paths)
        except RuntimeError as e:  # bpy.ops raises the operator's ERROR report
            msg = str(e)
        else:
            raise AssertionError(f"{label}: the import succeeded")
        assert expected in msg, f"{label}: reported {msg!r}, expected the reader's {expected!r}"
        assert "Traceback" not in msg, f"{label}: a traceback was reported: {msg}"
        assert _counts(bpy) == before, f"{label}: bpy.data changed {before} -> {_counts(bpy)}"
        assert (scene.frame_start, scene.frame_end) == frame_range
    # A valid take in which no camera saw anyone: refused, nothing created.
    empty = ctx.work / "empty_take"
    (empty / "a").mkdir(parents=True, exist_ok=True)
    (empty / "a" / "skeleton.csv").write_text("frame,timestamp_us,body,joint,x,y,z,state\n")
    (empty / "take.json").write_text(json.dumps({
        "format": "multi-kinect-take", "version": 1, "joint_set": "kinect_v2", "fps": 30,
        "cameras": [{"name": "a", "skeleton": "a/skeleton.csv"}]}))
    assert load_take([str(empty)]).timeline.n_frames == 0
    before = _counts(bpy)
    try:
        _import(ctx, [empty / "take.json"])
    except RuntimeError as e:
        assert "no camera of this take saw a body" in str(e), str(e)
    else:
        raise AssertionError("an empty take was imported")
    assert _counts(bpy) == before


@scenario
def failure_midway_removes_everything(ctx):
    """An error while the scene is being written removes every datablock made so far."""
    bpy = ctx.bpy
    imp = ctx.mod("operators.import_raw")
    take_json, _ = _sample(ctx, "midway", frames=10, cameras=2)
    take = ctx.mod("fusion.readers").load_take([str(take_json)])
    before = _counts(bpy)

    class Boom(Exception):
        pass

    def progress(step):
        if step == 27:  # second camera, a few joints in
            raise Boom()
    try:
        imp.build_raw_take(bpy.context, take, progress=progress)
    except Boom:
        pass
    else:
        raise AssertionError("the injected failure did not propagate")
    assert _counts(bpy) == before, f"left behind: {before} -> {_counts(bpy)}"


def _menu_entries(bpy) -> int:
    funcs = bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()
    return sum(1 for f in funcs if getattr(f, "__module__", "").startswith(PKG))


def _leftovers(bpy) -> dict:
    """Everything of the add-on still registered anywhere."""
    handlers = sum(1 for name in dir(bpy.app.handlers) if not name.startswith("_")
                   for h in (getattr(bpy.app.handlers, name) if isinstance(
                       getattr(bpy.app.handlers, name), list) else [])
                   if getattr(h, "__module__", "").startswith(PKG))
    types = sorted(n for n in dir(bpy.types)
                   if getattr(getattr(bpy.types, n), "__module__", "").startswith(PKG))
    return {"menu": _menu_entries(bpy), "handlers": handlers, "types": types}


def _rna_props(bpy) -> dict:
    owners = ("Scene", "Object", "WindowManager", "Collection", "Armature", "Action",
              "PoseBone", "Bone", "ViewLayer", "Preferences")
    return {o: sorted(getattr(bpy.types, o).bl_rna.properties.keys()) for o in owners}


@scenario
def reload_scripts(ctx):
    """Blender's Reload Scripts: the add-on comes back registered exactly once, with the
    reloaded operator classes, and still imports."""
    bpy = ctx.bpy
    on = _leftovers(bpy)
    old_cls = bpy.types.IMPORT_SCENE_OT_multikinect_take
    # What Reload Scripts (F8) runs; the operator itself does nothing in the bpy module.
    bpy.utils.load_scripts(reload_scripts=True)
    assert _leftovers(bpy) == on, f"after reload: {_leftovers(bpy)} vs {on}"
    assert bpy.types.IMPORT_SCENE_OT_multikinect_take is not old_cls, "classes not reloaded"
    take_json, _ = _sample(ctx, "after_reload", frames=5, cameras=1)
    _import(ctx, [take_json])


@scenario
def register_cycle(ctx):
    """Disable / enable / disable / enable through addon_utils: nothing is left behind and
    nothing is registered twice."""
    import addon_utils
    bpy = ctx.bpy
    on = _leftovers(bpy)
    assert on["menu"] == 1 and "IMPORT_SCENE_OT_multikinect_take" in on["types"], on
    props_on = _rna_props(bpy)
    addon_utils.disable(PKG, default_set=True)
    off = _leftovers(bpy)
    assert off == {"menu": 0, "handlers": 0, "types": []}, f"left after disable: {off}"
    props_off = _rna_props(bpy)
    for _ in range(2):
        addon_utils.enable(PKG, default_set=True)
        assert _leftovers(bpy) == on, f"after re-enable: {_leftovers(bpy)} vs {on}"
        assert _rna_props(bpy) == props_on
        addon_utils.disable(PKG, default_set=True)
        assert _leftovers(bpy) == off, f"after disable: {_leftovers(bpy)}"
        assert _rna_props(bpy) == props_off, "properties left behind after disable"
    # The module's own register/unregister, called directly, are symmetric too.
    addon_utils.enable(PKG, default_set=True)
    mod = ctx.addon
    mod.unregister()
    assert _leftovers(bpy) == off
    mod.register()
    assert _leftovers(bpy) == on
    # And the operator still works after all that.
    take_json, _ = _sample(ctx, "after_cycle", frames=5, cameras=1)
    _import(ctx, [take_json])


# Scenarios of other features (tests/blender/fused_*.py: the fused import, Re-fuse, the Mocap
# panel) are executed here so they share this file's helpers; register_cycle stays last.
for _extra in sorted(HERE.glob("fused_*.py")):
    exec(compile(_extra.read_text(), str(_extra), "exec"), globals())
SCENARIOS["register_cycle"] = SCENARIOS.pop("register_cycle")


# --- running ------------------------------------------------------------------------------

def _clear_data(bpy) -> None:
    """Remove what earlier scenarios left (objects, their data, actions, markers): no
    scenario depends on another's, and every frame change and undo step of a later one
    would otherwise evaluate or copy all of it (a Rigify retarget ran 10x slower)."""
    kinds = ("objects", "armatures", "meshes", "cameras", "actions", "materials")
    ids = [i for k in kinds for i in getattr(bpy.data, k)]
    ids += [c for c in bpy.data.collections]
    if ids:
        bpy.data.batch_remove(ids)
    for sc in bpy.data.scenes:
        sc.timeline_markers.clear()


def run(zip_path, work, names=None) -> list:
    """Install ``zip_path`` and run the named scenarios (all by default), in order."""
    ctx = Ctx(work)
    results = []
    t = time.perf_counter()
    try:
        install(zip_path)
        results.append({"name": "install", "status": "pass", "message": "",
                        "seconds": round(time.perf_counter() - t, 3)})
    except Exception as e:  # nothing else can run
        results.append({"name": "install", "status": "fail", "seconds": 0.0,
                        "message": f"{type(e).__name__}: {e}\n{traceback.format_exc()}"})
        return results
    for name in names or list(SCENARIOS):
        t = time.perf_counter()
        try:
            _clear_data(ctx.bpy)
            SCENARIOS[name](ctx)
            status, msg = "pass", ""
        except Skip as e:
            status, msg = "skip", str(e)
        except Exception as e:
            status, msg = "fail", f"{type(e).__name__}: {e}\n{traceback.format_exc()}"
        results.append({"name": name, "status": status, "message": msg,
                        "seconds": round(time.perf_counter() - t, 3)})
    return results


def report(results, stream=sys.stdout) -> bool:
    ok = True
    for r in results:
        print(f"{r['status'].upper():4s} {r['name']} ({r['seconds']:.2f} s)", file=stream)
        if r["status"] != "pass" and r["message"]:
            print("     " + r["message"].replace("\n", "\n     "), file=stream)
        ok &= r["status"] != "fail"
    return ok


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--zip", required=True, help="the built extension zip")
    p.add_argument("--work", required=True, help="scratch folder (user dirs, sample takes)")
    p.add_argument("--json", help="write the results here as JSON")
    p.add_argument("names", nargs="*", help=f"scenarios (default: all: {', '.join(SCENARIOS)})")
    a = p.parse_args(argv)
    unknown = [n for n in a.names if n not in SCENARIOS]
    if unknown:
        p.error(f"unknown scenarios {unknown}")
    work = pathlib.Path(a.work)
    isolate(work / "user")
    results = run(a.zip, work / "scratch", a.names)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(results, indent=1))
    return 0 if report(results) else 1


if __name__ == "__main__":
    rc = main()
    # The results are written: leave without bpy's own shutdown. After a Reload Scripts,
    # the bpy module of Blender 4.5 never finishes exiting (a Blender bug, reproduced with
    # nothing but ``bpy.utils.load_scripts(reload_scripts=True)``), which would hang the run.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)
