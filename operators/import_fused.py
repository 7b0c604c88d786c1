"""File > Import > Multi-Kinect Take: read a take, fuse it, bake the fused armature.

The one File > Import entry for takes (and the FileHandler for drag-and-drop). It reads the
take (``fusion.readers.load_take``), runs ``fusion.fuse`` and writes, in a new collection
named after the take:

- ``<take>.Fused``: an armature (``fusion.armature``: median-length T-pose rest, Z-up, on
  the floor) whose action ``<take>`` holds quaternion rotations + locations on every frame;
- per sensor, the raw skeleton (``operators.import_raw.build_raw_take``, hidden) and the
  sensor as a camera object, placed where the registration put it.

"Raw skeletons only" skips the fusion and imports what each sensor saw, side by side or by
the take's extrinsics (``import_raw``'s operator, with its own options).

Interactive runs are modal: the fusion runs in a worker thread (the engine is pure numpy and
never touches bpy), a timer updates the progress bar and the status bar, Esc sets the
engine's ``cancel`` flag; nothing is written to the scene until the fusion finished, so a
cancelled import leaves the file as it was. In background mode (``blender -b``, tests,
tools/batch.py) the same steps run synchronously.

Reading, fusing, the settings, the evidence cache (for Re-fuse) and the rollback on failure
are the take session's (``operators/session.py``); the fusion options are generated from
``fusion.params.SPEC`` (those with ``on_import``).
"""
from __future__ import annotations

import dataclasses
import os
import threading
import time

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy.types import Operator

from . import bake as B
from . import import_raw, param_props, session
from ..fusion.params import SPEC

# the fusion parameters offered in the import dialog
IMPORT_PARAMS = tuple(p for p in SPEC if p.on_import)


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


def build_fused_take(context, take, result, paths, *, frame_start=1, up_axis="Y",
                     scale=1.0, floor=True, residuals=True, raw=True, hide_raw=True,
                     progress=None, scene_rate='KEEP', markers='RANGES', lean_keys=False,
                     key_tolerance_m=0.001):
    """Write the fused take into the scene (see the module docstring). On any error every
    datablock and scene setting it changed is restored before the error propagates.

    The scene's frame rate stays (``scene_rate`` 'KEEP': the take is resampled to it) unless
    'TAKE'; its frame range only grows; the take's markers are its own."""
    from ..fusion import armature as A
    from ..fusion import scene_time
    scene = context.scene
    # all computation before the first datablock exists
    ratio, set_rate, rate_warning = session.plan_rate(scene, take.fps, scene_rate)
    positions, _src = session.scene_rate_arrays(result, ratio)
    b0 = A.bake(positions, take.joint_set, up_axis=up_axis, scale=scale, floor=floor,
                residuals=residuals)
    n_scene = scene_time.scene_frame_count(result.n_frames, ratio)
    rollback = session.Rollback(scene)
    try:
        if set_rate:
            session.set_scene_rate(scene, take.fps)
        if raw:
            summary = import_raw.build_raw_take(context, registered_take(take, result),
                                                frame_start=frame_start, progress=progress,
                                                ratio=ratio, set_frame_range=False)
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
        session.extend_range(scene, frame_start, frame_start + max(n_scene, 1) - 1)
        ob = B.build_armature(context, top, f"{take.name}.Fused", b0.rig)
        ob["sf_lengths"] = [float(x) for x in b0.rig.lengths]
        ob["sf_world"] = [float(x) for x in b0.world.ravel()]
        ob["sf_residuals"] = bool(residuals)
        ob["sf_frame_ratio"] = float(ratio)
        ob["sf_scene_fps"] = float(session.scene_fps(scene))
        ob["sf_marker_ns"] = top.name
        session.write_settings(ob, take, result, paths, frame_start)
        s = ob.skeleton_fusion
        s.markers, s.lean_keys, s.key_tolerance_m = markers, bool(lean_keys), key_tolerance_m
        _b, action, _reused = session.bake_result(context, ob, result, take.name, frame_start)
        top["sf_fused"] = ob.name
        for o in context.view_layer.objects:
            o.select_set(False)
        ob.select_set(True)
        context.view_layer.objects.active = ob
    except BaseException:
        rollback.restore()
        raise
    session.remember(paths, take, result)
    return {"collection": top.name, "armature": ob.name, "action": action.name,
            "frames": result.n_frames, "bake": b0, "take": take, "result": result,
            "warnings": [rate_warning] if rate_warning else []}


