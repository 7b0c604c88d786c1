"""Write an :class:`fusion.armature.ArmatureBake` into Blender: the armature, its action,
bone colours by source sensor and timeline markers at sensor switches.

All numbers come from ``fusion.armature``; this module only copies arrays into datablocks,
through ``compat`` for the action (4.2/4.3 legacy F-curves, 4.4+ slots and channelbags).

Action ownership. The action this module writes is tagged with custom properties
``sf_owner = "skeleton_fusion"`` and ``sf_hash`` (a hash of its keyframes as written). A
re-bake reuses an action only if it is tagged *and* its keys still hash to ``sf_hash`` (the
user did not edit it); otherwise it makes a new action and leaves the old one as it is. An
untagged action (the user's own) is never modified: it is kept alive by a reference in the
armature's ``sf_previous_actions`` property so that unassigning it does not lose it on save.
"""
from __future__ import annotations

import hashlib

import bpy
import numpy as np

from ..fusion.result import provenance_label
from . import compat

OWNER = "skeleton_fusion"
MARKER_PREFIX = "SF:"
MARKER_MIN_S = 0.5       # a sensor range shorter than this gets no marker of its own
# Blender 4.0+ bone colour theme sets, one per sensor (blend and none get the last ones)
PALETTES = ["THEME01", "THEME03", "THEME04", "THEME09", "THEME07", "THEME12", "THEME11",
            "THEME06", "THEME02", "THEME05", "THEME08", "THEME10", "THEME13", "THEME14",
            "THEME15", "THEME16"]
PALETTE_BLEND = "THEME20"
PALETTE_NONE = "DEFAULT"


def _m(mat4):
    """numpy 4x4 (rows) -> mathutils.Matrix. (Assigning a nested list to matrix_world would
    be read column by column, i.e. transposed.)"""
    from mathutils import Matrix
    return Matrix([list(map(float, r)) for r in np.asarray(mat4)])


def build_armature(context, collection, name: str, rig):
    """New armature object ``name`` in ``collection`` with one bone per joint of ``rig``.

    Edit mode is entered on the new object only and left again; the previous active object
    and mode are restored. A failed import removes it again (``session.Rollback``).
    """
    arm = bpy.data.armatures.new(name)
    arm.display_type = 'OCTAHEDRAL'
    ob = bpy.data.objects.new(name, arm)
    collection.objects.link(ob)
    ob.show_in_front = True
    vl = context.view_layer
    prev_active = vl.objects.active
    vl.objects.active = ob
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        ebs = {}
        for j in rig.order:
            n = rig.names[j]
            eb = arm.edit_bones.new(n)
            eb.head = tuple(rig.heads[j])
            eb.tail = tuple(rig.tails[j])
            eb.align_roll(tuple(rig.matrices[j, :3, 2]))   # local Z as the rig defines it
            p = rig.parents[j]
            if p >= 0:
                eb.parent = ebs[rig.names[p]]
            eb.use_connect = False          # heads may carry location residuals
            eb.use_deform = True
            ebs[n] = eb
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
        vl.objects.active = prev_active
    for pb in ob.pose.bones:
        pb.rotation_mode = 'QUATERNION'
    return ob


def rest_error(ob, rig) -> float:
    """Largest difference between the Blender bones' rest matrices and the rig's (checks)."""
    err = 0.0
    for j, n in enumerate(rig.names):
        m = np.array(ob.data.bones[n].matrix_local)
        err = max(err, float(np.abs(m - rig.matrices[j]).max()))
    return err


def _channels(b):
    """(data_path, index, group, values (T,)) for every keyed channel of bake ``b``."""
    names = b.rig.names
    out = []
    keyed_loc = set(b.keyed_locations())
    for j, n in enumerate(names):
        base = f'pose.bones["{n}"]'
        for k in range(4):
            out.append((f"{base}.rotation_quaternion", k, n, b.quaternions[:, j, k]))
        if j in keyed_loc:
            for k in range(3):
                out.append((f"{base}.location", k, n, b.locations[:, j, k]))
    return out


def action_hash(action, ob) -> str:
    """Hash of an action's keyframes (data path, index, frames, values) for ``ob``."""
    h = hashlib.sha1()
    curves = sorted(compat.action_fcurves(action, ob), key=lambda f: (f.data_path, f.array_index))
    for fc in curves:
        fr, va = compat.read_keys(fc)
        h.update(f"{fc.data_path}[{fc.array_index}]".encode())
        h.update(np.round(fr, 3).astype(np.float32).tobytes())
        h.update(np.round(va, 5).astype(np.float32).tobytes())
    return h.hexdigest()[:16]


