"""Every fusion parameter, defined once: the spec that the CLI, Blender and the engine share.

:data:`SPEC` lists one :class:`Param` per fusion parameter: name, default (its type is the
default's type), label, description, unit, hard and soft ranges, choices, whether a change
needs the depth/colour images again, and where the Blender UI shows it. Everything else is
generated from it:

- :class:`FusionParams`, the frozen dataclass the engine takes (fields in SPEC order, then
  ``sensors`` and ``overrides``), and its :meth:`~FusionParams.validate`;
- the ``fuse`` command's flags (``fusion/cli_fuse.py``);
- the Blender properties of the Mocap panel and of File > Import, and the settings round trip
  (``operators/param_props.py``, ``operators/session.py``);
- :data:`IMAGE_PARAMS`, :data:`METHODS`, :data:`REGISTRATION_MODES` (re-exported by the
  engine) and the defaults of ``engine.evidence.Evidence``.

How to add a parameter
----------------------
Add one ``Param(...)`` to SPEC, in the group it belongs to, then use ``params.<name>`` where
the engine needs it. That is all: the CLI gets ``--<name-with-dashes>`` (a bool that defaults
to True gets ``--no-<name>``, or ``cli=`` to choose the flag), the panel and the settings
stored in the .blend get a property, and ``validate`` enforces ``min``/``max``/``gt`` and
``choices``. Set ``needs_images=True`` if the evidence pass (``engine.evidence.collect``) reads
it: Re-fuse then re-reads the take instead of using the cached evidence. ``panel=True`` puts
it in the panel's main Parameters box (the rest are under "Advanced"); ``on_import=True``
also offers it in the File > Import dialog. Constraints between parameters go in
:data:`CROSS_CHECKS`. Tests (tests/core/test_params.py, the Blender scenarios) enumerate SPEC
and fail if any of these surfaces misses one.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, asdict, make_dataclass, replace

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
class Param:
    """One fusion parameter. ``min``/``max`` are inclusive hard limits and ``gt`` an exclusive
    lower one (validated, and Blender's hard limits); ``soft_min``/``soft_max`` only set the
    UI slider. ``choices``: ((id, label, description), ...) for a string parameter."""
    name: str
    default: object
    label: str
    description: str
    group: str = "Scores"
    unit: str = ""                 # "m" (Blender shows a length), "px", "frames", "deg"
    min: float | None = None
    max: float | None = None
    gt: float | None = None
    soft_min: float | None = None
    soft_max: float | None = None
    precision: int | None = None   # digits the UI shows (Blender's default is 3)
    choices: tuple = ()
    needs_images: bool = False
    panel: bool = False
    on_import: bool = False
    cli: str = ""                  # the flag, when not --<name-with-dashes> / --no-<name>
    why: str = ""                  # appended to a range error

    @property
    def type(self) -> type:
        return type(self.default)

    @property
    def choice_ids(self) -> tuple:
        return tuple(c[0] for c in self.choices)

    @property
    def flag(self) -> str:
        if self.cli:
            return self.cli
        if self.type is bool and self.default:
            return "--no-" + self.name.replace("_", "-")
        return "--" + self.name.replace("_", "-")

    def error(self, v) -> str | None:
        """Why ``v`` is not a valid value, or None."""
        n = self.name
        if self.type is bool:
            return None if v in (True, False) else f"parameter {n} must be true or false, got {v!r}"
        if self.type is str:
            if self.choices and v not in self.choice_ids:
                return (f"parameter {n} must be one of: {', '.join(self.choice_ids)}; "
                        f"got {v!r}")
            return None
        integral = self.type is int
        if isinstance(v, bool) or not isinstance(v, numbers.Integral if integral else numbers.Real):
            return f"parameter {n} must be {'an integer' if integral else 'a number'}, got {v!r}"
        if not integral and math.isnan(float(v)):
            return f"parameter {n} is NaN"
        why = f" {self.why}" if self.why else ""
        if self.gt is not None and not v > self.gt:
            return f"parameter {n} must be > {self.gt}, got {v!r}{why}"
        if self.min is not None and not v >= self.min:
            return f"parameter {n} must be >= {self.min}, got {v!r}{why}"
        if self.max is not None and not v <= self.max:
            return f"parameter {n} must be <= {self.max}, got {v!r}{why}"
        return None


SPEC: tuple = (
    Param("method", "robust", "Method", "Fusion method", group="Method", on_import=True,
          panel=True,
          choices=(("robust", "Robust", "Every view (mirrored ones swapped back), a weighted "
                                        "robust average per joint, every joint in every "
                                        "frame, zero-phase filtering, constant bones, feet "
                                        "held on the floor"),
                   ("paper", "Paper", "The paper's method: face gating, scores R+O+D+F, "
                                      "per-joint choice of the best faced sensor"),
                   ("average", "Average", "Baseline: the average of every sensor that "
                                          "tracked the joint"))),
    # D, temporal smoothness (spec 2)
    Param("sigma", 1.2, "Sigma", "Temporal smoothness D: a joint moving at most sigma times "
          "its previous displacement scores 1", gt=0.0, soft_min=0.01, soft_max=5.0,
          panel=True, on_import=True),
    Param("rho", 2.0, "Rho", "Temporal smoothness D: up to rho times the previous "
          "displacement scores 0.5, beyond it 0 (rho >= sigma)", gt=0.0, soft_min=0.01,
          soft_max=10.0, panel=True, on_import=True),
    Param("min_motion_m", 0.005, "Minimum Motion", "Displacement per frame (at 30 fps; scaled "
          "by the take's fps) below which a joint counts as still (D = 1)", unit="m", min=0.0,
          soft_max=0.05, precision=4, panel=True),
    # O, occlusion (spec 2)
    Param("occlusion_tol_m", 0.15, "Occlusion Tolerance", "Depth in front of a joint beyond "
          "which it counts as occluded (O = 0)", unit="m", min=0.0, soft_max=0.5, panel=True),
    Param("occlusion_window_px", 5, "Occlusion Window", "Side of the depth window read around "
          "each joint's projection", unit="px", soft_min=1, soft_max=31, needs_images=True),
    # F, normals (spec 2)
    Param("normal_radius_m", 0.08, "Normal Radius", "Radius of the depth points around a "
          "joint whose plane gives its surface normal (F)", unit="m", min=0.0, soft_max=0.3,
          needs_images=True),
    Param("normal_min_points", 10, "Normal Points", "Fewest depth points for a normal; fewer: "
          "no F for that joint", soft_min=3, soft_max=100),
    # Face gating (spec 1)
    Param("face_gap_frames", 2, "Face Gap", "Frames of lost face detection filled as still "
          "facing (short occlusions)", group="Faces", unit="frames", min=0, soft_max=30,
          panel=True),
    Param("face_region_scale", 2.5, "Face Region", "Face search box around the projected head, "
          "in expected head sizes", group="Faces", min=0.0, soft_max=6.0, needs_images=True),
    Param("face_max_dist", 1.0, "Face Distance", "A face counts only within this many head "
          "sizes of the projected Head joint", group="Faces", min=0.0, soft_max=5.0,
          panel=True),
    # Registration (spec 3)
    Param("registration_min_s1", 2.0, "Registration S1", "Joints with S1 = R+O+D above this "
          "are used to register the sensors", group="Registration", min=0.0, max=3.0,
          panel=True),
    Param("registration_min_joints", 6, "Registration Joints", "Fewest joints two sensors "
          "share in a frame for the frame to count in their registration fit",
          group="Registration", min=3, soft_max=25,
          why="(a rigid fit needs 3 non-collinear joints)"),
    # Selection (spec 4)
    Param("tie_eps", 1e-6, "Tie Tolerance", "Scores closer than this count as a tie (the "
          "previous frame's sensor is kept)", group="Selection", min=0.0, soft_max=0.5,
          precision=6, panel=True),
    # Beyond the spec's numbers; docs/method.md explains each.
    Param("face_size_factor", 2.0, "Face Size Factor", "Faces more than this many times "
          "smaller or larger than the typical one are rejected", group="Faces", min=1.0,
          soft_max=5.0),
    Param("face_pos_tol", 0.75, "Face Offset", "Largest offset of a face from the typical "
          "one, in head sizes", group="Faces", min=0.0, soft_max=3.0),
    Param("face_min_neighbors", 2, "Face Neighbours", "Haar detector's minNeighbors: higher "
          "finds fewer, surer faces", group="Faces", min=0, soft_max=10, needs_images=True),
    Param("face_min_support", 2, "Face Support", "Detections needed within +-(Face Gap + 1) "
          "frames for a face to count", group="Faces", min=0, soft_max=10),
    # 0 is the paper's own rule ("the root normal still faces it"); measured better than 0.5
    # on simulated walk360 and boxing takes.
    Param("continuity_min_dot", 0.0, "Continuity Facing", "A sensor stays a candidate without "
          "a face while the actor's front . the view to it is above this", group="Gating",
          min=-1.0, max=1.0),
    Param("continuity_max_frames", 15, "Continuity Frames", "... for at most this many frames "
          "in a row", group="Gating", unit="frames", min=0, soft_max=120),
    Param("fallback_margin", 0.05, "Fallback Margin", "With no candidate, fall back to the "
          "sensors within this of the best facing", group="Gating", min=0.0, soft_max=1.0),
    # Ours: the front is tracked from every registered sensor's torso line (sign from the
    # previous frame, fixed by each face found), so continuity, fallback and the mirror check
    # use this frame's front instead of the last face's.
    Param("front_tracking", True, "Track the Front", "Track the actor's front frame by frame "
          "from every registered sensor (off: only from face-found sensors, stale between "
          "faces)", group="Gating"),
    Param("front_max_turn_deg", 60.0, "Front Max Turn", "A front this far from the previous "
          "frame's is not believed", group="Gating", unit="deg", gt=0.0, max=180.0),
    # Ours: a side-on sensor that found a profile face while the SDK flipped the skeleton
    # gives a candidate whose torso front opposes the actor's.
    Param("mirror_check", True, "Mirror Check", "Drop candidates whose skeleton is left/right "
          "swapped against the actor's front, unless the only one (the paper has no such "
          "check)", group="Gating"),
    Param("unmirror_last_resort", True, "Unmirror", "When every candidate of a frame is "
          "mirrored, use them with left and right swapped back (needs Mirror Check)",
          group="Gating", cli="--no-unmirror"),
    Param("registration", "take", "Registration Mode", "One transform per sensor for the "
          "take, or one per frame", group="Registration", on_import=True,
          choices=(("take", "Take", "One rigid transform per sensor for the whole take"),
                   ("frame", "Frame", "A transform per sensor and frame (moving sensors)"))),
    Param("registration_iterations", 3, "Registration Iterations", "Robust fit: fit, drop "
          "outliers, refit, this many times", group="Registration", min=1, soft_max=10),
    Param("registration_near_face_frames", 15, "Registration Face Window", "The first "
          "registration pass uses frames this near a face", group="Registration",
          unit="frames", min=0, soft_max=120),
    Param("registration_frame_max_rms_m", 0.03, "Frame Fit RMS", "'Frame' mode: per-frame "
          "fits worse than this are not used", group="Registration", unit="m", min=0.0,
          soft_max=0.2),
    # Registration from every frame two sensors track, faces or not (docs/method.md, 3).
    Param("registration_frames", "all", "Registration Frames", "Which frames register the "
          "sensors", group="Registration", on_import=True,
          choices=(("all", "All", "Every frame two sensors track: both left/right label "
                                  "hypotheses per frame, the sensor graph, no faces needed"),
                   ("faced", "Faced", "Only face-gated frames, in two passes (the earlier "
                                      "method; sensors never faced together stay apart)"))),
    Param("registration_label_swap", True, "Label Swap", "Also try each frame with one "
          "sensor's left and right swapped (a back view reports a mirrored skeleton)",
          group="Registration", cli="--no-label-swap"),
    Param("registration_bias", True, "Depth Bias", "Estimate and remove each sensor's depth "
          "bias along its viewing rays (Kinect joints sit towards the sensor)",
          group="Registration", cli="--no-bias"),
    Param("registration_bias_prior_m", 0.02, "Bias Prior", "The depth bias assumed where the "
          "data cannot tell (an actor in place: the common part of all sensors' biases)",
          group="Registration", unit="m", min=-0.25, max=0.25, soft_min=-0.05,
          soft_max=0.1, precision=4),
    Param("registration_bias_ridge", 0.1, "Bias Ridge", "Pull of each bias towards the prior, "
          "per correspondence (0: the data alone)", group="Registration", min=0.0,
          soft_max=1.0, precision=4),
    Param("registration_max_residual_mm", 100.0, "Max Disagreement", "A link whose sensors "
          "disagree by more (median over their shared frames) is refused",
          group="Registration", unit="mm", min=0.0, soft_max=300.0),
    Param("registration_min_inlier_frames", 10, "Min Agreeing Frames", "A link needs at least "
          "this many frames agreeing with it", group="Registration", unit="frames", min=1,
          soft_max=100),
    Param("registration_min_inlier_fraction", 0.5, "Min Agreeing Fraction", "... and at least "
          "this fraction of the frames the two sensors share", group="Registration", min=0.0,
          max=1.0),
    Param("registration_loop_max_deg", 3.0, "Loop Rotation", "Independent chains must agree "
          "within this rotation", group="Registration", unit="deg", min=0.0, soft_max=20.0),
    Param("registration_loop_max_mm", 100.0, "Loop Translation", "... and within this "
          "translation", group="Registration", unit="mm", min=0.0, soft_max=500.0),
    Param("registration_frame_smooth", 15, "Frame Smoothing", "'Frame' mode: running median "
          "of each sensor's per-frame corrections over this many fitted frames (1: raw fits)",
          group="Registration", unit="frames", min=1, soft_max=60),
    # Clocks (fusion/engine/clocks.py): sensors recorded on different PCs. A change puts the
    # sensors on another timeline, so Re-fuse reads the take again (engine.refuse refuses).
    Param("clock_sync", "auto", "Clock Sync", "Estimate each sensor's time offset (and "
          "drift on long takes) from the skeletons where the take does not give it, or keep "
          "the recorded timestamps", group="Clocks",
          choices=(("auto", "Auto", "Estimate the offsets the take and the locked sensors "
                                    "do not give"),
                   ("off", "Off", "The timestamps as recorded (plus the given offsets)"))),
    Param("clock_max_offset_s", 10.0, "Max Clock Offset", "Largest time offset (seconds) "
          "searched for between two sensors' clocks", group="Clocks", gt=0.0, max=3600.0,
          soft_max=60.0, cli="--clock-max-offset"),
    # The robust method (docs/method.md, "The robust method"): every stage switchable.
    Param("robust_resample", True, "Sub-frame Resampling", "Robust: interpolate each sensor "
          "to the output frame's exact time (the cameras are not synchronised)",
          group="Robust"),
    Param("robust_relabel", True, "Use Mirrored Views", "Robust: swap the left/right labels "
          "of back-facing (mirrored) skeletons back and use them, found from "
          "label-independent cues (feet, knees, walking direction, faces, the other sensors)",
          group="Robust", cli="--no-relabel"),
    Param("robust_faces", False, "Search Faces", "Robust: also search the colour frames for "
          "faces (an extra orientation cue and face-gated registration; slower). The paper "
          "method always searches; evidence without the search makes Re-fuse read the "
          "files again (engine.core.needs_face_search)", group="Robust"),
    Param("robust_mirrored_weight", 0.5, "Mirrored Weight", "Robust: weight factor of a "
          "swapped-back (back-facing) view: the most it can be when Measure Mirrored Weight "
          "is on (and the factor used where it cannot be measured), the factor itself when "
          "off", group="Robust", min=0.0, max=1.0),
    # docs/robust.md, "Weights of the back views": a fixed factor suits one sensor model
    Param("robust_mirrored_auto", True, "Measure Mirrored Weight", "Robust: measure each "
          "sensor's mirrored-view factor from the take (how far its swapped-back views sit "
          "from the frontal views of the same frames, low-passed as the filter does, against "
          "the frontal views' own disagreement), at most Mirrored Weight and at least "
          "Inferred Weight (a tracked back view counts no less than a guessed joint)",
          group="Robust"),
    Param("robust_inferred_weight", 0.1, "Inferred Weight", "Robust: weight of an INFERRED "
          "joint (a TRACKED one weighs 1)", group="Robust", min=0.0, max=1.0),
    Param("robust_crossfade_frames", 5, "Cross-fade", "Robust: a sensor's weight ramps in and "
          "out over this many frames where its data starts or stops (no pops)",
          group="Robust", unit="frames", min=0, soft_max=30),
    Param("robust_scale_m", 0.05, "Agreement Scale", "Robust: distance from the consensus "
          "at which a sensor's weight halves (Cauchy kernel)", group="Robust", unit="m",
          gt=0.0, soft_max=0.3),
    Param("robust_reject_m", 0.15, "Outlier Distance", "Robust: a sensor farther than this "
          "from the others' consensus is rejected for that joint", group="Robust", unit="m",
          gt=0.0, soft_max=1.0),
    Param("gap_fill", True, "Fill Gaps", "Robust: every joint in every frame (short gaps "
          "interpolated, long ones rebuilt from the parent at the bone's length; marked "
          "filled)", group="Cleanup"),
    Param("gap_interp_frames", 10, "Interpolated Gap", "Robust: gaps up to this long are "
          "interpolated; longer ones are rebuilt from the parent joint", group="Cleanup",
          unit="frames", min=0, soft_max=60),
    Param("gap_guesses", True, "Fill Over Guesses", "Robust: a short stretch (up to Guess "
          "Span) where no sensor tracks a joint, only guesses it (inferred), is filled from "
          "the tracked frames around it instead of using the guess", group="Cleanup"),
    Param("gap_guess_s", 1.0, "Guess Span", "Robust: with Fill Over Guesses, guessed "
          "stretches up to this long are filled from the tracked frames around them; a "
          "longer one keeps the guess (a limb's pose drifts from the tracked frames' within "
          "about a second)", group="Cleanup", unit="s", min=0.0, soft_max=5.0),
    Param("filter", "butterworth", "Filter", "Robust: temporal filter of the fused motion",
          group="Cleanup", panel=True,
          choices=(("butterworth", "Butterworth", "Zero-phase low-pass (forward-backward), "
                                                  "cutoffs per joint group"),
                   ("one_euro", "One Euro", "Adaptive low-pass (causal: it lags a little)"),
                   ("none", "None", "No temporal filter"))),
    Param("filter_order", 2, "Filter Order", "Butterworth order (the forward-backward pass "
          "doubles it)", group="Cleanup", min=1, max=8),
    Param("filter_torso_hz", 4.0, "Torso Cutoff", "Butterworth cutoff of the torso joints",
          group="Cleanup", unit="Hz", gt=0.0, soft_max=15.0, panel=True),
    Param("filter_head_hz", 4.0, "Head Cutoff", "Butterworth cutoff of the head joints",
          group="Cleanup", unit="Hz", gt=0.0, soft_max=15.0),
    Param("filter_arms_hz", 6.0, "Arms Cutoff", "Butterworth cutoff of the arm joints",
          group="Cleanup", unit="Hz", gt=0.0, soft_max=15.0, panel=True),
    Param("filter_legs_hz", 6.0, "Legs Cutoff", "Butterworth cutoff of the leg joints",
          group="Cleanup", unit="Hz", gt=0.0, soft_max=15.0, panel=True),
    Param("one_euro_min_cutoff", 1.0, "One Euro Cutoff", "One Euro: cutoff at rest",
          group="Cleanup", unit="Hz", gt=0.0, soft_max=10.0),
    Param("one_euro_beta", 0.5, "One Euro Beta", "One Euro: cutoff increase per m/s of speed",
          group="Cleanup", min=0.0, soft_max=10.0),
    Param("bone_lengths", True, "Constant Bones", "Robust: constant bone lengths over the "
          "take (a least-squares fit keeping the bone directions)", group="Cleanup",
          panel=True),
    Param("foot_lock", True, "Foot Lock", "Robust: foot contacts detected and held still on "
          "the floor (no skate, no floor penetration)", group="Cleanup", panel=True),
    Param("foot_speed_mps", 0.25, "Contact Speed", "A foot slower than this near the floor is "
          "in contact", group="Cleanup", unit="m/s", gt=0.0, soft_max=1.0),
    Param("foot_height_m", 0.08, "Contact Height", "... within this of the floor",
          group="Cleanup", unit="m", gt=0.0, soft_max=0.3),
    Param("foot_blend_frames", 3, "Contact Blend", "The hold fades in and out over this many "
          "frames", group="Cleanup", unit="frames", min=0, soft_max=15),
    Param("foot_lock_radius_m", 0.03, "Contact Drift", "A held foot whose measured position "
          "drifts farther than this gets a new anchor (a pivot or shuffle)", group="Cleanup",
          unit="m", gt=0.0, soft_max=0.2),
    Param("foot_adaptive", True, "Adaptive Contacts", "Robust: the contact tests adapt to "
          "the take's noise: each foot's own floor, its jitter measured on the planted "
          "frames, and a contact lasts while the foot stays within that jitter of its spot "
          "(off: the fixed speed and height tests alone)", group="Cleanup"),
    Param("foot_glide_mps", 0.05, "Glide Speed", "A stretch of contact along which the foot "
          "moves steadily faster than this is a shuffle, not a plant: it is left as "
          "measured, not held (0: hold every contact)", group="Cleanup", unit="m/s", min=0.0,
          soft_max=0.5),
)
# Parameters of the clocks: a change needs the evidence gathered again on a new timeline.
CLOCK_PARAMS = ("clock_sync", "clock_max_offset_s", "time_offsets")

BY_NAME = {p.name: p for p in SPEC}
DEFAULTS = {p.name: p.default for p in SPEC}
METHODS = BY_NAME["method"].choice_ids
REGISTRATION_MODES = BY_NAME["registration"].choice_ids
# Parameters whose change needs the images again (refuse raises; fuse instead).
IMAGE_PARAMS = tuple(p.name for p in SPEC if p.needs_images)


def _sigma_rho(p) -> str | None:
    if not p.rho >= p.sigma:
        return f"need 0 < sigma <= rho, got sigma={p.sigma}, rho={p.rho}"
    return None


# Checks between parameters: each returns an error message or None.
CROSS_CHECKS = (_sigma_rho,)


class _Methods:
    def with_(self, **kw) -> "FusionParams":
        return replace(self, **kw)

    def validate(self) -> "FusionParams":
        """Self, or TakeError naming the first bad parameter and why."""
        for p in SPEC:
            msg = p.error(getattr(self, p.name))
            if msg:
                raise TakeError(msg)
        for check in CROSS_CHECKS:
            msg = check(self)
            if msg:
                raise TakeError(msg)
        return self

    def as_dict(self) -> dict:
        d = asdict(self)
        d["overrides"] = [asdict(o) for o in self.overrides]
        d["time_offsets"] = [list(t) for t in self.time_offsets]
        return d


FusionParams = make_dataclass(
    "FusionParams",
    [(p.name, p.type, field(default=p.default)) for p in SPEC]
    + [("sensors", tuple, field(default=())),              # camera names to use; empty: all
       ("overrides", tuple, field(default_factory=tuple)),
       # ((camera name, seconds added to its timestamps), ...): used as given, not estimated
       ("time_offsets", tuple, field(default=()))],
    bases=(_Methods,), frozen=True)
FusionParams.__module__ = __name__
FusionParams.__doc__ = ("The fusion's parameters: one field per :data:`SPEC` entry, then "
                        "``sensors`` (camera names to use; empty: all), ``overrides`` "
                        "(:class:`Override` rules) and ``time_offsets`` ((camera name, "
                        "seconds) pairs used as given).")

# Named starting points offered in the panel. Motion-dependent, as the paper says of sigma/rho.
# The filter cutoffs follow the motion's speed: walking limbs move below 4-6 Hz, running legs
# and arms faster, a boxer's hands fastest.
PRESETS = {
    "default": {},
    "walking": dict(sigma=1.2, rho=2.0, filter_torso_hz=4.0, filter_head_hz=4.0,
                    filter_arms_hz=6.0, filter_legs_hz=6.0),
    "running": dict(sigma=1.4, rho=2.5, filter_torso_hz=6.0, filter_head_hz=6.0,
                    filter_arms_hz=8.0, filter_legs_hz=10.0, foot_speed_mps=0.3),
    "boxing": dict(sigma=1.6, rho=3.0, min_motion_m=0.01, filter_torso_hz=5.0,
                   filter_head_hz=5.0, filter_arms_hz=10.0, filter_legs_hz=6.0),
}
for _name, _values in PRESETS.items():
    for _k in _values:
        if _k not in BY_NAME:
            raise AssertionError(f"preset {_name!r} sets unknown parameter {_k!r}")


def preset_values(name: str) -> dict:
    """Every SPEC parameter's value in preset ``name`` (the defaults plus its changes)."""
    if name not in PRESETS:
        raise TakeError(f"unknown preset {name!r} (presets: {', '.join(PRESETS)})")
    return {**DEFAULTS, **PRESETS[name]}


def preset_summary(name: str) -> str:
    return ", ".join(f"{k}={v}" for k, v in PRESETS[name].items()) or "the spec defaults"


def known_values(name: str, *extra) -> list:
    """The exact values parameter ``name`` is known to take: ``extra``, its default and
    every preset's. UIs that store float32 use it to recover the double they came from."""
    out = list(extra) + [DEFAULTS[name]]
    out += [v[name] for v in PRESETS.values() if name in v]
    return out
