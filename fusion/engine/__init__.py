"""The fusion engine: the paper's method and the averaging baseline.

    fuse(take, params=FusionParams(), progress=None, cancel=None) -> FusionResult
    refuse(result, params) -> FusionResult   # from result.evidence, no image decoded

Stages, each a module with arrays in and out and a small dataclass handed on: evidence (the
one streaming pass over the images), scores, gating (faces, front), registration, geometry
(with normals), the mirror check, the fusion method (select); core puts them in order.
See docs/architecture.md and docs/method.md.
"""
from .core import fuse, refuse, compute, METHODS, REGISTRATION_MODES, IMAGE_PARAMS
from .faces import REASONS
from .report import build_report

__all__ = ["fuse", "refuse", "compute", "METHODS", "REGISTRATION_MODES", "IMAGE_PARAMS",
           "REASONS", "build_report"]