def is_own_unedited(action, ob) -> bool:
    return (action is not None and action.get("sf_owner") == OWNER
            and action.get("sf_hash") == action_hash(action, ob))


def write_action(ob, b, take_name: str, frame_start: int, plan=None):
    """Bake ``b`` onto armature ``ob``: reuse its own unedited action, else a new one.
    With ``plan`` (a ``fusion.keyreduce.KeyPlan``) only its frames are keyed (Lean Keys).

    Returns (action, reused: bool)."""
    ad = ob.animation_data
    current = ad.action if ad is not None else None
    reused = current is not None and is_own_unedited(current, ob)
    if current is not None and not reused:
        # keep the user's (or the user-edited) action alive, untouched
        prev = list(ob.get("sf_previous_actions", []))
        if current not in prev:
            prev.append(current)
        ob["sf_previous_actions"] = prev
        ad.action = None
    if reused:
        action = current
        for fc in list(compat.action_fcurves(action, ob)):
            fc.keyframe_points.clear()
    else:
        action = compat.ensure_action(ob, take_name)
    frames = frame_start + np.arange(b.n_frames, dtype=np.float64)
    index = {n: j for j, n in enumerate(b.rig.names)}
    for path, idx, group, values in _channels(b):
        fc = compat.fcurve(action, ob, path, idx, group=group)
        if plan is None:
            n = compat.write_keys(fc, frames, values, 'LINEAR')
        else:
            keep = (plan.location if path.endswith(".location") else plan.rotation)[index[group]]
            n = compat.write_keys(fc, frames[keep], values[keep], 'LINEAR')
        # new keys come selected; the panel's "selected keys" needs none
        kp = fc.keyframe_points
        if n == len(kp):
            for attr in ("select_control_point", "select_left_handle", "select_right_handle"):
                kp.foreach_set(attr, np.zeros(n, dtype=bool))
    # curves of bones no longer keyed (residuals turned off) must not keep stale keys
    wanted = {(p, i) for p, i, _g, _v in _channels(b)}
    for fc in compat.action_fcurves(action, ob):
        if (fc.data_path, fc.array_index) not in wanted and len(fc.keyframe_points):
            fc.keyframe_points.clear()
    action["sf_owner"] = OWNER
    action["sf_take"] = take_name
    action["sf_hash"] = action_hash(action, ob)
    action.use_fake_user = False
    return action, reused


def store_provenance(ob, result, frame_start: int, source=None):
    """Keep what the panel shows per frame in the .blend (small: one int per joint-frame):
    the source sensor per joint and scene frame (``source``, the result's resampled to the
    scene's rate; the result's own by default), the sensor names, the first frame."""
    src = np.asarray(result.source if source is None else source, dtype=np.int32)
    ob["sf_source"] = src.ravel().tolist()
    ob["sf_source_shape"] = list(src.shape)
    ob["sf_sensors"] = list(result.sensor_names)
    ob["sf_frame_start"] = int(frame_start)
    ob["sf_joint_names"] = list(result.joint_set.names)
    store_quality(ob, result)


# the per joint-and-frame quality figures the panel shows (fusion.cleanup.quality)
QUALITY_ARRAYS = ("disagreement_mm", "jitter_mps2", "bone_dev_mm")


def store_quality(ob, result):
    """The robust method's quality figures in the .blend: the take summary as JSON and, per
    joint and frame, the inter-sensor disagreement, jitter and bone-length deviation (one
    float each, rounded to 0.1), so the panel shows them after a reload too. Other methods
    clear them."""
    q = getattr(result, "quality", None)
    for k in QUALITY_ARRAYS + ("filled",):
        if f"sf_q_{k}" in ob:
            del ob[f"sf_q_{k}"]
    if q is None:
        ob["sf_quality_summary"] = ""
        return
    import json
    ob["sf_quality_summary"] = json.dumps(result.quality_summary or {})
    for k in QUALITY_ARRAYS:
        a = np.round(np.nan_to_num(np.asarray(q[k], np.float64), nan=-1.0), 1)
        ob[f"sf_q_{k}"] = a.astype(np.float32).ravel().tolist()
    ob["sf_q_filled"] = np.asarray(q["filled"], np.int32).ravel().tolist()


