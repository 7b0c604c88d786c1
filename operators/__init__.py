"""Blender operators: thin wrappers that call the engine in ``fusion/`` and write the scene.

``classes`` lists every operator class to register, in order; ``menu_import`` the draw
functions appended to File > Import.
"""
from . import import_raw

classes = (
    *import_raw.classes,
)

menu_import = (import_raw.menu_func_import,)
