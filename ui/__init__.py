"""Blender UI: properties, panels and lists only (no computation; that lives in fusion/).

``classes`` are registered after the operators; ``register()`` / ``unregister()`` add and
remove the RNA properties the panels use, so an unregister leaves nothing behind.
"""
import bpy

from . import props, lists, panel, spans
from . import retarget

classes = (*props.classes, *lists.classes, *panel.classes, *retarget.classes)

# (owner type, attribute name, property factory) for every property this package adds.
PROPERTIES = (
    (bpy.types.Object, "skeleton_fusion", props.settings_pointer),
    (bpy.types.Object, "skeleton_fusion_retarget", retarget.settings_pointer),
)


def register():
    for owner, attr, make in PROPERTIES:
        setattr(owner, attr, make())
    props.register_handlers()
    spans.register()


def unregister():
    from ..operators import live
    live.unregister()
    spans.unregister()
    props.unregister_handlers()
    for owner, attr, _make in reversed(PROPERTIES):
        if hasattr(owner, attr):
            delattr(owner, attr)
