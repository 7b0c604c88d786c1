"""File > Import > Multi-Kinect Take: read a take, fuse it, bake the fused armature.

The one File > Import entry for takes (and the FileHandler for drag-and-drop). It reads the
take (``fusion.readers.load_take``), runs ``fusion.fuse`` and writes, in a new collection
named after the take:

- ``<take>.Fused``: an armature (``fusion.armature``: median-length T-pose rest, Z-up, on
  the floor) whose action ``<take>`` holds quaternion rotations + locations on every frame;
- per sensor, the raw skeleton (``operators.import_raw.build_raw_take``, hidden) and the
  sensor as a camera object, placed where the registration put it.

"Raw skeletons only" skips the fusion and imports what each sensor saw, side by side or by
the take's extrinsics (the foundation's importer, unchanged).

Interactive runs are modal: the fusion runs in a worker thread (the engine is pure numpy and
never touches bpy), a timer updates the progress bar and the status bar, Esc sets the
engine's ``cancel`` flag; nothing is written to the scene until the fusion finished, so a
cancelled import leaves the file as it was. In background mode (``blender -b``, tests,
tools/batch.py) the same steps run synchronously.

The engine's result (with its evidence cache, for Re-fuse) is kept in :data:`CACHE`, keyed
by the take's source files, never by bpy datablocks.
"""
from __future__ import annotations

import dataclasses
import json
import os
import threading
import time

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy.types import Operator

from . import bake as B
from . import import_raw

# take key -> {"take": Take, "result": FusionResult}; lost on reload (Re-fuse then re-reads)
CACHE: dict = {}
ID_KINDS = ("objects", "meshes", "actions", "collections", "cameras", "armatures")


def cache_key(paths) -> str:
    return json.dumps(sorted(os.path.abspath(os.fspath(p)) for p in paths))


class Snapshot:
    """Names of the datablocks that exist now, so everything made later can be removed,
    plus the scene settings an import changes (frame range, fps, markers)."""

    def __init__(self, scene):
        self.names = {k: set(getattr(bpy.data, k).keys()) for k in ID_KINDS}
        self.scene = scene
        self.frame = (scene.frame_start, scene.frame_end, scene.frame_current,
                      scene.render.fps, scene.render.fps_base)
        self.markers = [(m.name, m.frame) for m in scene.timeline_markers]

    def rollback(self):
        for kind in reversed(ID_KINDS):
            coll = getattr(bpy.data, kind)
            for name in [n for n in coll.keys() if n not in self.names[kind]]:
                block = coll.get(name)
                if block is not None:
                    coll.remove(block)
        sc = self.scene
        sc.frame_start, sc.frame_end = self.frame[0], self.frame[1]
        sc.render.fps, sc.render.fps_base = self.frame[3], self.frame[4]
        sc.frame_current = self.frame[2]
        sc.timeline_markers.clear()
        for name, frame in self.markers:
            sc.timeline_markers.new(name, frame=frame)


def fusion_params(method="paper", sigma=None, rho=None, sensors=(), overrides=(), **kw):
    from ..fusion.params import FusionParams
    p = FusionParams()
    upd = dict(method=method, sensors=tuple(sensors), overrides=tuple(overrides))
    if sigma is not None:
        upd["sigma"] = float(sigma)
    if rho is not None:
        upd["rho"] = float(rho)
    upd.update(kw)
    return p.with_(**upd).validate()


def registered_take(take, result):
    """A shallow copy of ``take`` whose cameras carry the registration's camera-to-world
    matrices as extrinsics, so the raw importer places each sensor where the fusion did."""
    cams = []
    names = list(result.sensor_names)
    for cam in take.cameras:
        if cam.name in names:
            E = np.asarray(result.world_from_camera[names.index(cam.name)], dtype=np.float64)
        elif cam.extrinsics is not None:
            E = np.asarray(cam.extrinsics, dtype=np.float64)
        else:
            E = None
        cams.append(dataclasses.replace(cam, extrinsics=E))
    if any(c.extrinsics is None for c in cams):
        return take            # a sensor left out and uncalibrated: side by side, as raw
    return dataclasses.replace(take, cameras=cams)


