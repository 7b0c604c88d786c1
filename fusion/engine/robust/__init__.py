"""The robust method's stages, each with plain arrays in and out (see docs/method.md).

- ``orientation``: which sensor-frames hold a mirrored (left/right swapped) skeleton in the
  world frame, from label-independent cues; ``relabel`` swaps them back.
- ``weighted``: per joint a confidence-weighted robust average of the agreeing sensors, with
  cross-faded weights where the set of sensors changes.

The temporal cleanup (gaps, filter, bone lengths, feet, quality) lives in ``fusion.cleanup``.
"""
from .orientation import orientation, relabel, estimate_up
from .weighted import sensor_weights, crossfade, robust_average

__all__ = ["orientation", "relabel", "estimate_up", "sensor_weights", "crossfade",
           "robust_average"]
