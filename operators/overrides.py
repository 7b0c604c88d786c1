"""Per-frame override rules of the Mocap panel: add (for the current frame, the selected
keyframe range or the timeline's preview range, for the selected bones or all joints) and
remove; a rule reaching outside the take is reported. The rules live on the
armature (``Object.skeleton_fusion.overrides``) and apply on the next Re-fuse."""
from __future__ import annotations

import bpy
import numpy as np
from bpy.props import EnumProperty, IntProperty, StringProperty
from bpy.types import Operator

from . import compat, session
from .session import fused_armature


def selected_bones(ob) -> list:
    """Names of the selected bones (pose bones on 5.0+, bones on 4.x: compat)."""
    return [b.name for b in compat.bone_select_owner(ob) if b.select]


def select_bones(ob, names) -> None:
    names = set(names)
    for b in compat.bone_select_owner(ob):
        b.select = b.name in names


def selected_key_range(ob):
    """(first, last) scene frames of the selected keyframes of ``ob``'s action, or None."""
    ad = ob.animation_data
    if ad is None or ad.action is None:
        return None
    lo, hi = None, None
    for fc in compat.action_fcurves(ad.action, ob):
        n = len(fc.keyframe_points)
        if not n:
            continue
        sel = np.zeros(n, dtype=bool)
        fc.keyframe_points.foreach_get("select_control_point", sel)
        if not sel.any():
            continue
        co = np.empty(2 * n, dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        fr = co[0::2][sel]
        lo = fr.min() if lo is None else min(lo, fr.min())
        hi = fr.max() if hi is None else max(hi, fr.max())
    if lo is None:
        return None
    return int(round(lo)), int(round(hi))


def take_span(ob):
    """(first, last) scene frames the take's bake covers."""
    s = ob.skeleton_fusion
    return s.frame_start, s.frame_start + max(1, s.n_frames_scene or s.n_frames) - 1


def outside_take(ob, first, last) -> str:
    """A warning when frames first..last reach outside the take ('' when inside)."""
    lo, hi = take_span(ob)
    first, last = sorted((int(first), int(last)))
    if last < lo or first > hi:
        return (f"frames {first}-{last} are outside the take (frames {lo}-{hi}): the rule "
                f"does nothing")
    if first < lo or last > hi:
        return f"frames {first}-{last} reach outside the take (frames {lo}-{hi})"
    return ""


def rule_spans(ob) -> list:
    """[(first, last, mode, label, outside the take?)] of the enabled rules, for the spans
    drawn over the timeline (ui/spans.py)."""
    out = []
    for r in ob.skeleton_fusion.overrides:
        if not r.enabled:
            continue
        first, last = sorted((int(r.first), int(r.last)))
        who = {"ALL": "all", "GROUP": r.group, "JOINT": r.joint}.get(r.scope, r.joint)
        lo, hi = take_span(ob)
        out.append((first, last, r.mode, f"{r.mode} {r.sensor}: {who}",
                    last < lo or first > hi))
    return out


def add_rule(ob, first, last, sensor, mode="force", bones=()):
    s = ob.skeleton_fusion
    r = s.overrides.add()
    r.first, r.last = sorted((int(first), int(last)))
    r.sensor = sensor
    r.mode = mode
    if bones:
        if len(bones) == 1:
            r.scope, r.joint = 'JOINT', bones[0]
        else:
            r.scope, r.joint = 'LIST', ", ".join(bones)
    else:
        r.scope = 'ALL'
    s.overrides_index = len(s.overrides) - 1
    return r


def _sensor_items(self, context):
    ob = fused_armature(context)
    names = [x.name for x in ob.skeleton_fusion.sensors] if ob else []
    items = [(n, n, f"Sensor {n}") for n in names] or [("", "(none)", "No sensors")]
    _sensor_items.keep = items      # Blender needs the strings kept alive
    return items


class SKELETON_FUSION_OT_override_add(Operator):
    """Add an override rule for the selected bones (all joints if none is selected)"""
    bl_idname = "skeleton_fusion.override_add"
    bl_label = "Add Override"
    bl_options = {'REGISTER', 'UNDO'}

    range: EnumProperty(
        name="Frames", default='FRAME',
        items=[('FRAME', "Current Frame", "The rule covers the current frame"),
               ('KEYS', "Selected Keys", "The rule covers the frame range of the selected "
                                         "keyframes of the fused action"),
               ('PREVIEW', "Preview Range", "The rule covers the timeline's preview range")],
        description="Which frames the new rule covers")
    sensor: EnumProperty(name="Sensor", items=_sensor_items,
                         description="The sensor to force or exclude")
    mode: EnumProperty(
        name="Mode", default='force',
        items=[('force', "Force", "Take the joints from this sensor"),
               ('exclude', "Exclude", "Never take the joints from this sensor")],
        description="Force or exclude the sensor")

    @classmethod
    def poll(cls, context):
        if fused_armature(context) is None:
            cls.poll_message_set("No fused take in the scene")
            return False
        return True

    @session.guarded
    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    @session.guarded
    def execute(self, context):
        ob = fused_armature(context)
        if self.range == 'KEYS':
            rng = selected_key_range(ob)
            if rng is None:
                self.report({'ERROR'}, "No keyframes of the fused action are selected")
                return {'CANCELLED'}
        elif self.range == 'PREVIEW':
            sc = context.scene
            if not sc.use_preview_range:
                self.report({'ERROR'}, "The timeline has no preview range (Ctrl P in the "
                                       "timeline sets one)")
                return {'CANCELLED'}
            rng = (sc.frame_preview_start, sc.frame_preview_end)
        else:
            f = context.scene.frame_current
            rng = (f, f)
        if not self.sensor:
            self.report({'ERROR'}, "The take has no sensors")
            return {'CANCELLED'}
        bones = selected_bones(ob)
        r = add_rule(ob, rng[0], rng[1], self.sensor, self.mode, bones)
        what = r.joint if bones else "all joints"
        self.report({'INFO'}, f"Rule: {self.mode} {self.sensor} for {what}, frames "
                              f"{r.first}-{r.last} (Re-fuse to apply)")
        outside = outside_take(ob, r.first, r.last)
        if outside:
            self.report({'WARNING'}, outside)
        return {'FINISHED'}


class SKELETON_FUSION_OT_override_remove(Operator):
    """Remove the selected override rule"""
    bl_idname = "skeleton_fusion.override_remove"
    bl_label = "Remove Override"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(name="Index", default=-1,
                       description="Rule to remove (-1: the active one)")

    @classmethod
    def poll(cls, context):
        ob = fused_armature(context)
        return ob is not None and len(ob.skeleton_fusion.overrides) > 0

    @session.guarded
    def execute(self, context):
        s = fused_armature(context).skeleton_fusion
        i = self.index if self.index >= 0 else s.overrides_index
        if not 0 <= i < len(s.overrides):
            self.report({'ERROR'}, f"No override rule {i + 1}")
            return {'CANCELLED'}
        s.overrides.remove(i)
        s.overrides_index = max(0, min(s.overrides_index, len(s.overrides) - 1))
        return {'FINISHED'}


class SKELETON_FUSION_OT_select_take(Operator):
    """Make this fused armature the active object (the take the panel shows)"""
    bl_idname = "skeleton_fusion.select_take"
    bl_label = "Select Take"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Armature", description="Name of the fused armature object")

    @session.guarded
    def execute(self, context):
        ob = bpy.data.objects.get(self.name)
        if ob is None or ob.name not in context.view_layer.objects:
            self.report({'ERROR'}, f"No object {self.name!r} in this view layer")
            return {'CANCELLED'}
        context.view_layer.objects.active = ob
        return {'FINISHED'}


classes = (SKELETON_FUSION_OT_override_add, SKELETON_FUSION_OT_override_remove,
           SKELETON_FUSION_OT_select_take)
