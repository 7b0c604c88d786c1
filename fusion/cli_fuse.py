"""``python -m fusion fuse PATH -o fused.csv``: fuse a take into fused.csv (+ a JSON report)."""
from __future__ import annotations

import json
import os
import sys
import time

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
    ("registration_bias_prior_m", float), ("registration_bias_ridge", float),
    ("registration_max_residual_mm", float), ("registration_min_inlier_frames", int),
    ("registration_min_inlier_fraction", float), ("registration_loop_max_deg", float),
    ("registration_loop_max_mm", float), ("registration_frame_smooth", int))]
# exit status of --strict when a sensor was refused
EXIT_REFUSED = 3


def add_arguments(p):
    p.add_argument("path", help="take folder or take.json (or another format the readers know)")
    p.add_argument("-o", "--output", required=True, help="fused.csv to write")
    p.add_argument("--method", choices=("paper", "average"), default="paper")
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
    p.add_argument("--registration-frames", dest="registration_frames", choices=("all", "faced"),
                   default=None, help="register from every frame the sensors track, with "
                   "both left/right label hypotheses (all, default) or only from face-gated "
                   "frames (faced, the earlier method)")
    p.add_argument("--no-label-swap", dest="registration_label_swap", action="store_false",
                   default=None, help="registration: do not try a sensor's skeleton with left "
                   "and right swapped (a back view)")
    p.add_argument("--no-bias", dest="registration_bias", action="store_false", default=None,
                   help="registration: no per-sensor depth bias along the viewing rays")
    p.add_argument("--strict", action="store_true",
                   help=f"exit {EXIT_REFUSED} when a sensor is refused or cannot be registered "
                   "(the fused file is still written)")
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
    if getattr(args, "registration_frames", None):
        kw["registration_frames"] = args.registration_frames
    for flag in ("mirror_check", "front_tracking", "unmirror_last_resort",
                 "registration_label_swap", "registration_bias"):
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
    cov = float((result.source >= 0).mean()) if n else 0.0
    print(f"fused {n} frames x {len(result.joint_set)} joints from "
          f"{len(result.sensor_names)} sensors ({params.method}); coverage {100 * cov:.1f} % "
          f"-> {args.output}", file=sys.stderr)
    info = getattr(result, "registration_info", None) or {}
    bad = [n for n, st in zip(result.sensor_names, info.get("state") or [])
           if st in ("refused", "unreachable")]
    if bad:
        print(f"registration: not used: {', '.join(bad)} (see the warnings above)",
              file=sys.stderr)
        if getattr(args, "strict", False):
            return EXIT_REFUSED
    return 0
