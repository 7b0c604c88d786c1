"""File > Import > Multi-Kinect Take: each camera's raw skeleton as animated empties.

A thin operator: ``fusion.readers.load_take`` reads and validates everything, then
:func:`build_raw_take` writes the scene. Per camera it makes, in a child collection of a new
collection named after the take:

- ``<camera>``: an empty at the sensor's pose (the take's extrinsics, else side by side);
- ``<camera>.sensor``: a camera object with the depth camera's field of view, looking where
  the sensor looks;
- ``<camera>.<Joint>``: one empty per joint, children of the sensor empty, whose location is
  keyed at every timeline frame the camera saw the actor's joint (a custom property
  ``state`` keys the SDK tracking state 0/1/2 on every frame, constant interpolation);
- ``<camera>.bones``: a wire mesh, one edge per bone, whose vertices are hooked to the joint
  empties, so the skeleton reads as sticks while scrubbing.

Names may get Blender's ``.001`` suffixes on a second import; every object carries custom
properties ``sf_camera``, ``sf_role`` (rig / sensor / joint / bones) and, for joints,
``sf_joint``, so code finds them without relying on names. The take collection carries
``sf_source``, ``sf_joint_set``, ``sf_fps`` and ``sf_frame_start``.

Axes. Kinect camera space is +x to the sensor's left, +y up, +z forward out of the sensor.
Blender is Z-up; the sensor looks along Blender +Y, so an actor facing the sensor faces
Blender -Y (the "front" view, as Blender characters face). The conversion is the proper
rotation (det +1, not a mirror)::

    (x, y, z)_kinect -> (-x, z, y)_blender          KINECT_TO_BLENDER below

A take's extrinsics E (camera-to-world, Kinect-style y-up world) become the sensor empty's
matrix ``R E R^T`` with R that rotation, so a joint p keyed in the sensor's (converted) space
lands at ``R E p`` in Blender's world.
"""
from __future__ import annotations

import math
import os

import bpy
import numpy as np
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       IntProperty, StringProperty)
from bpy.types import Operator, OperatorFileListElement
from bpy_extras.io_utils import ImportHelper
from mathutils import Matrix

from . import compat, session

KINECT_TO_BLENDER = np.array([[-1.0, 0.0, 0.0],
                              [0.0, 0.0, 1.0],
                              [0.0, 1.0, 0.0]])


def kinect_to_blender(points) -> np.ndarray:
    """(..., 3) Kinect-space points -> Blender Z-up coordinates (see module docstring)."""
    return np.asarray(points, dtype=np.float64) @ KINECT_TO_BLENDER.T


def sensor_matrices(take, spacing: float) -> list:
    """4x4 Blender-world matrix of each camera's sensor empty.

    With extrinsics on every camera: ``R E R^T``. Otherwise the sensors stand side by side
    along Blender X, ``spacing`` metres apart, centred on the origin (the raw skeletons are
    not registered yet: each sits in front of its own sensor).
    """
    R4 = np.eye(4)
    R4[:3, :3] = KINECT_TO_BLENDER
    out = []
    n = len(take.cameras)
    for i, cam in enumerate(take.cameras):
        if take.calibrated:
            out.append(R4 @ np.asarray(cam.extrinsics, dtype=np.float64) @ R4.T)
        else:
            m = np.eye(4)
            m[0, 3] = (i - (n - 1) / 2.0) * spacing
            out.append(m)
    return out


def _tag(ob, camera, role, joint=None):
    """Custom properties that identify what an object is, whatever Blender renamed it to."""
    ob["sf_camera"] = camera
    ob["sf_role"] = role
    if joint is not None:
        ob["sf_joint"] = joint


def _new_empty(name, collection, display, size, parent=None):
    ob = bpy.data.objects.new(name, None)
    ob.empty_display_type = display
    ob.empty_display_size = size
    collection.objects.link(ob)
    if parent is not None:
        ob.parent = parent
    return ob


SCENE_RATE_ITEMS = [
    ('KEEP', "Keep Scene's", "Keep the scene's frame rate: the take is resampled so its keys "
                             "play at the take's real times (as Blender's BVH import does)"),
    ('TAKE', "Take's", "Set the scene's frame rate to the take's (left as it is when another "
                       "take in the scene was placed at the current rate)")]


def _scene_samples(take, ratio):
    """([(positions, states, rows)] per camera at the scene's frames, scene frame count)."""
    from ..fusion import scene_time
    out = []
    for c in range(len(take.cameras)):
        # what the sensor saw: its nearest recorded frame, not a skeleton interpolated
        # between two of them (the fusion interpolates; the raw import shows the data)
        pos, states, rows = take.aligned(c, interpolate=False)
        out.append((scene_time.resample_linear(pos, ratio),
                    scene_time.resample_nearest(states, ratio), rows))
    return out, scene_time.scene_frame_count(take.timeline.n_frames, ratio)