def import_take(context, paths, *, params, progress=None, cancel=None, fuse_progress=None,
                joint_set="AUTO", **build):
    """Read, fuse and build synchronously (what the modal operator does in steps).
    ``fuse_progress(fraction, text)`` and ``cancel()`` go to the engine, ``progress(step)``
    to the scene writer. Returns build_fused_take's summary."""
    take, result = session.read_and_fuse(paths, params, progress=fuse_progress, cancel=cancel,
                                         joint_set=joint_set)
    return build_fused_take(context, take, result, paths, progress=progress, **build)


class _Worker(threading.Thread):
    """Reads and fuses in the background; never touches bpy. Afterwards: ``result``, or
    ``cancelled``, or ``error`` (a TakeError's message), or ``exc_info`` (any other exception,
    re-raised by the operator so it is reported as an internal error)."""

    def __init__(self, paths, params, joint_set):
        super().__init__(daemon=True)
        self.paths, self.params, self.joint_set = paths, params, joint_set
        self.fraction, self.message = 0.0, "reading the take"
        self.cancel_flag = False
        self.take = self.result = self.error = self.exc = None
        self.cancelled = False

    def _progress(self, fraction, message=""):
        self.fraction, self.message = float(fraction), message or self.message

    def run(self):
        from ..fusion.errors import Cancelled, TakeError
        try:
            self.take, self.result = session.read_and_fuse(
                self.paths, self.params, progress=self._progress,
                cancel=lambda: self.cancel_flag, joint_set=self.joint_set)
        except Cancelled:
            self.cancelled = True
        except TakeError as e:
            self.error = str(e)
        except Exception as e:    # a bug: the operator reports it with this traceback
            self.exc = e


