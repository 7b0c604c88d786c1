"""Retarget to Character, bone-map presets, and FBX / BVH export of a motion.

The maths is ``fusion.retarget``; this module reads the two armatures into plain arrays,
writes the solved channels as one new action on the character (bulk keys through
``compat``) and runs Blender's own exporters with settings that re-import cleanly.

Nothing else is created: no constraints, no helper objects, no NLA bake. The character's
previous action is left untouched (kept alive in ``sf_previous_actions``, as the fused bake
does) and a failed run removes what it made before the error is reported.
"""
from __future__ import annotations

import json

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty
from bpy.types import Operator

from . import compat, session

OWNER = "skeleton_fusion"
RIGIFY_FK_SWITCHES = ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L",
                      "thigh_parent.R")


def _error():
    from ..fusion.errors import TakeError
    return TakeError


# ----------------------------------------------------------------------------------------
# reading armatures

def _constraint_dict(ob, c) -> dict:
    d = {"type": c.type, "name": c.name, "influence": float(c.influence) if not c.mute else 0.0,
         "owner_space": getattr(c, "owner_space", "WORLD"),
         "target_space": getattr(c, "target_space", "WORLD"),
         "mix_mode": getattr(c, "mix_mode", "REPLACE")}
    for k in ("use_x", "use_y", "use_z"):
        if hasattr(c, k):
            d[k] = bool(getattr(c, k))
    if hasattr(c, "invert_x") and any(getattr(c, f"invert_{a}") for a in "xyz"):
        d["type"] = c.type + "_INVERTED"           # not emulated: reported
    tgt = getattr(c, "target", None)
    if c.type == "ARMATURE":
        d["targets"] = [(t.subtarget, float(t.weight)) for t in c.targets
                        if t.target == ob]
        if any(t.target != ob for t in c.targets):
            d["type"] = "ARMATURE_OTHER_OBJECT"
    elif tgt is not None:
        if tgt == ob:
            d["subtarget"] = getattr(c, "subtarget", "")
            if getattr(c, "head_tail", 0.0):
                d["type"] = c.type + "_HEAD_TAIL"
        else:
            d["type"] = c.type + "_OTHER_OBJECT"
    return d


def rig_spec(ob):
    """``fusion.retarget.RigSpec`` of armature object ``ob`` (rest in armature space)."""
    from ..fusion.retarget import RigSpec
    bones = list(ob.data.bones)
    names = [b.name for b in bones]
    idx = {n: i for i, n in enumerate(names)}
    parents = [idx[b.parent.name] if b.parent else -1 for b in bones]
    rest = np.array([np.array(b.matrix_local) for b in bones]).reshape(len(bones), 4, 4)
    lengths = [b.length for b in bones]
    inherit = [bool(b.use_inherit_rotation) for b in bones]
    cons, modes = [], []
    for n in names:
        pb = ob.pose.bones[n]
        cons.append([_constraint_dict(ob, c) for c in pb.constraints])
        modes.append(pb.rotation_mode)
    return RigSpec(names, parents, rest, lengths, inherit, cons, modes)


def action_frames(action):
    f0, f1 = action.frame_range
    return int(round(f0)), int(round(f1))


def read_channels(ob, action, spec, frames):
    """({bone index: (T, 4) quaternion}, {bone index: (T, 3) location}) sampled at
    ``frames`` from ``action``'s keys (linear between keys; our bakes key every frame)."""
    from ..fusion.armature import quat_from_matrix
    from ..fusion.retarget import matrix_from_euler
    curves = {}
    for fc in compat.action_fcurves(action, ob):
        curves[(fc.data_path, fc.array_index)] = fc
    frames = np.asarray(frames, dtype=np.float64)

    def sample(path, i, default):
        fc = curves.get((path, i))
        if fc is None or not len(fc.keyframe_points):
            return np.full(frames.shape, default)
        kf, kv = compat.read_keys(fc)
        if kf.size == frames.size and np.allclose(kf, frames):
            return kv
        return np.interp(frames, kf, kv)
    quats, locs = {}, {}
    for b, n in enumerate(spec.names):
        base = f'pose.bones["{n}"]'
        mode = spec.rotation_modes[b]
        has = lambda p: any((f"{base}.{p}", i) in curves for i in range(4))  # noqa: E731
        if mode == "QUATERNION" and has("rotation_quaternion"):
            q = np.stack([sample(f"{base}.rotation_quaternion", i, d)
                          for i, d in enumerate((1.0, 0.0, 0.0, 0.0))], axis=-1)
            quats[b] = q / np.linalg.norm(q, axis=-1, keepdims=True)
        elif mode in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX") and has("rotation_euler"):
            e = np.stack([sample(f"{base}.rotation_euler", i, 0.0) for i in range(3)], axis=-1)
            quats[b] = quat_from_matrix(matrix_from_euler(e, mode))
        if has("location"):
            locs[b] = np.stack([sample(f"{base}.location", i, 0.0) for i in range(3)], axis=-1)
    return quats, locs