def build_raw_take(context, take, *, spacing=3.0, frame_start=1, set_frame_range=True,
                   progress=None, ratio=1.0, fps=None) -> dict:
    """Write ``take``'s raw per-camera skeletons into the scene. Returns a summary dict
    (collection name, per camera object names and key counts). On any exception every
    datablock made so far is removed and the scene's frame range and rate restored before the
    exception propagates.

    ``ratio`` (take fps / scene fps) resamples the keys to the scene's frames;
    ``set_frame_range`` grows the scene's range to hold the take (it never shrinks);
    ``fps`` (None: unchanged) sets the scene's frame rate."""
    js = take.joint_set
    # Everything computed before the first datablock exists.
    aligned, T = _scene_samples(take, ratio)
    mats = sensor_matrices(take, spacing)
    frames = frame_start + np.arange(T, dtype=np.float64)
    edges = [(i, p) for i, p in enumerate(js.parents) if p >= 0]

    rollback = session.Rollback(context.scene)
    summary = {"collection": None, "cameras": [], "frames": T,
               "frame_start": frame_start}
    try:
        top = bpy.data.collections.new(take.name or "Take")
        context.scene.collection.children.link(top)
        summary["collection"] = top.name
        top["sf_source"] = take.source
        top["sf_joint_set"] = js.name
        top["sf_fps"] = float(take.fps)
        top["sf_frame_start"] = int(frame_start)
        step = 0
        for c, cam in enumerate(take.cameras):
            pos, states, _rows = aligned[c]
            pos_b = kinect_to_blender(pos)                  # (T, J, 3) in the sensor's space
            sub = bpy.data.collections.new(f"{top.name}.{cam.name}")
            top.children.link(sub)
            rig = _new_empty(cam.name, sub, 'PLAIN_AXES', 0.2)
            # (a plain nested list would be silently ignored here; a Matrix is taken by rows)
            rig.matrix_world = Matrix(mats[c].tolist())
            _tag(rig, cam.name, "rig")

            K = cam.depth_intrinsics
            cdata = bpy.data.cameras.new(f"{cam.name}.sensor")
            cdata.sensor_fit = 'HORIZONTAL'
            cdata.angle = 2.0 * math.atan(K.width / (2.0 * K.fx))
            cdata.display_size = 0.2
            cam_ob = bpy.data.objects.new(f"{cam.name}.sensor", cdata)
            sub.objects.link(cam_ob)
            cam_ob.parent = rig
            _tag(cam_ob, cam.name, "sensor")
            # A Blender camera looks down its -Z with +Y up: turn it to look along +Y, Z up.
            cam_ob.rotation_euler = (math.pi / 2, 0.0, 0.0)

            joints = []
            n_keys = 0
            for j, jname in enumerate(js.names):
                ob = _new_empty(f"{cam.name}.{jname}", sub, 'SPHERE', 0.025, rig)
                _tag(ob, cam.name, "joint", jname)
                ob["state"] = 0
                act = compat.ensure_action(ob, f"{cam.name}.{jname}")
                for axis in range(3):
                    fc = compat.fcurve(act, ob, "location", axis, group="Location")
                    n_keys += compat.write_keys(fc, frames, pos_b[:, j, axis])
                fc = compat.fcurve(act, ob, '["state"]', 0, group="State")
                compat.write_keys(fc, frames, states[:, j].astype(np.float64), 'CONSTANT')
                joints.append(ob)
                step += 1
                if progress is not None:
                    progress(step)

            mesh = bpy.data.meshes.new(f"{cam.name}.bones")
            mesh.from_pydata([(0.0, 0.0, 0.0)] * len(js), edges, [])
            mesh.update()
            sticks = bpy.data.objects.new(f"{cam.name}.bones", mesh)
            sub.objects.link(sticks)
            sticks.parent = rig
            _tag(sticks, cam.name, "bones")
            # Vertices sit at the origin; each hook moves its vertex onto its joint empty.
            for j, ob in enumerate(joints):
                hook = sticks.modifiers.new(name=js.names[j], type='HOOK')
                hook.object = ob
                hook.vertex_indices_set([j])

            summary["cameras"].append({
                "name": cam.name, "collection": sub.name, "rig": rig.name,
                "sensor": cam_ob.name, "bones": sticks.name,
                "joints": [ob.name for ob in joints], "location_keys": n_keys})

        if fps is not None:
            session.set_scene_rate(context.scene, fps)
        if set_frame_range and T > 0:
            session.extend_range(context.scene, frame_start, frame_start + T - 1)
    except BaseException:
        rollback.restore()
        raise
    return summary


def _source_paths(op) -> list:
    """The files the user picked: several from ``files`` + ``directory``, else ``filepath``."""
    names = [f.name for f in op.files if f.name]
    if names and op.directory:
        return [os.path.join(op.directory, n) for n in names]
    if op.filepath:
        return [op.filepath]
    if op.directory:  # a take folder
        return [op.directory]
    return []