def summary_texts(result) -> dict:
    res = "; ".join(f"{k}: {v:.1f} mm" for k, v in sorted(result.residuals_mm.items()))
    return {"residuals": res or "single sensor / none",
            "warnings": "\n".join(str(w) for w in result.warnings)}


def coverage(result) -> list:
    faced = np.asarray(result.faced, dtype=bool)
    if faced.size == 0:
        return [0.0] * len(result.sensor_names)
    return [float(x) for x in faced.mean(axis=1)]


def write_settings(ob, take, result, paths, frame_start, *, method, keep_params=False):
    s = ob.skeleton_fusion
    s.is_take = True
    s.take_name = take.name
    s.source = json.dumps([os.path.abspath(os.fspath(p)) for p in paths])
    s.joint_set = take.joint_set.name
    s.fps = float(take.fps)
    s.n_frames = int(result.n_frames)
    s.frame_start = int(frame_start)
    txt = summary_texts(result)
    s.residuals_text = txt["residuals"]
    s.warnings_text = txt["warnings"]
    cov = coverage(result)
    used = {x.name: x.use for x in s.sensors}
    locks = {x.name: (x.lock_time_offset, x.time_offset_s) for x in s.sensors}
    clocks = (getattr(result, "sync", None) or {}).get("clocks", {})
    s.sensors.clear()
    for c, cam in enumerate(take.cameras):
        it = s.sensors.add()
        it.name = cam.name
        it.use = used.get(cam.name, cam.name in result.sensor_names)
        if cam.name in result.sensor_names:
            k = list(result.sensor_names).index(cam.name)
            it.coverage = cov[k]
            it.palette = B.palette_for(k)
        else:
            it.coverage = 0.0
            it.palette = ""
        # the clock in use (estimated, given or recorded); a locked value stays the user's
        lock, value = locks.get(cam.name, (False, 0.0))
        k = clocks.get(cam.name, {})
        it.lock_time_offset = lock
        it.time_offset_s = value if lock else float(k.get("time_offset_s", 0.0))
        it.clock_source = k.get("source", "")
    if not keep_params:
        p = result.params
        s.method = method
        for name in ("sigma", "rho", "min_motion_m", "occlusion_tol_m", "face_gap_frames",
                     "face_max_dist", "registration_min_s1", "tie_eps"):
            setattr(s, name, getattr(p, name))


def bake_result(context, ob, result, take_name, frame_start, created=None):
    """(Re-)bake ``result`` onto fused armature ``ob`` keeping its rest pose and floor."""
    from ..fusion import armature as A
    lengths = np.asarray(ob["sf_lengths"], dtype=np.float64)
    world = np.asarray(ob["sf_world"], dtype=np.float64).reshape(4, 4)
    b = A.bake(result.positions, result.joint_set, lengths=lengths, world=world,
               residuals=bool(ob.get("sf_residuals", True)))
    action, reused = B.write_action(ob, b, take_name, frame_start, created)
    B.store_provenance(ob, result, frame_start)
    B.set_markers(context.scene, A.source_switches(result.source), list(result.sensor_names),
                  frame_start)
    B.colour_bones(ob, context.scene.frame_current)
    return b, action, reused