class IMPORT_SCENE_OT_multikinect_fused(Operator, import_raw.TakeImportHelper):
    """Import a multi-Kinect take (take.json, NTU .skeleton files or Azure Kinect JSON), fuse
    its sensors into one skeleton and bake it onto an armature"""
    bl_idname = "import_scene.multikinect_fused"
    bl_label = "Import Multi-Kinect Take"
    bl_options = {'REGISTER', 'UNDO', 'PRESET'}

    raw_only: BoolProperty(
        name="Raw Skeletons Only", default=False,
        description="Skip the fusion: import what each sensor saw as animated empties")
    preset: EnumProperty(
        name="Preset", default="default", items=param_props.preset_items(),
        description="Starting values for the fusion parameters (overridden by the fields "
                    "below when they are changed)")
    # + one property per parameter in IMPORT_PARAMS (param_props.annotate, below the class)
    sensors: StringProperty(
        name="Sensors", default="",
        description="Comma-separated camera names to fuse; empty uses every sensor")
    joint_set: EnumProperty(
        name="Joint Set", default="AUTO", items=param_props.joint_set_items(),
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
    scene_rate: EnumProperty(
        name="Frame Rate", default='KEEP', items=import_raw.SCENE_RATE_ITEMS,
        description="Keep the scene's frame rate (the take is resampled to it) or set the "
                    "scene to the take's")
    markers: EnumProperty(
        name="Markers", default='RANGES',
        items=[('RANGES', "Sensor Ranges", "One timeline marker per range of frames in "
                                           "which one sensor provides most joints"),
               ('NONE', "None", "No timeline markers")],
        description="Timeline markers of this take (named after it)")
    lean_keys: BoolProperty(
        name="Lean Keys", default=False,
        description="Key only what changed: drop every key the motion does not need, "
                    "keeping every bone within the tolerance of the full bake")
    key_tolerance_m: FloatProperty(
        name="Key Tolerance", default=0.001, min=1e-5, soft_max=0.02, precision=4,
        subtype='DISTANCE', unit='LENGTH',
        description="Lean Keys: the farthest any bone head or tail may move from the full "
                    "bake")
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
        col.prop(self, "preset")
        for p in IMPORT_PARAMS:
            col.prop(self, p.name)
        col.prop(self, "sensors")
        col.prop(self, "joint_set")
        col = layout.column(heading="Armature")
        col.active = not self.raw_only
        col.prop(self, "up_axis")
        col.prop(self, "scale")
        col.prop(self, "floor")
        col.prop(self, "residuals")
        col.prop(self, "hide_raw")
        col.prop(self, "lean_keys")
        sub = col.column()
        sub.active = self.lean_keys
        sub.prop(self, "key_tolerance_m")
        col = layout.column(heading="Scene")
        col.prop(self, "frame_start")
        col.prop(self, "scene_rate")
        col.prop(self, "markers")
        sub = layout.column()
        sub.active = self.raw_only
        sub.prop(self, "spacing")

    def _params(self):
        sensors = tuple(s.strip() for s in self.sensors.split(",") if s.strip())
        return session.params_from_options(self, [p.name for p in IMPORT_PARAMS], self.preset,
                                           sensors=sensors)

    def _build(self, context, take, result, paths):
        wm = context.window_manager
        wm.progress_begin(0, max(1, len(take.cameras) * len(take.joint_set)))
        try:
            return build_fused_take(
                context, take, result, paths, frame_start=self.frame_start,
                up_axis=self.up_axis, scale=self.scale, floor=self.floor,
                residuals=self.residuals, hide_raw=self.hide_raw,
                progress=wm.progress_update, scene_rate=self.scene_rate,
                markers=self.markers, lean_keys=self.lean_keys,
                key_tolerance_m=self.key_tolerance_m)
        finally:
            wm.progress_end()

    def _report_done(self, summary, seconds):
        take, result = summary["take"], summary["result"]
        for w in [*result.warnings, *summary.get("warnings", ())]:
            self.report({'WARNING'}, str(w))
        self.report({'INFO'}, f"Fused take {take.name}: {len(result.sensor_names)} sensors, "
                              f"{result.n_frames} frames in {seconds:.1f} s -> "
                              f"{summary['armature']} ({summary['action']})")
        return {'FINISHED'}

    # -- synchronous (background mode) ----------------------------------------------------
    @session.guarded
    def execute(self, context):
        paths = import_raw._source_paths(self)
        if not paths:
            self.report({'ERROR'}, "No take selected: pick a take.json, .skeleton or .json file")
            return {'CANCELLED'}
        if self.raw_only:
            return import_raw.import_raw_take(context, paths, report=self.report,
                                              spacing=self.spacing,
                                              frame_start=self.frame_start,
                                              scene_rate=self.scene_rate)
        params = self._params()
        if not bpy.app.background and context.window is not None:
            return self._start_modal(context, paths, params)
        t0 = time.perf_counter()
        take, result = session.read_and_fuse(paths, params, joint_set=self.joint_set)
        summary = self._build(context, take, result, paths)
        return self._report_done(summary, time.perf_counter() - t0)

    # -- modal (interactive) --------------------------------------------------------------
    def _start_modal(self, context, paths, params):
        self._paths_list = paths
        self._t0 = time.perf_counter()
        self._worker = _Worker(paths, params, self.joint_set)
        self._worker.start()
        wm = context.window_manager
        self._wm, self._ws = wm, getattr(context, "workspace", None)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0, 1000)
        wm.modal_handler_add(self)
        self._status("Fusing take ... (Esc to cancel)")
        return {'RUNNING_MODAL'}

    def _status(self, text):
        if self._ws is not None:
            self._ws.status_text_set(text)

    def cleanup(self):
        """Stop the worker and remove the timer, progress and status text (idempotent)."""
        w = getattr(self, "_worker", None)
        if w is not None:
            w.cancel_flag = True
        timer = getattr(self, "_timer", None)
        if timer is not None:
            self._timer = None
            self._wm.event_timer_remove(timer)
            self._wm.progress_end()
            self._status(None)

    @session.guarded(rollback=False)      # build_fused_take rolls back its own writes
    def modal(self, context, event):
        w = self._worker
        if event.type == 'ESC':
            w.cancel_flag = True
            self._status("Cancelling ...")
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        if w.is_alive():
            context.window_manager.progress_update(int(1000 * w.fraction))
            self._status(f"Fusing take: {100 * w.fraction:.0f} % {w.message} (Esc to cancel)")
            return {'RUNNING_MODAL'}
        self.cleanup()
        if w.cancelled:
            self.report({'WARNING'}, "Import cancelled: the scene is unchanged")
            return {'CANCELLED'}
        if w.error is not None:
            self.report({'ERROR'}, w.error)
            return {'CANCELLED'}
        if w.exc is not None:
            raise w.exc
        summary = self._build(context, w.take, w.result, self._paths_list)
        return self._report_done(summary, time.perf_counter() - self._t0)

    def cancel(self, context):        # window closed / operator cancelled from outside
        self.cleanup()


param_props.annotate(IMPORT_SCENE_OT_multikinect_fused, IMPORT_PARAMS)


def menu_func_import(self, context):
    self.layout.operator(IMPORT_SCENE_OT_multikinect_fused.bl_idname,
                         text="Multi-Kinect Take (.json, .skeleton)")


classes = (IMPORT_SCENE_OT_multikinect_fused,)
