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
    p.add_argument("--sensors", default=None, help="comma-separated camera names to use")
    p.add_argument("--report", default=None, help="write the provenance/registration JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true",
                   help="replace an existing output / report file (never a file of the take)")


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
    return FusionParams(**kw)


class _Bar:
    """Progress on stderr: a bar redrawn in place on a terminal; elsewhere (a pipe, a CI
    log) a plain line every few seconds and one at the end, not ~100 carriage returns."""

    PLAIN_EVERY_S = 5.0

    def __init__(self, enabled, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and self.stream is not None
        try:
            self.tty = self.enabled and self.stream.isatty()
        except (AttributeError, ValueError):
            self.tty = False
        self.t0 = time.perf_counter()
        self.last = -1
        self.last_plain = self.t0

    def __call__(self, fraction, message):
        if not self.enabled:
            return
        pct = int(100 * fraction)
        if pct == self.last:
            return
        self.last = pct
        now = time.perf_counter()
        el = now - self.t0
        if not self.tty:
            if fraction >= 1.0 or now - self.last_plain >= self.PLAIN_EVERY_S:
                self.last_plain = now
                self.stream.write(f"{pct:3d}% {message} {el:.0f}s\n")
                self.stream.flush()
            return
        n = pct // 4
        self.stream.write(f"\r[{'#' * n}{'.' * (25 - n)}] {pct:3d}% {message} {el:.0f}s  ")
        if fraction >= 1.0:
            self.stream.write("\n")
        self.stream.flush()


def run(args) -> int:
    from .readers import load_take
    from .engine import fuse, build_report
    from .fused_csv import write_fused_csv
    from .outpath import Protected, atomic_output, check_distinct, check_output
    params = params_from_args(args)
    force = bool(getattr(args, "force", False))
    # cheap checks first (a folder, a link, no parent), so a wrong path fails before the
    # take is read; whether it is a file of the take is known once the take is loaded
    check_output(args.output, force=True, what="output")
    if args.report:
        check_output(args.report, force=True, what="report")
    check_distinct(args.output, args.report)
    take = load_take(args.path)
    protect = Protected.of_take(take)
    check_output(args.output, force=force, protect=protect, what="output")
    if args.report:
        check_output(args.report, force=force, protect=protect, what="report")
    result = fuse(take, params, progress=_Bar(not args.quiet))
    # the report is built before anything is written, so a failure there leaves no output
    rep = json.dumps(build_report(result), indent=1) if args.report else None
    write_fused_csv(args.output, result.joint_set, result.timestamps_us, result.positions,
                    result.source_names())
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if args.report:
        with atomic_output(args.report, "w", what="report") as f:
            f.write(rep)
    n = result.n_frames
    cov = float((result.source >= 0).mean()) if n else 0.0
    print(f"fused {n} frames x {len(result.joint_set)} joints from "
          f"{len(result.sensor_names)} sensors ({params.method}); coverage {100 * cov:.1f} % "
          f"-> {args.output}", file=sys.stderr)
    return 0
