"""Re-fuse: recompute the fusion with the panel's parameters and overrides, then re-bake.

From the cached evidence (``fusion.engine.refuse``: no image is decoded) when the take session
holds it and no parameter that needs the images changed; otherwise (after a reload, a sensor
added back, an image parameter changed) the take is read and fused again from its files, and
the report says so. The armature keeps its rest pose and floor; the action is replaced only
if it is the add-on's own, unedited one (operators/bake.py). The work is
``session.refuse_armature``.
"""
from __future__ import annotations

from bpy.types import Operator

from . import session


class SKELETON_FUSION_OT_refuse(Operator):
    """Fuse the take again with the panel's parameters and overrides (from the cached
    evidence, no image decoding) and re-bake the armature's action"""
    bl_idname = "skeleton_fusion.refuse"
    bl_label = "Re-fuse"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if session.fused_armature(context) is None:
            cls.poll_message_set("No fused take in the scene: import one first")
            return False
        if context.mode != 'OBJECT' and context.mode != 'POSE':
            cls.poll_message_set("Switch to Object or Pose Mode")
            return False
        return True

    @session.guarded
    def execute(self, context):
        ob = session.fused_armature(context)
        _res, how, dt = session.refuse_armature(context, ob)
        s = ob.skeleton_fusion
        if how == "files":
            self.report({'WARNING'}, f"Fused {s.take_name} again from its files ({dt:.1f} s): "
                                     f"{s.last_fuse.split(':')[0]}")
        else:
            self.report({'INFO'}, f"Re-fused {s.take_name} in {dt:.2f} s")
        for k in session.rules_outside_take(s):
            self.report({'WARNING'}, f"Override rule {k} lies outside the take (frames "
                                     f"{s.frame_start}-{s.frame_start + (s.n_frames_scene or s.n_frames) - 1}): "
                                     f"it did nothing")
        return {'FINISHED'}


classes = (SKELETON_FUSION_OT_refuse,)
