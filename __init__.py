"""Skeleton Fusion: fuse several Kinect skeleton recordings into one clean animation.

The repository root is the add-on package. Blender loads it as
``bl_ext.<repository>.skeleton_fusion``; everything it uses is imported relatively, and the
engine (``fusion/``) never imports bpy, so it also runs under plain Python.
"""
if "bpy" in locals():
    # "Reload Scripts" re-runs this file. Forget every submodule so the imports below load
    # them afresh, in dependency order; reloading them one by one in place would leave
    # names bound with ``from x import y`` pointing at the old classes.
    import sys
    for _name in [n for n in sys.modules if n.startswith(__name__ + ".")]:
        del sys.modules[_name]
    # ... and the attributes bound to them: ``from . import ui`` would otherwise find the
    # stale module as an attribute of this package and not import it again.
    for _name in [k for k, v in globals().items()
                  if getattr(v, "__name__", "").startswith(__name__ + ".")
                  and type(v) is type(sys)]:
        del globals()[_name]

import bpy

from . import operators, ui
from .operators import compat, import_raw


class IO_FH_multikinect_take(bpy.types.FileHandler):
    """Dropping a take.json or .skeleton file on the 3D Viewport or Outliner imports and fuses it."""
    bl_idname = "IO_FH_multikinect_take"
    bl_label = "Multi-Kinect Take"
    bl_import_operator = "import_scene.multikinect_fused"   # operators/import_fused.py
    bl_file_extensions = ".json;.skeleton"

    @classmethod
    def poll_drop(cls, context):
        from bpy_extras.io_utils import poll_file_object_drop
        return poll_file_object_drop(context)


_classes = (*operators.classes, *ui.classes, IO_FH_multikinect_take)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)


def register():
    _register_classes()
    ui.register()
    for f in operators.menu_import:
        bpy.types.TOPBAR_MT_file_import.append(f)


def unregister():
    for f in reversed(operators.menu_import):
        bpy.types.TOPBAR_MT_file_import.remove(f)
    ui.unregister()
    _unregister_classes()
