"""What the fusion hands back: fused positions, provenance, registration, cached evidence."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .joints import JointSet
from .params import FusionParams

SOURCE_NONE = -1    # no sensor saw the joint usably
SOURCE_BLEND = -2   # several sensors combined
# filled where no sensor gave the joint (interpolated, or rebuilt from its parent at the
# bone's length); fused.csv has no such value, so it is written as "blend" (a value
# combined from the neighbouring evidence) and counted in the report's provenance
SOURCE_FILLED = -3


def source_label(code: int, sensor_names) -> str:
    """The fused.csv name of a source code: the sensor's name, "blend" (also for a filled
    value, which the take format has no name for) or "none"."""
    code = int(code)
    if code >= 0:
        return str(sensor_names[code])
    return "blend" if code in (SOURCE_BLEND, SOURCE_FILLED) else "none"


def provenance_label(code: int, sensor_names) -> str:
    """Like source_label, but "filled" for a filled value (the report and the panel)."""
    return "filled" if int(code) == SOURCE_FILLED else source_label(code, sensor_names)


@dataclass
class FusionResult:
    joint_set: JointSet
    sensor_names: list             # C camera names, index = sensor id used below
    positions: np.ndarray          # (T, J, 3) world frame, metres, Kinect axes (y up); NaN: none
    timestamps_us: np.ndarray      # (T,) on the cameras' shared clock
    source: np.ndarray             # (T, J) int: sensor index, SOURCE_NONE, _BLEND or _FILLED
    terms: dict                    # "R","O","D","F","S1","S" -> (C, T, J) float (NaN: no data)
    faced: np.ndarray              # (C, T) bool: sensor is a candidate (faced) in frame t
    face_reason: np.ndarray        # (C, T) int8 code, see fusion.engine.faces.REASONS
    world_from_camera: np.ndarray  # (C, 4, 4) camera-to-world used for every frame
    residuals_mm: dict             # "a->b" -> median disagreement of the pair after
                                   # registration, mm (docs/method.md)
    params: FusionParams
    warnings: list = field(default_factory=list)
    evidence: Optional[Any] = field(default=None, repr=False)  # cache for refuse()
    fps: float = 30.0
    # (C, T, 4, 4) per-frame camera-to-world when params.registration == 'frame'
    # (None: world_from_camera holds for every frame)
    world_from_camera_t: Optional[np.ndarray] = field(default=None, repr=False)
    front: Optional[np.ndarray] = field(default=None, repr=False)   # (T, 3) actor's front
    # (C, T) bool: the sensor's skeleton was used with left/right swapped back in that frame
    unmirrored: Optional[np.ndarray] = field(default=None, repr=False)
    world: str = ""                # what the world frame is ("cam1's camera space", ...)
    # clocks, duplicates and actors found before the evidence pass (fusion.engine.sync)
    sync: Optional[dict] = field(default=None, repr=False)
    # per sensor: registration state (reference | registered | refused | unreachable), why,
    # residual_mm and inlier_frames of the link that placed it, depth bias_m (lists of C)
    registration_info: Optional[dict] = field(default=None, repr=False)
    # The robust method: per joint-and-frame quality figures (fusion.cleanup.quality), their
    # take-level summary, and the detected foot contacts (T, 2)
    quality: Optional[dict] = field(default=None, repr=False)
    quality_summary: Optional[dict] = field(default=None, repr=False)
    contact: Optional[np.ndarray] = field(default=None, repr=False)

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    def source_names(self) -> np.ndarray:
        """(T, J) object array of the fused.csv ``source`` column: a camera name, ``blend``
        (several combined; also a filled value, see SOURCE_FILLED) or ``none``."""
        names = np.array(list(self.sensor_names)
                         + [source_label(SOURCE_BLEND, []), source_label(SOURCE_NONE, [])],
                         dtype=object)
        idx = np.where(self.source >= 0, self.source,
                       np.where((self.source == SOURCE_BLEND) | (self.source == SOURCE_FILLED),
                                len(self.sensor_names), len(self.sensor_names) + 1))
        return names[idx]

    def provenance(self) -> np.ndarray:
        """(T, J) object array: like ``source_names`` but ``filled`` for filled values."""
        out = self.source_names()
        out[self.source == SOURCE_FILLED] = "filled"
        return out
