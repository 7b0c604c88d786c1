"""``python -m fusion fuse PATH -o fused.csv``: fuse a take into fused.csv (+ a JSON report)."""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from .errors import TakeError
from .params import FusionParams, PRESETS, SPEC

# exit status of --strict when a sensor was refused or could not be registered
EXIT_REFUSED = 3


def _add_param_flag(p, spec):
    """One flag per parameter of the spec; every default None, so only given flags count."""
    unit = f" {spec.unit}" if spec.unit and spec.unit != "frames" else ""
    if spec.type is bool:
        p.add_argument(spec.flag, dest=spec.name, default=None,
                       action="store_false" if spec.default else "store_true",
                       help=f"{spec.description} (default: {'on' if spec.default else 'off'})")
    elif spec.choices:
        p.add_argument(spec.flag, dest=spec.name, choices=spec.choice_ids, default=None,
                       help=f"{spec.description} (default {spec.default})")
    else:
        p.add_argument(spec.flag, dest=spec.name, type=spec.type, default=None,
                       help=f"{spec.description} (default {spec.default}{unit}; "
                            "see docs/method.md)")


def add_arguments(p):
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="take.json or take folder, NTU .skeleton file(s), Azure Kinect body "
                        "tracking JSON file(s), or a folder of such files (as inspect)")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate for formats without one (NTU, Azure; default 30)")
    p.add_argument("-o", "--output", required=True, help="fused.csv to write")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help="start from a named parameter preset")
    for spec in SPEC:
        _add_param_flag(p, spec)
    p.add_argument("--strict", action="store_true",
                   help=f"exit {EXIT_REFUSED} when a sensor is refused or cannot be registered "
                   "(the fused file is still written)")
    p.add_argument("--sensors", default=None, help="comma-separated camera names to use")
    p.add_argument("--time-offset", dest="time_offsets", action="append", default=[],
                   metavar="NAME=SECONDS",
                   help="seconds added to camera NAME's timestamps to put it on the take's "
                        "clock, used as given (repeatable; overrides take.json "
                        "time_offset_s; the others are estimated unless --clock-sync off)")
    p.add_argument("--report", default=None, help="write the provenance/registration JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true",
                   help="replace an existing output / report file (never a file of the take)")


def params_from_args(args) -> FusionParams:
    """The preset (if any), then every parameter flag given."""
    kw = dict(PRESETS.get(args.preset or "default", {}))
    for spec in SPEC:
        v = getattr(args, spec.name)
        if v is not None:
            kw[spec.name] = v
    if args.sensors:
        kw["sensors"] = tuple(s.strip() for s in args.sensors.split(",") if s.strip())
    kw.update(clock_params(args))
    return FusionParams(**kw)


def clock_params(args) -> dict:
    """--time-offset NAME=SECONDS (repeatable) as FusionParams.time_offsets."""
    from .engine.clocks import parse_assignments
    offs = parse_assignments(getattr(args, "time_offsets", None), "--time-offset", 86400.0)
    return {"time_offsets": tuple(offs.items())} if offs else {}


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
    take = load_take(args.paths if len(args.paths) > 1 else args.paths[0], fps=args.fps)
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
    # a joint-frame is covered where it has a position (a blend or filled value too)
    cov = float(np.isfinite(result.positions).all(axis=-1).mean()) if n else 0.0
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
