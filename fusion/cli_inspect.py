"""``python -m fusion inspect PATH... [--json]``: what a take holds, per camera."""
from __future__ import annotations

import json
import os
import sys

import numpy as np

from .readers import load_take


def add_arguments(p):
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="take.json or take folder, NTU .skeleton file(s), or Azure Kinect "
                        "body tracking JSON file(s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate for formats without one (NTU, Azure; default 30)")


def summary(take) -> dict:
    """The inspect summary of a loaded take as a JSON-ready dict."""
    tl = take.timeline
    cams, details = [], []
    for cam, t in zip(take.cameras, tl.timing):
        s = cam.skeleton
        # state fractions over the rows where a body is present (absent bodies are not data)
        st = s.states[s.present] if s.states.size else np.zeros((0, len(take.joint_set)))
        n = st.size
        fr = [float((st == k).sum() / n) if n else 0.0 for k in (0, 1, 2)]
        cams.append({
            "name": cam.name,
            "frames": int(t.frames),
            "dropped": int(t.dropped),
            "first_timestamp_us": int(t.first_timestamp_us),
            "last_timestamp_us": int(t.last_timestamp_us),
            "bodies": int(len(s.body_ids)),
            "state_fractions": fr,
            "streams": list(cam.streams),
        })
        # kept apart so that each ``cameras`` entry has exactly the documented keys
        details.append({
            "name": cam.name,
            "start_offset_us": int(t.start_offset_us),
            "actor_body_id": int(s.body_ids[s.actor]) if len(s.body_ids) else None,
            "calibrated": cam.extrinsics is not None,
            # take.json time_offset_s (None: the clocks are taken as shared)
            "time_offset_s": cam.time_offset_s,
        })
    span = (tl.n_frames - 1) / take.fps if tl.n_frames else 0.0
    return {"name": take.name, "source": take.source, "joint_set": take.joint_set.name,
            "joints": len(take.joint_set), "fps": take.fps,
            "timeline_frames": int(tl.n_frames), "t0_us": int(tl.t0_us),
            "span_s": float(span), "cameras": cams, "camera_details": details,
            "warnings": list(take.warnings)}


def _text(s: dict) -> str:
    out = [f"take {s['name']}  ({s['source']})",
           f"joint set {s['joint_set']} ({s['joints']} joints), {s['fps']:g} fps",
           f"timeline {s['timeline_frames']} frames, {s['span_s']:.3f} s from "
           f"t0 = {s['t0_us']} us"]
    for c, d in zip(s["cameras"], s["camera_details"]):
        c = {**c, **d}
        f0, f1, f2 = c["state_fractions"]
        out.append(f"  camera {c['name']}: {c['frames']} frames, {c['dropped']} dropped, "
                   f"starts +{c['start_offset_us'] / 1000:.1f} ms, {c['bodies']} "
                   f"bod{'y' if c['bodies'] == 1 else 'ies'}"
                   + (f" (actor {c['actor_body_id']})" if c['bodies'] > 1 else "")
                   + f", states 0/1/2 = {f0:.3f}/{f1:.3f}/{f2:.3f}, streams "
                   f"{', '.join(c['streams'])}"
                   + (", extrinsics given" if c["calibrated"] else "")
                   + (f", clock {c['time_offset_s']:+.3f} s (take.json)"
                      if c.get("time_offset_s") is not None else ""))
    for w in s["warnings"]:
        out.append(f"warning: {w}")
    return "\n".join(out)


def run(args) -> int:
    take = load_take(args.paths if len(args.paths) > 1 else args.paths[0], fps=args.fps)
    s = summary(take)
    try:
        if args.json:
            json.dump(s, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            print(_text(s))
        sys.stdout.flush()
    except BrokenPipeError:
        # the reader of a pipe (e.g. `| head`) left early: no traceback, and none at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0
