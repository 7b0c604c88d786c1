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
    ("registration_iterations", int), ("registration_near_face_frames", int), ("registration_frame_max_rms_m", float), ("tie_eps", float))]


def add_arguments(p):
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="take.json or take folder, NTU .skeleton file(s), Azure Kinect body "
                        "tracking JSON file(s), or a folder of such files (as inspect)")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate for formats without one (NTU, Azure; default 30)")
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
    p.add_argument("--sensors", default=None, help="comma-separated camera names to use")
    p.add_argument("--time-offset", dest="time_offsets", action="append", default=[],
                   metavar="NAME=SECONDS",
                   help="seconds added to camera NAME's timestamps to put it on the take's "
                        "clock, used as given (repeatable; overrides take.json "
                        "time_offset_s; the others are estimated unless --clock-sync off)")
    p.add_argument("--clock-sync", dest="clock_sync", choices=("auto", "off"), default=None,
                   help="auto (default): estimate each sensor's time offset (and drift) from "
                        "the skeletons where not given; off: the timestamps as recorded")
    p.add_argument("--clock-max-offset", dest="clock_max_offset_s", type=float, default=None,
                   metavar="SECONDS", help="largest time offset searched for (default "
                   f"{FusionParams().clock_max_offset_s:g})")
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
    for flag in ("mirror_check", "front_tracking", "unmirror_last_resort"):
        if getattr(args, flag) is not None:
            kw[flag] = getattr(args, flag)
    if args.sensors:
        kw["sensors"] = tuple(s.strip() for s in args.sensors.split(",") if s.strip())
    kw.update(clock_params(args))
    return FusionParams(**kw)


def clock_params(args) -> dict:
    """--time-offset / --clock-sync / --clock-max-offset as FusionParams fields."""
    from .engine.clocks import parse_assignments
    kw = {}
    offs = parse_assignments(getattr(args, "time_offsets", None), "--time-offset", 86400.0)
    if offs:
        kw["time_offsets"] = tuple(offs.items())
    if getattr(args, "clock_sync", None):
        kw["clock_sync"] = args.clock_sync
    if getattr(args, "clock_max_offset_s", None) is not None:
        kw["clock_max_offset_s"] = args.clock_max_offset_s
    return kw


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
    take = load_take(args.paths if len(args.paths) > 1 else args.paths[0], fps=args.fps)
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
    return 0
