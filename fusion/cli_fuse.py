"""``python -m fusion fuse PATH -o fused.csv``: fuse a take into fused.csv (+ a JSON report)."""
from __future__ import annotations

import json
import os
import sys
import time

from .errors import TakeError
from .params import FusionParams, PRESETS, SPEC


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
    p.add_argument("path", help="take folder or take.json (or another format the readers know)")
    p.add_argument("-o", "--output", required=True, help="fused.csv to write")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help="start from a named parameter preset")
    for spec in SPEC:
        _add_param_flag(p, spec)
    p.add_argument("--sensors", default=None, help="comma-separated camera names to use")
    p.add_argument("--report", default=None, help="write the provenance/registration JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def params_from_args(args) -> FusionParams:
    """The preset (if any), then every parameter flag given."""
    kw = dict(PRESETS.get(args.preset or "default", {}))
    for spec in SPEC:
        v = getattr(args, spec.name)
        if v is not None:
            kw[spec.name] = v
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
    return 0
