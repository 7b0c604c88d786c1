"""Re-fuse: recompute the fusion with the panel's parameters and overrides, then re-bake.

From the cached evidence (``fusion.engine.refuse``: no image is decoded) when the take is in
``import_fused.CACHE``; after a reload the cache is gone, so the take is read and fused again
from its files, and the report says so. The armature keeps its rest pose and floor; the
action is replaced only if it is the add-on's own, unedited one (operators/bake.py).
"""
from __future__ import annotations

import json
import time

import bpy
from bpy.types import Operator

from . import import_fused as IF


def fused_armature(context):
    """The active fused armature, else the first one in the scene."""
    ob = getattr(context, "active_object", None)
    if ob is not None and ob.type == 'ARMATURE' and ob.skeleton_fusion.is_take:
        return ob
    for o in context.scene.objects:
        if o.type == 'ARMATURE' and o.skeleton_fusion.is_take:
            return o
    return None


def overrides_from_settings(s) -> tuple:
    """The panel's enabled rules as ``fusion.params.Override`` (scene -> take frames)."""
    from ..fusion.errors import TakeError
    from ..fusion.params import Override
    out = []
    for k, r in enumerate(s.overrides):
        if not r.enabled:
            continue
        if not r.sensor:
            raise TakeError(f"override rule {k + 1} names no sensor")
        if r.scope == 'ALL':
            joints = "all"
        elif r.scope == 'GROUP':
            joints = r.group
        elif r.scope == 'JOINT':
            joints = r.joint
        else:
            joints = tuple(x.strip() for x in r.joint.split(",") if x.strip())
            if not joints:
                raise TakeError(f"override rule {k + 1} lists no joints")
        first, last = sorted((int(r.first), int(r.last)))
        out.append(Override(first=first - s.frame_start, last=last - s.frame_start,
                            sensor=r.sensor, mode=r.mode, joints=joints))
    return tuple(out)


def params_from_settings(s):
    used = [x.name for x in s.sensors if x.use]
    if not used:
        from ..fusion.errors import TakeError
        raise TakeError("no sensor is enabled: enable at least one in the Mocap panel")
    sensors = () if len(used) == len(s.sensors) else tuple(used)
    # locked clocks are used as given; the others are estimated again
    offsets = tuple((x.name, float(x.time_offset_s)) for x in s.sensors
                    if getattr(x, "lock_time_offset", False))
    return IF.fusion_params(
        s.method, s.sigma, s.rho, sensors, overrides_from_settings(s),
        min_motion_m=s.min_motion_m, occlusion_tol_m=s.occlusion_tol_m,
        face_gap_frames=s.face_gap_frames, face_max_dist=s.face_max_dist,
        registration_min_s1=s.registration_min_s1, tie_eps=s.tie_eps,
        time_offsets=offsets)


def refuse_armature(context, ob):
    """Re-fuse and re-bake ``ob``. Returns (result, how: 'cache' | 'files', seconds)."""
    from ..fusion.engine import fuse, refuse
    from ..fusion.readers import load_take
    s = ob.skeleton_fusion
    t0 = time.perf_counter()
    params = params_from_settings(s)          # bad parameters: TakeError before any change
    paths = json.loads(s.source or "[]")
    key = IF.cache_key(paths)
    entry = IF.CACHE.get(key)
    how = "cache"
    ev = entry["result"].evidence if entry else None
    sync = getattr(ev, "sync", None) or {}
    # other clocks put the sensors on another timeline: the evidence must be gathered again
    clocks_moved = ev is not None and sync.get("time_offsets", []) != [
        list(t) for t in params.time_offsets]
    if ev is None or clocks_moved or (params.sensors and
                                      not set(params.sensors) <= set(ev.sensor_names)):
        take = load_take(paths)
        result = fuse(take, params)
        how = "files"
    else:
        take = entry["take"]
        result = refuse(entry["result"], params)
    IF.CACHE[key] = {"take": take, "result": result}
    IF.bake_result(context, ob, result, s.take_name, s.frame_start)
    IF.write_settings(ob, take, result, paths, s.frame_start, method=s.method,
                      keep_params=True)
    dt = time.perf_counter() - t0
    s.last_fuse = (f"re-fused from the cached evidence in {dt:.2f} s" if how == "cache" else
                   f"evidence cache was empty: re-read and fused the take files in {dt:.1f} s")
    return result, how, dt


class SKELETON_FUSION_OT_refuse(Operator):
    """Fuse the take again with the panel's parameters and overrides (from the cached
    evidence, no image decoding) and re-bake the armature's action"""
    bl_idname = "skeleton_fusion.refuse"
    bl_label = "Re-fuse"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if fused_armature(context) is None:
            cls.poll_message_set("No fused take in the scene: import one first")
            return False
        if context.mode != 'OBJECT' and context.mode != 'POSE':
            cls.poll_message_set("Switch to Object or Pose Mode")
            return False
        return True

    def execute(self, context):
        from ..fusion.errors import TakeError
        ob = fused_armature(context)
        try:
            _res, how, dt = refuse_armature(context, ob)
        except TakeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        if how == "files":
            self.report({'WARNING'}, f"The evidence cache was gone (file reloaded?): fused "
                                     f"{ob.skeleton_fusion.take_name} again from its files "
                                     f"({dt:.1f} s)")
        else:
            self.report({'INFO'}, f"Re-fused {ob.skeleton_fusion.take_name} in {dt:.2f} s")
        return {'FINISHED'}


classes = (SKELETON_FUSION_OT_refuse,)
