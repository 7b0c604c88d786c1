"""Blender properties generated from ``fusion.params.SPEC`` (the engine stays bpy-free).

Both the Mocap panel's settings (``ui/props.py``) and the import operator's options use these,
so a parameter added to the spec appears in both without another edit. It lives in
operators/ because ui/ already imports operators/ and not the other way round.

Blender stores a FloatProperty as float32: :func:`exact` maps a stored value back to the
double it was set from (the last fusion's value, the default or a preset's), so an untouched
field re-fuses with exactly the engine's numbers.
"""
from __future__ import annotations

import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from ..fusion.joints import JOINT_SETS
from ..fusion.params import PRESETS, SPEC, known_values, preset_summary


def preset_items():
    return [(k, k.title(), f"Start from the '{k}' parameter preset ({preset_summary(k)})")
            for k in PRESETS]


def joint_set_items():
    return [("AUTO", "Auto", "Use the joint set the take declares")] + [
        (k, k, f"Expect the {k} joint set ({len(v)} joints); another one is an error")
        for k, v in JOINT_SETS.items()]


def bpy_property(p, **extra):
    """The bpy.props definition of parameter ``p`` (a ``fusion.params.Param``)."""
    kw = dict(name=p.label, description=p.description, **extra)
    if p.type is bool:
        return BoolProperty(default=p.default, **kw)
    if p.type is str:
        return EnumProperty(items=list(p.choices), default=p.default, **kw)
    lo = p.min if p.min is not None else p.gt
    for key, v in (("min", lo), ("max", p.max), ("soft_min", p.soft_min),
                   ("soft_max", p.soft_max)):
        if v is not None:
            kw[key] = p.type(v)
    if p.type is int:
        return IntProperty(default=p.default, **kw)
    if p.unit == "m":
        kw.update(subtype='DISTANCE', unit='LENGTH')
    if p.precision is not None:
        kw["precision"] = p.precision
    return FloatProperty(default=p.default, **kw)


def annotate(cls, params=SPEC, update=None):
    """Add a property per parameter to ``cls`` (before it is registered); ``update`` is
    every property's update callback (the panel's live Re-fuse)."""
    ann = cls.__dict__.get("__annotations__")
    if ann is None:
        ann = {}
        cls.__annotations__ = ann
    extra = {"update": update} if update is not None else {}
    for p in params:
        ann[p.name] = bpy_property(p, **extra)
    return cls


def exact(p, stored, *previous):
    """The value of parameter ``p`` that Blender's ``stored`` stands for: one of ``previous``,
    its default or a preset's value when ``stored`` is that value rounded to float32."""
    if p.type is not float:
        return p.type(stored) if p.type is not str else stored
    s32 = np.float32(stored)
    for v in known_values(p.name, *previous):
        if np.float32(v) == s32:
            return float(v)
    return float(stored)
