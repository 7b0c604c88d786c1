"""Unsynchronised clocks for simulated takes: a post-processing step on a written take.

The simulator writes every camera on one shared clock. Real recordings from several PCs do
not: each camera's clock starts elsewhere and runs at its own rate. ``shift_clocks`` rewrites
the ``timestamp_us`` column of some cameras' skeleton.csv as that camera's own clock would
have stamped it,

    stamp = T0 + (t - T0) * (1 + drift_ppm * 1e-6) + offset_s * 1e6

(t the true time on the shared clock, T0 the simulator's clock start), and records the truth
in ``ground_truth/clock.json``: per camera ``offset_s``, ``drift_ppm`` and the correction the
fusion should find, ``time_offset_s`` = -offset_s (take format: seconds *added* to the
camera's timestamps), exact for a camera without drift. A 30 fps camera that really ran at
29.97 fps stamps 1000 ppm too little time: ``drift_ppm=-1000``. Images are untouched (they
are named by frame index, not by time).
"""
from __future__ import annotations

import json
import os

import numpy as np

from ..errors import TakeError
from ..engine.clocks import parse_assignments  # noqa: F401  (the CLI parses with it)

MAX_OFFSET_S = 3600.0
MAX_DRIFT_PPM = 20_000.0


def true_times_us(stamps_us, offset_s: float, drift_ppm: float, t0_us: int) -> np.ndarray:
    """The shared-clock time of each stamp written by ``shift_clocks`` (its inverse)."""
    s = np.asarray(stamps_us, np.float64)
    return t0_us + (s - t0_us - offset_s * 1e6) / (1.0 + drift_ppm * 1e-6)


def shift_clocks(take_dir: str, offsets=None, drifts=None) -> dict:
    """Rewrite the clocks of the named cameras of a simulated take (see the module doc).

    ``offsets`` {camera: seconds}, ``drifts`` {camera: ppm}. Returns the clock.json dict."""
    offsets, drifts = dict(offsets or {}), dict(drifts or {})
    manifest = os.path.join(take_dir, "take.json")
    rig_path = os.path.join(take_dir, "ground_truth", "rig.json")
    try:
        with open(manifest, encoding="utf-8") as f:
            take = json.load(f)
        with open(rig_path, encoding="utf-8") as f:
            rig = json.load(f)
    except (OSError, ValueError) as e:
        raise TakeError(f"not a simulated take with ground truth ({e})", take_dir) from None
    t0 = int(rig.get("t0_us", 1_000_000))
    names = [c["name"] for c in take["cameras"]]
    for n in list(offsets) + list(drifts):
        if n not in names:
            raise TakeError(f"no camera named {n!r} (cameras: {', '.join(names)})", take_dir)
    for n, v in offsets.items():
        if abs(v) > MAX_OFFSET_S:
            raise TakeError(f"clock offset of {n} is {v} s, at most {MAX_OFFSET_S:g}")
    for n, v in drifts.items():
        if abs(v) > MAX_DRIFT_PPM:
            raise TakeError(f"clock drift of {n} is {v} ppm, at most {MAX_DRIFT_PPM:g}")
    gt_path = os.path.join(take_dir, "ground_truth", "clock.json")
    prev = {}
    if os.path.exists(gt_path):
        with open(gt_path, encoding="utf-8") as f:
            prev = json.load(f).get("cameras", {})
    out = {}
    for cam in take["cameras"]:
        n = cam["name"]
        o, d = float(offsets.get(n, 0.0)), float(drifts.get(n, 0.0))
        if n in prev and (o or d):
            raise TakeError(f"the clock of {n} was already shifted; simulate the take again",
                            take_dir)
        if o or d:
            _rewrite(os.path.join(take_dir, cam["skeleton"]), o, d, t0)
        p = prev.get(n, {})
        o, d = (o or p.get("offset_s", 0.0)), (d or p.get("drift_ppm", 0.0))
        out[n] = dict(offset_s=o, drift_ppm=d, time_offset_s=-o)
    doc = dict(format="skeleton-fusion-clock-truth", version=1, t0_us=t0,
               stamp="T0 + (t - T0) * (1 + drift_ppm * 1e-6) + offset_s * 1e6",
               cameras=out)
    tmp = gt_path + ".part"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(doc, f, indent=2)
        f.write("\n")
    os.replace(tmp, gt_path)
    return doc


def _rewrite(path, offset_s, drift_ppm, t0):
    with open(path, encoding="utf-8") as f:
        header = f.readline()
        rows = f.readlines()
    cols = header.strip().split(",")
    k = cols.index("timestamp_us")
    out = [header]
    cache = {}
    for line in rows:
        parts = line.split(",")
        ts = parts[k]
        if ts not in cache:
            t = int(ts)
            cache[ts] = str(int(round(t0 + (t - t0) * (1.0 + drift_ppm * 1e-6)
                                      + offset_s * 1e6)))
        parts[k] = cache[ts]
        out.append(",".join(parts))
    tmp = path + ".part"
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        f.writelines(out)
    os.replace(tmp, path)
