"""Blender UI: properties, panels and lists only (no computation; that lives in fusion/).

``classes`` are registered after the operators; ``register()`` / ``unregister()`` add and
remove the RNA properties the panels use, so an unregister leaves nothing behind.
"""

classes = ()

# (owner type, attribute name, property factory) for every property this package adds.
PROPERTIES = ()


def register():
    for owner, attr, make in PROPERTIES:
        setattr(owner, attr, make())


def unregister():
    for owner, attr, _make in reversed(PROPERTIES):
        if hasattr(owner, attr):
            delattr(owner, attr)