# ----------------------------------------------------------------------------------------
# bone maps: the panel's list, presets

def stored_map(ob) -> dict:
    """The bone map edited in the panel for ``ob`` ({} when none)."""
    st = getattr(ob, "skeleton_fusion_retarget", None)
    if st is None:
        return {}
    return {it.bone: it.segment for it in st.bone_map if it.segment and it.segment != 'NONE'}


def bone_map_for(ob, use_stored=True) -> tuple:
    """(kind, {bone: segment}) for ``ob``: the panel's map when it has one, else detected."""
    from ..fusion import retarget as RT
    names = [b.name for b in ob.data.bones]
    if use_stored:
        m = stored_map(ob)
        if m:
            st = ob.skeleton_fusion_retarget
            return (st.rig_kind or "custom"), RT.validate_map(m, names)
    idx = {n: i for i, n in enumerate(names)}
    parents = [idx[b.parent.name] if b.parent else -1 for b in ob.data.bones]
    return RT.detect_map(names, parents)


def fill_stored_map(ob, kind, bone_map):
    """Show ``bone_map`` in the panel's list: every bone, mapped or not."""
    st = ob.skeleton_fusion_retarget
    st.bone_map.clear()
    for b in ob.data.bones:
        it = st.bone_map.add()
        it.bone = b.name
        it.name = b.name
        it.segment = bone_map.get(b.name, 'NONE')
    st.rig_kind = kind


# ----------------------------------------------------------------------------------------
# the retarget

def _armature(name, what):
    TakeError = _error()
    ob = bpy.data.objects.get(name) if name else None
    if ob is None:
        raise TakeError(f"{what}: no object named {name!r}")
    if ob.type != 'ARMATURE':
        raise TakeError(f"{what}: {name!r} is a {ob.type.lower()}, not an armature")
    return ob


def _unique_action_name(base: str) -> str:
    name, k = base, 1
    while name in bpy.data.actions:
        name = f"{base}.{k:03d}"
        k += 1
    return name


def solve(source, target, options, use_stored=True):
    """Everything computed, nothing written: (result, target spec, frames, kind, map)."""
    from ..fusion import retarget as RT
    TakeError = _error()
    ad = source.animation_data
    if ad is None or ad.action is None:
        raise TakeError(f"source {source.name!r} has no action to retarget")
    act = ad.action
    f0, f1 = action_frames(act)
    frames = np.arange(f0, f1 + 1, dtype=np.float64)
    sspec = rig_spec(source)
    _sk, smap = RT.detect_map(sspec.names, sspec.parents)
    kind, tmap = bone_map_for(target, use_stored)
    tspec = rig_spec(target)
    q, l = read_channels(source, act, sspec, frames)
    Wt = np.array(target.matrix_world)
    Ws = np.array(source.matrix_world)
    to_t = np.linalg.inv(Wt) @ Ws
    up = np.linalg.inv(Wt)[:3, :3] @ np.array([0.0, 0.0, 1.0])
    fps = keys_fps(source)
    if fps is None:
        r = bpy.context.scene.render
        fps = r.fps / r.fps_base
    opts = RT.RetargetOptions(**{name: bool(options[name]) for name, *_ in RETARGET_OPTIONS
                                 if name in options},
                              up=tuple(up / np.linalg.norm(up)), fps=fps)
    res = RT.retarget(sspec, smap, q, l, tspec, tmap, opts, src_to_tgt=to_t)
    return res, tspec, frames, kind, tmap, act