def build_fused_take(context, take, result, paths, *, frame_start=1, up_axis="Y",
                     scale=1.0, floor=True, residuals=True, raw=True, hide_raw=True,
                     method="paper", progress=None):
    """Write the fused take into the scene (see the module docstring). On any error every
    datablock and scene setting it changed is restored before the error propagates."""
    from ..fusion import armature as A
    # all computation before the first datablock exists
    b0 = A.bake(result.positions, take.joint_set, up_axis=up_axis, scale=scale, floor=floor,
                residuals=residuals)
    scene = context.scene
    snap = Snapshot(scene)
    try:
        if raw:
            summary = import_raw.build_raw_take(context, registered_take(take, result),
                                                frame_start=frame_start, progress=progress)
            top = bpy.data.collections[summary["collection"]]
            # the raw skeletons live in the registration's world (Kinect axes rotated to
            # Blender by import_raw); add this take's scale and floor shift on top
            F = np.eye(4)
            F[:3, :3] *= scale
            F[:3, 3] = b0.world[:3, 3]
            for cam in summary["cameras"]:
                rig = bpy.data.objects[cam["rig"]]
                rig.matrix_world = B._m(F @ np.array(rig.matrix_world))
                if hide_raw:
                    for n in cam["joints"] + [cam["bones"]]:
                        o = bpy.data.objects[n]
                        o.hide_set(True)        # the eye in the outliner brings them back
                        o.hide_render = True
        else:
            top = bpy.data.collections.new(take.name or "Take")
            scene.collection.children.link(top)
            scene.frame_start = frame_start
            scene.frame_end = frame_start + max(result.n_frames, 1) - 1
            scene.render.fps = max(1, int(round(take.fps)))
            scene.render.fps_base = scene.render.fps / float(take.fps)
        ob = B.build_armature(context, top, f"{take.name}.Fused", b0.rig)
        ob["sf_lengths"] = [float(x) for x in b0.rig.lengths]
        ob["sf_world"] = [float(x) for x in b0.world.ravel()]
        ob["sf_residuals"] = bool(residuals)
        write_settings(ob, take, result, paths, frame_start, method=method)
        _b, action, _reused = bake_result(context, ob, result, take.name, frame_start)
        top["sf_fused"] = ob.name
        for o in context.view_layer.objects:
            o.select_set(False)
        ob.select_set(True)
        context.view_layer.objects.active = ob
    except BaseException:
        snap.rollback()
        raise
    CACHE[cache_key(paths)] = {"take": take, "result": result}
    return {"collection": top.name, "armature": ob.name, "action": action.name,
            "frames": result.n_frames, "bake": b0}


def import_take(context, paths, *, params, progress=None, cancel=None, fuse_progress=None,
                **build):
    """Read, fuse and build synchronously (what the modal operator does in steps).
    ``fuse_progress(fraction, text)`` and ``cancel()`` go to the engine, ``progress(step)``
    to the scene writer."""
    from ..fusion.readers import load_take
    from ..fusion.engine import fuse
    take = load_take(paths)
    take.timeline
    result = fuse(take, params, progress=fuse_progress, cancel=cancel)
    return build_fused_take(context, take, result, paths, progress=progress, **build)


def check_joint_set(take, expected: str):
    from ..fusion.errors import TakeError
    if expected != "AUTO" and take.joint_set.name != expected:
        raise TakeError(f"the take's joint set is {take.joint_set.name}, expected {expected} "
                        "(Import option 'Joint Set')", take.source)


class _Worker(threading.Thread):
    """Reads and fuses in the background; never touches bpy."""

    def __init__(self, paths, params, joint_set):
        super().__init__(daemon=True)
        self.paths, self.params, self.joint_set = paths, params, joint_set
        self.fraction, self.message = 0.0, "reading the take"
        self.cancel_flag = False
        self.take = self.result = self.error = None
        self.cancelled = False

    def run(self):
        from ..fusion.errors import Cancelled, TakeError
        from ..fusion.engine import fuse
        from ..fusion.readers import load_take
        try:
            take = load_take(self.paths)
            take.timeline
            check_joint_set(take, self.joint_set)
            self.message = f"fusing {take.name}"

            def progress(f, msg=""):
                self.fraction, self.message = float(f), msg or self.message
            self.result = fuse(take, self.params, progress=progress,
                               cancel=lambda: self.cancel_flag)
            self.take = take
        except Cancelled:
            self.cancelled = True
        except TakeError as e:
            self.error = str(e)
        except Exception as e:    # an engine bug: report it, never leave a half scene
            self.error = f"internal error while fusing: {type(e).__name__}: {e}"


