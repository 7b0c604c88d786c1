"""``python -m fusion fuse PATH -o fused.csv``: fuse a take into fused.csv (+ a JSON report)."""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from .errors import TakeError
from .params import FusionParams, PRESETS

# every numeric parameter gets a --flag of the same name (underscores -> dashes)
_NUMERIC = [(f, t) for f, t in (
    ("sigma", float), ("rho", float), ("min_motion_m", float), ("occlusion_tol_m", float),
    ("occlusion_window_px", int), ("normal_radius_m", float), ("normal_min_points", int),
    ("face_gap_frames", int), ("face_region_scale", float), ("face_max_dist", float),
    ("face_size_factor", float), ("face_pos_tol", float), ("face_min_neighbors", int),
    ("face_min_support", int),
    ("continuity_min_dot", float), ("continuity_max_frames", int), ("fallback_margin", float),
    ("front_max_turn_deg", float),
    ("registration_min_s1", float), ("registration_min_joints", int),
    ("registration_iterations", int), ("registration_near_face_frames", int), ("registration_frame_max_rms_m", float), ("tie_eps", float),
    # the robust method
    ("robust_mirrored_weight", float), ("robust_inferred_weight", float),
    ("robust_crossfade_frames", int), ("robust_scale_m", float), ("robust_reject_m", float),
    ("gap_interp_frames", int), ("filter_order", int), ("filter_torso_hz", float),
    ("filter_head_hz", float), ("filter_arms_hz", float), ("filter_legs_hz", float),
    ("one_euro_min_cutoff", float), ("one_euro_beta", float), ("foot_speed_mps", float),
    ("foot_height_m", float), ("foot_blend_frames", int), ("foot_lock_radius_m", float))]
# the robust method's stages, each switchable: --no-<name>
_ROBUST_SWITCHES = (
    ("robust_resample", "interpolate each sensor to the output frame's time"),
    ("robust_relabel", "swap mirrored (back-facing) skeletons' left and right back and use them"),
    ("gap_fill", "fill every joint in every frame (interpolated / from the parent bone)"),
    ("bone_lengths", "constant bone lengths over the take"),
    ("foot_lock", "foot contacts held still on the floor"))


def add_arguments(p):
    p.add_argument("path", help="take folder or take.json (or another format the readers know)")
    p.add_argument("-o", "--output", required=True, help="fused.csv to write")
    p.add_argument("--method", choices=("robust", "paper", "average"), default="robust",
                   help="robust (default): weighted fusion of every view with temporal "
                   "cleanup; paper: the paper's per-joint choice; average: naive mean")
    p.add_argument("--filter", choices=("butterworth", "one_euro", "none"), default=None,
                   help="robust method's temporal filter (default butterworth, zero phase)")
    for name, what in _ROBUST_SWITCHES:
        p.add_argument("--no-" + name.replace("robust_", "").replace("_", "-"), dest=name,
                       action="store_false", default=None, help=f"robust: do not {what}")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help="start from a named parameter preset")
    d = FusionParams()
    for name, typ in _NUMERIC:
        p.add_argument("--" + name.replace("_", "-"), dest=name, type=typ, default=None,
                       help=f"default {getattr(d, name)} (see docs/method.md)")
    p.add_argument("--registration", choices=("take", "frame"), default=None,
                   help="one transform per sensor for the take (default) or per frame")
    p.add_argument("--no-mirror-check", dest="mirror_check", action="store_false", default=None,
                   help="keep candidates whose skeleton is left/right swapped against the "
                        "actor's front (the paper has no such check)")
    p.add_argument("--no-front-tracking", dest="front_tracking", action="store_false",
                   default=None, help="the actor's front only from face-found sensors (stale "
                   "between faces) instead of tracked frame by frame")
    p.add_argument("--no-unmirror", dest="unmirror_last_resort", action="store_false",
                   default=None, help="keep a frame's candidates mirrored when all of them are "
                   "(instead of swapping left and right back)")
    p.add_argument("--sensors", default=None, help="comma-separated camera names to use")
    p.add_argument("--report", default=None, help="write the provenance/registration JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def params_from_args(args) -> FusionParams:
    kw = dict(PRESETS.get(args.preset or "default", {}))
    kw["method"] = args.method
    for name, _ in _NUMERIC:
        v = getattr(args, name)
        if v is not None:
            kw[name] = v
    if args.registration:
        kw["registration"] = args.registration
    if args.filter:
        kw["filter"] = args.filter
    for flag in ("mirror_check", "front_tracking", "unmirror_last_resort") + tuple(
            n for n, _ in _ROBUST_SWITCHES):
        if getattr(args, flag) is not None:
            kw[flag] = getattr(args, flag)
    if args.sensors:
        kw["sensors"] = tuple(s.strip() for s in args.sensors.split(",") if s.strip())
    return FusionParams(**kw)


class _Bar:
    def __init__(self, enabled):
        self.enabled = enabled and sys.stderr is not None
        self.t0 = time.perf_counter()
        self.last = -1

    def __call__(self, fraction, message):
        if not self.enabled:
            return
        pct = int(100 * fraction)
        if pct == self.last:
            return
        self.last = pct
        n = pct // 4
        el = time.perf_counter() - self.t0
        sys.stderr.write(f"\r[{'#' * n}{'.' * (25 - n)}] {pct:3d}% {message} {el:.0f}s  ")
        if fraction >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run(args) -> int:
    from .readers import load_take
    from .engine import fuse, build_report
    from .fused_csv import write_fused_csv
    params = params_from_args(args)
    take = load_take(args.path)
    out_dir = os.path.dirname(os.path.abspath(args.output))
    if not os.path.isdir(out_dir):
        raise TakeError("the output folder does not exist", out_dir)
    result = fuse(take, params, progress=_Bar(not args.quiet))
    write_fused_csv(args.output, result.joint_set, result.timestamps_us, result.positions,
                    result.source_names())
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if args.report:
        rep = build_report(result)
        tmp = args.report + ".part"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(rep, f, indent=1)
        os.replace(tmp, args.report)
    n = result.n_frames
    cov = float(np.isfinite(result.positions).all(axis=-1).mean()) if n else 0.0
    print(f"fused {n} frames x {len(result.joint_set)} joints from "
          f"{len(result.sensor_names)} sensors ({params.method}); coverage {100 * cov:.1f} % "
          f"-> {args.output}", file=sys.stderr)
    return 0
