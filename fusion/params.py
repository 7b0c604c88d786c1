"""Parameters of the fusion and per-frame override rules (what the Blender panel edits)."""
from __future__ import annotations

from dataclasses import dataclass, field, asdict, fields, replace

from .errors import TakeError

OVERRIDE_MODES = ("force", "exclude")


@dataclass(frozen=True)
class Override:
    """Force or exclude one sensor for some joints over an inclusive range of output frames.

    ``joints``: "all", a joint group name (see ``fusion.joints.GROUPS``), a joint name, or a
    tuple of those. Rules apply in order before selection; a later ``force`` wins.
    """
    first: int
    last: int
    sensor: str
    mode: str = "force"
    joints: object = "all"

    def __post_init__(self):
        if self.mode not in OVERRIDE_MODES:
            raise TakeError(f"override mode must be one of {OVERRIDE_MODES}, got {self.mode!r}")
        if int(self.last) < int(self.first):
            raise TakeError(f"override frame range {self.first}..{self.last} is empty")


@dataclass(frozen=True)
class FusionParams:
    method: str = "paper"
    # D, temporal smoothness (spec 2)
    sigma: float = 1.2
    rho: float = 2.0
    min_motion_m: float = 0.005          # per frame at 30 fps; scaled by fps
    # O, occlusion (spec 2)
    occlusion_tol_m: float = 0.15
    occlusion_window_px: int = 5
    # F, normals (spec 2)
    normal_radius_m: float = 0.08
    normal_min_points: int = 10
    # Face gating (spec 1)
    face_gap_frames: int = 2
    face_region_scale: float = 2.5       # search box = this x the expected head size
    face_max_dist: float = 1.0           # face centre within this x head size of the Head
    # Registration (spec 3)
    registration_min_s1: float = 2.0
    registration_min_joints: int = 3
    # Selection (spec 4)
    tie_eps: float = 1e-6
    sensors: tuple = ()                  # camera names to use; empty: all
    overrides: tuple = field(default_factory=tuple)
    # Added by the fusion engine (issue 4); see docs/method.md for each.
    face_size_factor: float = 2.0        # faces > this x smaller/larger than typical: rejected
    face_pos_tol: float = 0.75           # face offset from the typical one, head sizes
    face_min_neighbors: int = 2          # Haar detectMultiScale minNeighbors
    face_min_support: int = 2            # detections within +-(face_gap_frames+1) frames
    # continuity while front . view to the sensor > this. 0 is the paper's own rule ("the root
    # normal still faces it"); measured better than 0.5 on simulated walk360 and boxing takes.
    continuity_min_dot: float = 0.0
    continuity_max_frames: int = 15      # ... for at most this many frames in a row
    fallback_margin: float = 0.05        # fallback takes sensors within this of the best dot
    # Ours: the actor's front is tracked frame to frame from every registered sensor's torso
    # line (sign from the previous frame, fixed by each face found), so continuity, fallback
    # and the mirror check use this frame's front instead of the last face's. Off: the front
    # is the mean over face-found sensors only and goes stale between faces.
    front_tracking: bool = True
    front_max_turn_deg: float = 60.0     # a front this far from the previous one is not believed
    # Ours, beyond the paper: a candidate whose torso front opposes the actor's front that
    # frame is a mirrored (left/right swapped) fit, e.g. a side-on sensor that found a profile
    # face while the SDK flipped the skeleton; it is dropped unless it is the only candidate.
    mirror_check: bool = True
    # Ours: where every candidate of a frame is mirrored against a front measured in that
    # frame, use them with left/right swapped back instead of mirrored (needs mirror_check).
    unmirror_last_resort: bool = True
    registration: str = "take"           # 'take': one transform per sensor; 'frame': per frame
    registration_iterations: int = 3     # robust Kabsch: fit, drop outliers, refit
    registration_near_face_frames: int = 15  # 1st registration pass: frames this near a face
    registration_frame_max_rms_m: float = 0.03  # 'frame' mode: worse per-frame fits unused
    # Clocks (see fusion/engine/clocks.py): 'auto' estimates each sensor's time offset (and
    # drift on long takes) from the skeletons where take.json / time_offsets do not give it;
    # 'off' keeps the recorded timestamps.
    clock_sync: str = "auto"
    time_offsets: tuple = ()             # ((camera name, seconds added to its clock), ...)
    clock_max_offset_s: float = 10.0     # the largest offset searched for

    def with_(self, **kw) -> "FusionParams":
        return replace(self, **kw)

    def validate(self) -> "FusionParams":
        if not (self.sigma > 0 and self.rho >= self.sigma):
            raise TakeError(f"need 0 < sigma <= rho, got sigma={self.sigma}, rho={self.rho}")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not v == v:
                raise TakeError(f"parameter {f.name} is NaN")
        if self.clock_sync not in ("auto", "off"):
            raise TakeError(f"clock_sync must be 'auto' or 'off', got {self.clock_sync!r}")
        if not self.clock_max_offset_s > 0:
            raise TakeError("clock_max_offset_s must be > 0, got "
                            f"{self.clock_max_offset_s!r}")
        return self

    def as_dict(self) -> dict:
        d = asdict(self)
        d["overrides"] = [asdict(o) for o in self.overrides]
        d["time_offsets"] = [list(t) for t in self.time_offsets]
        return d


# Named starting points offered in the panel. Motion-dependent, as the paper says of sigma/rho.
PRESETS = {
    "default": {},
    "walking": dict(sigma=1.2, rho=2.0),
    "boxing": dict(sigma=1.6, rho=3.0, min_motion_m=0.01),
}