class IMPORT_SCENE_OT_multikinect_fused(Operator, import_raw.TakeImportHelper):
    """Import a multi-Kinect take (take.json, NTU .skeleton files or Azure Kinect JSON), fuse
    its sensors into one skeleton and bake it onto an armature"""
    bl_idname = "import_scene.multikinect_fused"
    bl_label = "Import Multi-Kinect Take"
    bl_options = {'REGISTER', 'UNDO', 'PRESET'}

    raw_only: BoolProperty(
        name="Raw Skeletons Only", default=False,
        description="Skip the fusion: import what each sensor saw as animated empties")
    method: EnumProperty(
        name="Method", default="paper",
        items=[("paper", "Paper", "Face gating and the R+O+D+F score per joint (the paper)"),
               ("average", "Average", "Average of every sensor tracking the joint (baseline)")],
        description="Fusion method")
    preset: EnumProperty(
        name="Preset", default="default",
        items=[("default", "Default", "The spec's sigma/rho"),
               ("walking", "Walking", "sigma 1.2, rho 2.0"),
               ("boxing", "Boxing", "sigma 1.6, rho 3.0: fast motion")],
        description="Starting values for sigma and rho (overridden by the fields below "
                    "when they are changed)")
    sigma: FloatProperty(
        name="Sigma", default=1.2, min=0.01, soft_max=5.0,
        description="Temporal smoothness: a joint moving at most sigma times its previous "
                    "displacement scores D = 1")
    rho: FloatProperty(
        name="Rho", default=2.0, min=0.01, soft_max=10.0,
        description="Temporal smoothness: up to rho times the previous displacement scores "
                    "0.5, beyond it 0 (rho >= sigma)")
    sensors: StringProperty(
        name="Sensors", default="",
        description="Comma-separated camera names to fuse; empty uses every sensor")
    joint_set: EnumProperty(
        name="Joint Set", default="AUTO",
        items=[("AUTO", "Auto", "The joint set the take declares"),
               ("kinect_v1", "Kinect v1", "Expect Kinect v1 (20 joints)"),
               ("kinect_v2", "Kinect v2", "Expect Kinect v2 (25 joints)"),
               ("azure_kinect", "Azure Kinect", "Expect Azure Kinect (32 joints)")],
        description="Expected joint set; a take with another one is refused")
    up_axis: EnumProperty(
        name="Up Axis", default="Y",
        items=[("Y", "Y Up", "Kinect world space (y up), turned to Blender's Z up"),
               ("Z", "Z Up", "The take's world is already Z up")],
        description="Up axis of the take's world space")
    scale: FloatProperty(
        name="Scale", default=1.0, min=1e-4, soft_min=0.01, soft_max=100.0,
        description="Scale applied to the take's metres")
    floor: BoolProperty(
        name="Feet on Floor", default=True,
        description="Move the take so the floor estimated from the feet lies at Z = 0")
    residuals: BoolProperty(
        name="Exact Joint Positions", default=True,
        description="Key small per-bone locations so every bone head lands exactly on the "
                    "fused joint (off: rotations only, bones at their median length)")
    hide_raw: BoolProperty(
        name="Hide Raw Skeletons", default=True,
        description="Hide the per-sensor raw skeletons (the sensor cameras stay visible)")
    frame_start: IntProperty(
        name="Start Frame", default=1,
        description="Scene frame of the take's first timeline frame")
    spacing: FloatProperty(
        name="Sensor Spacing", default=3.0, min=0.0, soft_max=20.0, unit='LENGTH',
        subtype='DISTANCE',
        description="Raw skeletons only, no extrinsics: distance between the sensors placed "
                    "side by side")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(self, "raw_only")
        col = layout.column(heading="Fusion")
        col.active = not self.raw_only
        col.prop(self, "method")
        col.prop(self, "preset")
        col.prop(self, "sigma")
        col.prop(self, "rho")
        col.prop(self, "sensors")
        col.prop(self, "joint_set")
        col = layout.column(heading="Armature")
        col.active = not self.raw_only
        col.prop(self, "up_axis")
        col.prop(self, "scale")
        col.prop(self, "floor")
        col.prop(self, "residuals")
        col.prop(self, "hide_raw")
        layout.prop(self, "frame_start")
        sub = layout.column()
        sub.active = self.raw_only
        sub.prop(self, "spacing")

    # -- shared ---------------------------------------------------------------------------
    def _paths(self):
        return import_raw._source_paths(self)

    def _params(self):
        from ..fusion.params import PRESETS
        pre = PRESETS.get(self.preset, {})
        sigma = self.sigma if self.properties.is_property_set("sigma") else pre.get("sigma", self.sigma)
        rho = self.rho if self.properties.is_property_set("rho") else pre.get("rho", self.rho)
        extra = {k: v for k, v in pre.items() if k not in ("sigma", "rho")}
        sensors = [s.strip() for s in self.sensors.split(",") if s.strip()]
        return fusion_params(self.method, sigma, rho, sensors, **extra)

    def _build(self, context, take, result, paths):
        wm = context.window_manager
        wm.progress_begin(0, max(1, len(take.cameras) * len(take.joint_set)))
        try:
            return build_fused_take(
                context, take, result, paths, frame_start=self.frame_start,
                up_axis=self.up_axis, scale=self.scale, floor=self.floor,
                residuals=self.residuals, hide_raw=self.hide_raw, method=self.method,
                progress=wm.progress_update)
        finally:
            wm.progress_end()

    def _report_done(self, summary, take, result, seconds):
        for w in result.warnings:
            self.report({'WARNING'}, str(w))
        self.report({'INFO'}, f"Fused take {take.name}: {len(result.sensor_names)} sensors, "
                              f"{result.n_frames} frames in {seconds:.1f} s -> "
                              f"{summary['armature']} ({summary['action']})")

    def _raw(self, context, paths):
        # the foundation's importer, with its own options
        return bpy.ops.import_scene.multikinect_take(
            'EXEC_DEFAULT', filepath=paths[0] if len(paths) == 1 else "",
            directory=os.path.dirname(paths[0]) if len(paths) > 1 else "",
            files=[{"name": os.path.basename(p)} for p in paths] if len(paths) > 1 else [],
            spacing=self.spacing, frame_start=self.frame_start)

    # -- synchronous (background mode) ----------------------------------------------------
    def execute(self, context):
        from ..fusion.errors import TakeError
        paths = self._paths()
        if not paths:
            self.report({'ERROR'}, "No take selected: pick a take.json, .skeleton or .json file")
            return {'CANCELLED'}
        if self.raw_only:
            return self._raw(context, paths)
        try:
            params = self._params()
        except TakeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        if not bpy.app.background and context.window is not None:
            return self._start_modal(context, paths, params)
        t0 = time.perf_counter()
        try:
            from ..fusion.readers import load_take
            from ..fusion.engine import fuse
            take = load_take(paths)
            take.timeline
            check_joint_set(take, self.joint_set)
            result = fuse(take, params)
            summary = self._build(context, take, result, paths)
        except TakeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self._report_done(summary, take, result, time.perf_counter() - t0)
        return {'FINISHED'}

    # -- modal (interactive) --------------------------------------------------------------
    def _start_modal(self, context, paths, params):
        self._paths_list = paths
        self._t0 = time.perf_counter()
        self._worker = _Worker(paths, params, self.joint_set)
        self._worker.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0, 1000)
        wm.modal_handler_add(self)
        self._status(context, "Fusing take ... (Esc to cancel)")
        return {'RUNNING_MODAL'}

    def _status(self, context, text):
        ws = getattr(context, "workspace", None)
        if ws is not None:
            ws.status_text_set(text)

    def _finish_modal(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        self._status(context, None)

    def modal(self, context, event):
        w = self._worker
        if event.type == 'ESC':
            w.cancel_flag = True
            self._status(context, "Cancelling ...")
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        if w.is_alive():
            context.window_manager.progress_update(int(1000 * w.fraction))
            self._status(context, f"Fusing take: {100 * w.fraction:.0f} % {w.message} "
                                  "(Esc to cancel)")
            return {'RUNNING_MODAL'}
        self._finish_modal(context)
        if w.cancelled:
            self.report({'WARNING'}, "Import cancelled: the scene is unchanged")
            return {'CANCELLED'}
        if w.error is not None:
            self.report({'ERROR'}, w.error)
            return {'CANCELLED'}
        from ..fusion.errors import TakeError
        try:
            summary = self._build(context, w.take, w.result, self._paths_list)
        except TakeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self._report_done(summary, w.take, w.result, time.perf_counter() - self._t0)
        return {'FINISHED'}

    def cancel(self, context):        # window closed / operator cancelled from outside
        w = getattr(self, "_worker", None)
        if w is not None:
            w.cancel_flag = True
            self._finish_modal(context)


def menu_func_import(self, context):
    self.layout.operator(IMPORT_SCENE_OT_multikinect_fused.bl_idname,
                         text="Multi-Kinect Take (.json, .skeleton)")


classes = (IMPORT_SCENE_OT_multikinect_fused,)