class TakeImportHelper(ImportHelper):
    """What every take import operator shares: the file browser (one take.json or take
    folder, or several NTU / Azure files), the poll and the drag-and-drop popup."""
    filter_glob: StringProperty(default="*.json;*.skeleton", options={'HIDDEN'})
    files: CollectionProperty(type=OperatorFileListElement,
                              options={'HIDDEN', 'SKIP_SAVE'})
    directory: StringProperty(subtype='DIR_PATH', options={'HIDDEN', 'SKIP_SAVE'})

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            cls.poll_message_set("Needs a scene to import into")
            return False
        if context.mode != 'OBJECT':
            cls.poll_message_set("Switch to Object Mode to import a take")
            return False
        return True

    @session.guarded
    def invoke(self, context, event):
        # Dropped on the viewport (FileHandler): the paths are set, confirm in a popup.
        if self.properties.is_property_set("filepath") or (
                self.properties.is_property_set("files") and len(self.files)):
            return self.invoke_popup(context)
        return ImportHelper.invoke(self, context, event)


class IMPORT_SCENE_OT_multikinect_take(Operator, TakeImportHelper):
    """Import a multi-Kinect take's raw per-camera skeletons (take.json, NTU .skeleton files
    or Azure Kinect body-tracking JSON) as animated empties"""
    bl_idname = "import_scene.multikinect_take"
    bl_label = "Import Multi-Kinect Take"
    bl_options = {'REGISTER', 'UNDO', 'PRESET'}

    spacing: FloatProperty(
        name="Sensor Spacing", default=3.0, min=0.0, soft_max=20.0, unit='LENGTH',
        description="Distance between the sensors placed side by side when the take has no "
                    "extrinsics (uncalibrated raw skeletons are not registered yet)")
    frame_start: IntProperty(
        name="Start Frame", default=1,
        description="Scene frame of the take's first timeline frame")
    set_frame_range: BoolProperty(
        name="Extend Scene Range", default=True,
        description="Grow the scene's frame range to hold the take (it never shrinks)")
    scene_rate: EnumProperty(
        name="Frame Rate", default='KEEP', items=SCENE_RATE_ITEMS,
        description="Keep the scene's frame rate (the take is resampled to it) or set the "
                    "scene to the take's")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(self, "spacing")
        layout.prop(self, "frame_start")
        layout.prop(self, "set_frame_range")
        layout.prop(self, "scene_rate")

    @session.guarded
    def execute(self, context):
        paths = _source_paths(self)
        if not paths:
            self.report({'ERROR'}, "No take selected: pick a take.json, .skeleton or .json file")
            return {'CANCELLED'}
        return import_raw_take(context, paths, report=self.report, spacing=self.spacing,
                               frame_start=self.frame_start,
                               set_frame_range=self.set_frame_range,
                               scene_rate=self.scene_rate)


def import_raw_take(context, paths, *, report, status=None, spacing=3.0, frame_start=1,
                    set_frame_range=True, scene_rate='KEEP') -> set:
    """Read the take at ``paths`` and build its raw skeletons (the raw import operator, and the
    fused one's "Raw Skeletons Only"). Errors raise (the operator's ``guarded`` reports them); ``report`` gets the
    warnings and the summary. Returns ``{'FINISHED'}``."""
    from ..fusion.errors import TakeError
    from ..fusion.readers import load_take
    status = status or _StatusText(context)
    try:
        status.set(f"Reading take {os.path.basename(paths[0])} ...")
        take = load_take(paths)
        n_frames = take.timeline.n_frames     # bad timing: TakeError before anything exists
        if n_frames == 0:
            raise TakeError("no camera of this take saw a body (every skeleton stream is "
                            "empty); nothing to import", take.source)
        wm = context.window_manager
        wm.progress_begin(0, max(1, len(take.cameras) * len(take.joint_set)))
        try:
            status.set(f"Importing take {take.name}: {len(take.cameras)} cameras, "
                       f"{n_frames} frames")
            ratio, set_rate, why = session.plan_rate(context.scene, take.fps, scene_rate)
            if why:
                report({'WARNING'}, why)
            summary = build_raw_take(context, take, spacing=spacing, frame_start=frame_start,
                                     set_frame_range=set_frame_range,
                                     progress=wm.progress_update, ratio=ratio,
                                     fps=float(take.fps) if set_rate else None)
        finally:
            wm.progress_end()
    finally:
        status.clear()
    for w in take.warnings:
        report({'WARNING'}, str(w))
    report({'INFO'}, f"Imported take {summary['collection']}: "
                     f"{len(summary['cameras'])} cameras, {summary['frames']} frames")
    return {'FINISHED'}


class _StatusText:
    """The status-bar message while importing (no-op in background mode)."""

    def __init__(self, context):
        self.ws = getattr(context, "workspace", None)

    def set(self, text):
        if self.ws is not None:
            self.ws.status_text_set(text)

    def clear(self):
        if self.ws is not None:
            self.ws.status_text_set(None)


def menu_func_import(self, context):
    self.layout.operator(IMPORT_SCENE_OT_multikinect_take.bl_idname,
                         text="Multi-Kinect Take (.json, .skeleton)")


classes = (IMPORT_SCENE_OT_multikinect_take,)