def write_retarget(target, res, tspec, frames, kind, action_name):
    """One new action on ``target`` with the solved channels; returns it."""
    from ..fusion import retarget as RT
    from ..fusion.armature import matrix_from_quat
    ad = target.animation_data
    old = ad.action if ad is not None else None
    old_slot = ad.action_slot if (ad is not None and compat.SLOTTED) else None
    action = None
    try:
        if old is not None:
            prev = list(target.get("sf_previous_actions", []))
            if old not in prev:
                prev.append(old)
            target["sf_previous_actions"] = prev
        action = compat.ensure_action(target, _unique_action_name(action_name))
        for b, q in res.quats.items():
            n = tspec.names[b]
            pb = target.pose.bones[n]
            base = f'pose.bones["{n}"]'
            mode = pb.rotation_mode
            if mode == 'QUATERNION':
                chans = ("rotation_quaternion", q)
            elif mode == 'AXIS_ANGLE':
                chans = ("rotation_axis_angle", RT.axis_angle_from_quat(q))
            else:
                chans = ("rotation_euler", RT.euler_from_matrix(matrix_from_quat(q), mode))
            path, vals = chans
            for i in range(vals.shape[1]):
                compat.write_keys(compat.fcurve(action, target, f"{base}.{path}", i, group=n),
                                  frames, vals[:, i], 'LINEAR')
        for b, loc in res.locs.items():
            n = tspec.names[b]
            for i in range(3):
                compat.write_keys(compat.fcurve(action, target, f'pose.bones["{n}"].location',
                                                i, group=n), frames, loc[:, i], 'LINEAR')
        if kind == "rigify":
            # the solve drives the FK controls: switch every limb to FK for this action
            for n in RIGIFY_FK_SWITCHES:
                pb = target.pose.bones.get(n)
                if pb is not None and "IK_FK" in pb.keys():
                    fc = compat.fcurve(action, target, f'pose.bones["{n}"]["IK_FK"]', 0, group=n)
                    compat.write_keys(fc, frames, np.ones_like(frames), 'CONSTANT')
        action["sf_owner"] = OWNER
        action["sf_retarget_rig"] = kind
        return action
    except Exception:
        if action is not None:
            compat.remove_action(action)
        if old is not None:
            compat.assign_action(target, old)
            if old_slot is not None:
                target.animation_data.action_slot = old_slot
        raise


def retarget_objects(context, source_name, target_name, options=None, use_stored=True):
    """Retarget ``source_name``'s action onto ``target_name``: (action, result)."""
    TakeError = _error()
    source = _armature(source_name, "source")
    target = _armature(target_name, "target")
    if source == target:
        raise TakeError("source and target are the same armature")
    res, tspec, frames, kind, tmap, act = solve(source, target, options or {}, use_stored)
    action = write_retarget(target, res, tspec, frames, kind, f"{act.name}.{target.name}")
    action["sf_retarget_source"] = source.name
    action["sf_retarget_scale"] = float(res.scale)
    return action, res


def _fused_source(context):
    return session.fused_armature(context)


# The user's retarget options, once: the operator's properties and the character's stored
# settings (ui/retarget.py) are both made from this, with the defaults of
# fusion.retarget.RetargetOptions. (name, label, description)
RETARGET_OPTIONS = (
    ("in_place", "In Place", "Remove the horizontal root motion"),
    ("root_motion", "Root Motion on Root Bone", "Key the horizontal path on the character's "
     "ground root bone (game engines), not on the hips"),
    ("floor", "Align Floor", "Shift the motion so the feet stand on the character's rest "
     "floor"),
    ("foot_ik", "Keep Foot Plants", "Solve the legs so the ankles follow the scaled source "
     "ankles: planted feet stay planted (no new skate)"),
)


def annotate_options(cls):
    """Add a BoolProperty per retarget option to ``cls`` (before it is registered)."""
    from ..fusion.retarget import RetargetOptions
    default = RetargetOptions()
    ann = cls.__dict__.get("__annotations__")
    if ann is None:
        ann = cls.__annotations__ = {}
    for name, label, text in RETARGET_OPTIONS:
        ann[name] = BoolProperty(name=label, default=getattr(default, name), description=text)
    return cls