def quality_at(ob, scene_frame: int, n: int = 3):
    """The frame's n worst joints by inter-sensor disagreement (then jitter):
    [(joint, disagreement mm, jitter m/s^2, bone deviation mm, filled)], or None."""
    shape = ob.get("sf_source_shape")
    if not shape or len(shape) != 2 or "sf_q_disagreement_mm" not in ob:
        return None
    T, J = int(shape[0]), int(shape[1])
    t = int(scene_frame) - int(ob.get("sf_frame_start", 1))
    if T == 0 or t < 0 or t >= T:
        return None
    row = {k: np.array(ob[f"sf_q_{k}"][t * J:(t + 1) * J], np.float64)
           for k in QUALITY_ARRAYS + ("filled",)}
    names = list(ob.get("sf_joint_names") or [])
    order = np.lexsort((-row["jitter_mps2"], -row["disagreement_mm"]))[:n]
    return [(names[j] if j < len(names) else str(j), float(row["disagreement_mm"][j]),
             float(row["jitter_mps2"][j]), float(row["bone_dev_mm"][j]),
             bool(row["filled"][j])) for j in order]


def quality_summary(ob) -> dict:
    import json
    try:
        return json.loads(ob.get("sf_quality_summary") or "{}")
    except ValueError:
        return {}


def source_at(ob, scene_frame: int):
    """(J,) source codes of the armature's joints at a scene frame, or None."""
    shape = ob.get("sf_source_shape")
    if not shape or len(shape) != 2:
        return None
    T, J = int(shape[0]), int(shape[1])
    t = int(scene_frame) - int(ob.get("sf_frame_start", 1))
    if T == 0 or t < 0 or t >= T:
        return None
    data = ob["sf_source"]
    return np.array(data[t * J:(t + 1) * J], dtype=np.int64)


def palette_for(code: int) -> str:
    if code >= 0:
        return PALETTES[code % len(PALETTES)]
    # a filled value (-3) was measured by no sensor: shown like "none"
    return PALETTE_BLEND if code == -2 else PALETTE_NONE


def colour_bones(ob, scene_frame: int) -> bool:
    """Pose-bone colours = the source sensor of each joint at ``scene_frame``."""
    src = source_at(ob, scene_frame)
    if src is None or ob.pose is None:
        return False
    for j, n in enumerate(ob.get("sf_joint_names") or [b.name for b in ob.data.bones]):
        pb = ob.pose.bones.get(n)
        if pb is None or j >= len(src):
            continue
        pal = palette_for(int(src[j]))
        if pb.color.palette != pal:
            pb.color.palette = pal
    return True


def marker_prefix(ob) -> str:
    """The timeline markers of one take are named ``SF:<take collection>:...``: each import
    has its own (the collection name is unique), so a second take never touches the first's."""
    return f"{MARKER_PREFIX}{ob.get('sf_marker_ns', ob.name)}:"


def set_markers(scene, ob, source, sensor_names, frame_start: int, mode="RANGES",
                min_frames=1):
    """Replace this take's timeline markers: one per range of frames in which one sensor
    provides most joints (``fusion.scene_time.source_ranges``, ranges shorter than
    ``min_frames`` merged), or none (``mode`` 'NONE'). Other markers are left alone."""
    from ..fusion.scene_time import source_ranges
    prefix = marker_prefix(ob)
    for m in list(scene.timeline_markers):
        if m.name.startswith(prefix):
            scene.timeline_markers.remove(m)
    if mode == 'NONE':
        return
    for first, _last, code in source_ranges(source, min_frames):
        label = provenance_label(code, sensor_names)
        scene.timeline_markers.new(f"{prefix}{label}", frame=int(frame_start + first))


@bpy.app.handlers.persistent      # survive File > Open (handlers are cleared on load)
def frame_change_handler(scene, depsgraph=None):
    """frame_change_post: recolour every fused armature in the scene for the new frame."""
    for ob in scene.objects:
        if ob.type == 'ARMATURE' and ob.get("sf_source_shape") is not None:
            colour_bones(ob, scene.frame_current)


def register_handlers():
    if frame_change_handler not in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.append(frame_change_handler)


def unregister_handlers():
    while frame_change_handler in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.remove(frame_change_handler)
