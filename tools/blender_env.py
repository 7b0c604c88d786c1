"""A Blender that never touches the developer's own configuration, with the extension
installed as a user gets it. Shared by the Blender tests (tests/blender/scenarios.py), the
in-Blender runner (tests/blender_run.py) and the demo (tools/demo.py).

    isolate(tmp)        # before ``import bpy``: every BLENDER_USER_* folder inside tmp
    install(zip_path)   # Blender's own installer, user repository, enabled
"""
from __future__ import annotations

import os
import sys

PKG = "bl_ext.user_default.skeleton_fusion"     # the installed add-on's module
USER_DIRS = ("RESOURCES", "CONFIG", "SCRIPTS", "EXTENSIONS", "DATAFILES")


def isolate(user_dir) -> dict:
    """Point every Blender user folder into ``user_dir``. Must run before ``import bpy``."""
    if "bpy" in sys.modules and not os.environ.get("SKELETON_FUSION_ISOLATED"):
        raise RuntimeError("isolate() must run before bpy is imported")
    env = {}
    for k in USER_DIRS:
        env[f"BLENDER_USER_{k}"] = os.path.join(os.fspath(user_dir), k.lower())
    env["SKELETON_FUSION_ISOLATED"] = "1"
    os.environ.update(env)
    return env


def install(zip_path) -> None:
    """Install and enable the zip with Blender's extension installer (user repository)."""
    import bpy
    user_ext = os.environ["BLENDER_USER_EXTENSIONS"]
    assert bpy.utils.user_resource('EXTENSIONS').startswith(user_ext), \
        "Blender's extension folder is not the isolated one"
    res = bpy.ops.extensions.package_install_files(
        repo='user_default', filepath=os.fspath(zip_path), enable_on_install=True)
    assert res == {'FINISHED'}, f"package_install_files returned {res}"
    assert PKG in bpy.context.preferences.addons, \
        f"{PKG} not enabled after install: {list(bpy.context.preferences.addons.keys())}"