class SKELETON_FUSION_OT_retarget(Operator):
    """Retarget the fused motion onto the selected character: a new action with rotations
    on every mapped bone and the root location (bone map from the panel, else detected)"""
    bl_idname = "skeleton_fusion.retarget"
    bl_label = "Retarget to Character"
    bl_options = {'REGISTER', 'UNDO'}

    source: StringProperty(name="Source", default="",
                           description="Armature whose action is retargeted (the fused take; "
                                       "empty: the scene's fused armature)")
    target: StringProperty(name="Target", default="",
                           description="The character's armature (empty: the active object)")
    # + one property per retarget option (annotate_options, below the class)
    use_panel_map: BoolProperty(name="Use Panel Bone Map", default=True,
                                description="Use the bone map edited in the panel when the "
                                            "character has one (else detect it from names)")

    @classmethod
    def poll(cls, context):
        if context.mode not in ('OBJECT', 'POSE'):
            cls.poll_message_set("Switch to Object or Pose Mode")
            return False
        return True

    def _names(self, context):
        src = self.source
        if not src:
            ob = _fused_source(context)
            src = ob.name if ob is not None else ""
        tgt = self.target
        if not tgt:
            ob = context.active_object
            tgt = ob.name if ob is not None else ""
        return src, tgt

    @session.guarded
    def execute(self, context):
        src, tgt = self._names(context)
        opts = {name: getattr(self, name) for name, *_ in RETARGET_OPTIONS}
        action, res = retarget_objects(context, src, tgt, opts, self.use_panel_map)
        for w in res.warnings[:5]:
            self.report({'WARNING'}, w)
        self.report({'INFO'}, f"Retargeted {src} onto {tgt}: action {action.name} "
                              f"({len(res.quats)} bones, scale {res.scale:.3f})")
        return {'FINISHED'}


annotate_options(SKELETON_FUSION_OT_retarget)


class SKELETON_FUSION_OT_bone_map_detect(Operator):
    """Fill the character's bone map from its bone names (Mixamo, Rigify, Unreal, CMU/BVH)"""
    bl_idname = "skeleton_fusion.bone_map_detect"
    bl_label = "Detect Bone Map"
    bl_options = {'REGISTER', 'UNDO'}

    target: StringProperty(name="Target", default="",
                           description="Armature (empty: the active object)")

    @session.guarded
    def execute(self, context):
        ob = _armature(self.target or getattr(context.active_object, "name", ""), "target")
        kind, m = bone_map_for(ob, use_stored=False)
        fill_stored_map(ob, kind, m)
        self.report({'INFO'}, f"{ob.name}: {kind} rig, {len(m)} bones mapped")
        return {'FINISHED'}


class _BoneMapPreset:
    """What the preset save and load operators share: a JSON file from the file browser
    and the character (the named armature, else the active object)."""
    filepath: StringProperty(subtype='FILE_PATH', description="JSON preset file")
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})
    target: StringProperty(name="Target", default="", description="Armature (empty: active)")

    @session.guarded
    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def _target(self, context):
        return _armature(self.target or getattr(context.active_object, "name", ""), "target")


class SKELETON_FUSION_OT_bone_map_save(_BoneMapPreset, Operator):
    """Save the character's bone map as a JSON preset"""
    bl_idname = "skeleton_fusion.bone_map_save"
    bl_label = "Save Bone Map"

    @session.guarded
    def execute(self, context):
        from ..fusion import retarget as RT
        TakeError = _error()
        ob = self._target(context)
        kind, m = bone_map_for(ob, use_stored=True)
        from ..fusion.outpath import atomic_output, check_output
        path = bpy.path.abspath(self.filepath)
        # the file browser already asked about replacing a file; links and folders are
        # still refused, and a unique temporary never leaves a half-written preset
        check_output(path, force=True, what="bone map preset")
        try:
            with atomic_output(path, what="bone map preset") as f:
                f.write(RT.map_to_json(kind, m))
        except OSError as e:
            raise TakeError(f"cannot write the preset: {e.strerror or e}", path) from None
        self.report({'INFO'}, f"Saved {len(m)} bones to {path}")
        return {'FINISHED'}


