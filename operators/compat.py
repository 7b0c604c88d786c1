"""The one place that hides Blender-version differences in animation data (4.2 LTS .. 5.3).

Blender 4.4 introduced *slotted* (layered) actions: F-curves live in a channelbag of a
keyframe strip on a layer, per action slot, and an ID picks its slot with
``anim_data.action_slot``. Blender 5.0 removed the legacy ``action.fcurves`` API that 4.2/4.3
only have. ``channelbag.fcurves.new`` takes a ``group_name`` from 5.0 on (4.4/4.5: the group
is set afterwards). Bone selection moved from ``Bone.select`` to ``PoseBone.select`` in 5.0
(:func:`bone_select_owner`). Tested on 4.2, 4.5 and 5.3 (``make test``); 5.1-5.3 changed
nothing used here. Callers use these functions and never touch either API directly::

    act = compat.ensure_action(obj, "Take.north.Head")
    for axis in range(3):
        fc = compat.fcurve(act, obj, "location", axis, group="Location")
        compat.write_keys(fc, frames, values[:, axis])

Keys are written in bulk (``keyframe_points.add`` + ``foreach_set``), never with
``keyframe_insert`` in a loop: that is what makes baking thousands of frames take
milliseconds instead of minutes.
"""
from __future__ import annotations

import bpy
import numpy as np

# 4.4+ has slotted actions (and 5.0 has nothing else).
SLOTTED = bpy.app.version >= (4, 4, 0)

# 5.0+: fcurves.new(..., group_name=...); 4.4/4.5 have no such argument.
_NEW_HAS_GROUP = SLOTTED and "group_name" in \
    bpy.types.ActionChannelbagFCurves.bl_rna.functions["new"].parameters

_INTERP = {k: v.value for k, v in
           bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items.items()}


def _slot_for(action, id_):
    """The action's slot for ``id_`` (4.4+), created if needed; None on 4.2/4.3."""
    if not SLOTTED:
        return None
    ad = id_.animation_data
    if ad is not None and ad.action == action and ad.action_slot is not None:
        return ad.action_slot
    for slot in action.slots:
        # A slot made for this ID by ensure_action carries its name.
        if slot.name_display == id_.name and slot.target_id_type in (id_.id_type, 'UNSPECIFIED'):
            return slot
    return action.slots.new(id_type=id_.id_type, name=id_.name)


def assign_action(id_, action):
    """Make ``id_`` play ``action`` (creating its animation data and, 4.4+, its slot)."""
    ad = id_.animation_data or id_.animation_data_create()
    slot = _slot_for(action, id_)
    ad.action = action
    if slot is not None:
        ad.action_slot = slot
    return action


def ensure_action(id_, name: str):
    """The action ``id_`` plays if it is named ``name``; otherwise a new action named
    ``name`` (Blender may add a ``.001`` suffix) assigned to ``id_``.

    An action of another name already on ``id_`` is left untouched in ``bpy.data`` (only
    unassigned): callers decide whether an existing user action may be replaced.
    """
    ad = id_.animation_data
    if ad is not None and ad.action is not None and ad.action.name == name:
        action = ad.action
    else:
        action = bpy.data.actions.new(name)
        if SLOTTED:
            _channelbag(action, _slot_for(action, id_))
    return assign_action(id_, action)


def _channelbag(action, slot):
    """The channelbag of ``slot`` in the action's first keyframe strip (made if missing)."""
    if not action.layers:
        layer = action.layers.new("Layer")
    else:
        layer = action.layers[0]
    if not layer.strips:
        strip = layer.strips.new(type='KEYFRAME')
    else:
        strip = layer.strips[0]
    return strip.channelbag(slot, ensure=True)


def action_fcurves(action, id_=None):
    """The F-curves of ``action`` that animate ``id_`` (all of them on 4.2/4.3, where an
    action has one set of curves). With ``id_`` None on 4.4+: the curves of every slot."""
    if not SLOTTED:
        return list(action.fcurves)
    if id_ is not None:
        slots = [_slot_for(action, id_)]
    else:
        slots = list(action.slots)
    out = []
    for layer in action.layers:
        for strip in layer.strips:
            for slot in slots:
                cb = strip.channelbag(slot)
                if cb is not None:
                    out.extend(cb.fcurves)
    return out


def fcurve(action, id_, data_path: str, index: int = 0, group: "str | None" = None):
    """The F-curve of ``data_path[index]`` for ``id_`` in ``action``, created if missing
    (in the channel group ``group`` when given)."""
    if not SLOTTED:
        fc = action.fcurves.find(data_path, index=index)
        if fc is None:
            fc = action.fcurves.new(data_path, index=index, action_group=group or "")
        return fc
    cb = _channelbag(action, _slot_for(action, id_))
    fc = cb.fcurves.find(data_path, index=index)
    if fc is not None:
        return fc
    if _NEW_HAS_GROUP:
        return cb.fcurves.new(data_path, index=index, group_name=group or "")
    fc = cb.fcurves.new(data_path, index=index)
    if group:
        grp = cb.groups.get(group) if hasattr(cb.groups, "get") else None
        fc.group = grp or cb.groups.new(group)
    return fc


def write_keys(fc, frames, values, interpolation: str = 'LINEAR') -> int:
    """Replace all keys of ``fc`` by ``(frames[i], values[i])`` in one bulk write.

    Pairs whose frame or value is not finite are skipped (a joint the sensor did not see has
    no key there). ``interpolation`` is a Keyframe interpolation name ('CONSTANT', 'LINEAR',
    'BEZIER', ...). Returns the number of keys written.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    values = np.asarray(values, dtype=np.float64).ravel()
    if frames.shape != values.shape:
        raise ValueError(f"write_keys: {frames.size} frames but {values.size} values")
    try:
        interp = _INTERP[interpolation]
    except KeyError:
        raise ValueError(f"write_keys: unknown interpolation {interpolation!r} "
                         f"(expected one of {sorted(_INTERP)})") from None
    ok = np.isfinite(frames) & np.isfinite(values)
    co = np.empty((int(ok.sum()), 2), dtype=np.float32)
    co[:, 0] = frames[ok]
    co[:, 1] = values[ok]
    kp = fc.keyframe_points
    kp.clear()
    n = len(co)
    if n:
        kp.add(n)
        kp.foreach_set("co", co.ravel())
        kp.foreach_set("interpolation", np.full(n, interp, dtype=np.int32))
    fc.update()  # sorts the keys and computes the handles
    return n


def read_keys(fc):
    """(frames, values) float arrays of ``fc``'s keys, for checks and round trips."""
    n = len(fc.keyframe_points)
    co = np.empty(2 * n, dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    co = co.reshape(n, 2)
    return co[:, 0].astype(np.float64), co[:, 1].astype(np.float64)


def remove_action(action) -> None:
    """Delete ``action`` from ``bpy.data`` (unassigning it from every user)."""
    bpy.data.actions.remove(action, do_unlink=True)


def bone_select_owner(ob):
    """What carries bone selection: the pose bones (5.0+) or the armature's bones (4.x)."""
    if ob.pose is not None and "select" in bpy.types.PoseBone.bl_rna.properties:
        return ob.pose.bones
    return ob.data.bones
