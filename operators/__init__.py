"""Blender operators: thin wrappers that call the engine in ``fusion/`` and write the scene.

``classes`` lists every operator class to register, in order; ``menu_import`` the draw
functions appended to File > Import.
"""
from . import import_raw
from . import import_fused, refuse, overrides
from . import retarget

classes = (
    *import_raw.classes,
    *import_fused.classes,
    *refuse.classes,
    *overrides.classes,
    *retarget.classes,
)

# One File > Import entry for takes: the fused import (its "Raw Skeletons Only" option runs
# import_raw's operator, which stays registered for scripts).
menu_import = (import_fused.menu_func_import,)