class SKELETON_FUSION_OT_bone_map_load(_BoneMapPreset, Operator):
    """Load a JSON bone-map preset into the character's bone map"""
    bl_idname = "skeleton_fusion.bone_map_load"
    bl_label = "Load Bone Map"
    bl_options = {'REGISTER', 'UNDO'}

    @session.guarded
    def execute(self, context):
        from ..fusion import retarget as RT
        TakeError = _error()
        path = bpy.path.abspath(self.filepath)
        ob = self._target(context)
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except (OSError, UnicodeDecodeError) as e:
            raise TakeError(f"cannot read the preset: {e}", path) from None
        kind, m = RT.map_from_json(text, path)
        missing = [b for b in m if b not in ob.data.bones]
        if missing:
            raise TakeError(f"the preset maps bones {ob.name} does not have: "
                            f"{', '.join(missing[:5])}", path)
        m = RT.validate_map(m, [b.name for b in ob.data.bones])
        fill_stored_map(ob, kind, m)
        self.report({'INFO'}, f"Loaded {len(m)} mapped bones from {path}")
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------
# export

BVH_UNITS = {"M": 1.0, "CM": 100.0, "MM": 1000.0}
# FBX settings that re-import cleanly: every frame baked (no curve simplification, which
# moves joints by centimetres), no leaf bones, and bones written with X along the bone (the
# Maya / Unreal convention). The last one also keeps Blender's own importer from connecting
# a child whose head sits on its parent's tail, which drops that child's location keys: the
# fused armature keys per-bone locations, and a re-import lost them (median 95 mm off).
FBX_SETTINGS = dict(use_selection=True, object_types={'ARMATURE'}, add_leaf_bones=False,
                    bake_anim=True, bake_anim_use_all_actions=False,
                    bake_anim_use_nla_strips=False, bake_anim_force_startend_keying=True,
                    bake_anim_simplify_factor=0.0, bake_anim_step=1.0,
                    primary_bone_axis='X', secondary_bone_axis='-Y',
                    use_armature_deform_only=False, armature_nodetype='NULL',
                    apply_unit_scale=True, apply_scale_options='FBX_SCALE_NONE')
# Re-importing into Blender: FBX time 0 is frame 0 (Blender's importer adds one frame by
# default, anim_offset=1).
FBX_IMPORT_SETTINGS = dict(anim_offset=0.0)


def _enable_exporters():
    import addon_utils
    for m in ("io_anim_bvh", "io_scene_fbx"):
        if m not in bpy.context.preferences.addons:
            addon_utils.enable(m, default_set=False)


def motion_range(ob):
    """(first, last, fps) of the object's action: the take's range and frame rate."""
    TakeError = _error()
    ad = ob.animation_data
    if ad is None or ad.action is None:
        raise TakeError(f"{ob.name!r} has no action to export")
    f0, f1 = action_frames(ad.action)
    return f0, f1, keys_fps(ob)


def keys_fps(ob):
    """The rate a fused take's keys were placed at: the scene's when it was imported (the
    take is resampled to a scene that keeps its own rate), else the take's; None if ``ob``
    is no fused take."""
    s = getattr(ob, "skeleton_fusion", None)
    if s is None or not s.is_take or s.fps <= 0:
        return None
    return float(ob.get("sf_scene_fps") or s.fps)


class _SceneState:
    """Selection, active object, frame range and fps, restored after an export."""

    def __init__(self, context):
        self.context = context
        sc = context.scene
        vl = context.view_layer
        self.sel = [o.name for o in vl.objects if o.select_get()]
        self.active = vl.objects.active.name if vl.objects.active else None
        self.frames = (sc.frame_start, sc.frame_end, sc.frame_current)
        self.fps = (sc.render.fps, sc.render.fps_base)

    def restore(self):
        sc, vl = self.context.scene, self.context.view_layer
        for o in vl.objects:
            o.select_set(o.name in self.sel)
        vl.objects.active = bpy.data.objects.get(self.active) if self.active else None
        sc.frame_start, sc.frame_end = self.frames[0], self.frames[1]
        sc.render.fps, sc.render.fps_base = self.fps
        sc.frame_set(self.frames[2])


