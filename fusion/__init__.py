"""Skeleton Fusion engine: pure Python + numpy (+ OpenCV for images). No bpy, no mathutils.

Data flows one way: read take -> per-sensor evidence -> scores -> registration -> fused
skeleton. Public entry points are re-exported here.
"""
from .errors import TakeError, Cancelled
from .joints import JOINT_SETS, JointSet, get_joint_set
from .take import Take, Camera, SkeletonStream, Intrinsics, Timeline
from .params import FusionParams, Override, PRESETS

__all__ = ["TakeError", "Cancelled", "JOINT_SETS", "JointSet", "get_joint_set", "Take",
           "Camera", "SkeletonStream", "Intrinsics", "Timeline", "FusionParams", "Override",
           "PRESETS", "load_take", "fuse", "refuse"]


def __getattr__(name):
    # Lazy so that importing the package stays cheap and stages can be built independently.
    if name == "load_take":
        from .readers import load_take
        return load_take
    if name in ("fuse", "refuse"):
        from . import engine
        return getattr(engine, name)
    raise AttributeError(name)