def export_motion(context, ob, filepath, fmt="FBX", bvh_unit="M", y_up=True):
    """Export ``ob``'s action with Blender's exporters (see FBX_SETTINGS); BVH files are
    turned Y-up (Blender's BVH exporter writes its Z-up armature space as it is)."""
    from ..fusion import bvh_axes
    TakeError = _error()
    f0, f1, fps = motion_range(ob)
    _enable_exporters()
    state = _SceneState(context)
    sc = context.scene
    try:
        for o in context.view_layer.objects:
            o.select_set(False)
        ob.select_set(True)
        context.view_layer.objects.active = ob
        sc.frame_start, sc.frame_end = f0, f1
        if fps:
            # integer fps where the take has one; the rest in fps_base
            sc.render.fps = max(1, int(round(fps)))
            sc.render.fps_base = sc.render.fps / fps
        if fmt == "FBX":
            bpy.ops.export_scene.fbx(filepath=filepath, **FBX_SETTINGS)
        elif fmt == "BVH":
            scale = BVH_UNITS[bvh_unit]
            bpy.ops.export_anim.bvh(filepath=filepath, frame_start=f0, frame_end=f1,
                                    global_scale=1.0, rotate_mode='NATIVE',
                                    root_transform_only=False)
            # Blender writes the armature's own space, Z up, without the object transform:
            # rewrite it in world space, Y up, in the unit asked for
            with open(filepath, encoding="utf-8") as f:
                text = f.read()
            W = np.array(ob.matrix_world)
            text = (bvh_axes.to_world_y_up(text, W, scale) if y_up else text)
            from ..fusion.outpath import atomic_output
            with atomic_output(filepath, newline="\n", what="BVH export") as f:
                f.write(text)
        else:
            raise TakeError(f"unknown export format {fmt!r} (FBX or BVH)")
    except RuntimeError as e:
        raise TakeError(f"{fmt} export failed: {str(e).strip().splitlines()[0]}",
                        filepath) from None
    finally:
        state.restore()
    return filepath


class SKELETON_FUSION_OT_export_motion(Operator):
    """Export the fused or retargeted action as FBX or BVH (baked keys, no leaf bones, the
    take's frame range and fps; BVH Y-up)"""
    bl_idname = "skeleton_fusion.export_motion"
    bl_label = "Export Motion"

    filepath: StringProperty(subtype='FILE_PATH', description="File to write")
    object: StringProperty(name="Object", default="",
                           description="Armature to export (empty: the active object)")
    format: EnumProperty(name="Format", default='FBX',
                         items=[('FBX', "FBX", "Autodesk FBX (Blender's exporter)"),
                                ('BVH', "BVH", "Biovision BVH, Y up (Blender's exporter)")],
                         description="File format")
    bvh_unit: EnumProperty(name="BVH Unit", default='M',
                           items=[('M', "Metres", "BVH offsets in metres"),
                                  ('CM', "Centimetres", "BVH offsets in centimetres"),
                                  ('MM', "Millimetres", "BVH offsets in millimetres")],
                           description="Length unit of the BVH file")

    @session.guarded
    def invoke(self, context, event):
        ob = bpy.data.objects.get(self.object) or context.active_object
        if ob is not None and not self.filepath:
            ext = ".fbx" if self.format == 'FBX' else ".bvh"
            self.filepath = bpy.path.ensure_ext(bpy.path.clean_name(ob.name), ext)
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    @session.guarded
    def execute(self, context):
        TakeError = _error()
        ob = _armature(self.object or getattr(context.active_object, "name", ""), "export")
        if not self.filepath:
            raise TakeError("no file path given")
        path = bpy.path.abspath(self.filepath)
        path = bpy.path.ensure_ext(path, ".fbx" if self.format == 'FBX' else ".bvh")
        export_motion(context, ob, path, self.format, self.bvh_unit)
        self.report({'INFO'}, f"Exported {ob.name} to {path}")
        return {'FINISHED'}


classes = (SKELETON_FUSION_OT_retarget, SKELETON_FUSION_OT_bone_map_detect,
           SKELETON_FUSION_OT_bone_map_save, SKELETON_FUSION_OT_bone_map_load,
           SKELETON_FUSION_OT_export_motion)
