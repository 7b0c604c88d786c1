"""Clock bench: sensors' time offsets (and drift) estimated from the skeletons, against the
truth, on simulated takes shifted by known offsets and on the independent second-model takes
(shifted in memory), plus the real NW-UCLA takes (no truth: the registration residual).

    python bench/bench_clocks.py [--quick] [--out DIR]

Prints one table: take, camera, true vs estimated correction (time_offset_s, seconds added
to the camera's timestamps) and drift (ppm), the worst error over the camera's frames (in
frames), and the seconds the estimate took. Rows marked "tune" were used while developing;
"held-out" rows were not looked at until the method was fixed (see docs/method.md).
A few minutes on one core.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fusion.engine.clocks import estimate_clocks  # noqa: E402
from fusion.readers import load_take  # noqa: E402
from fusion.sim import simulate  # noqa: E402
from fusion.sim.clock import shift_clocks, true_times_us  # noqa: E402

DATA = pathlib.Path(os.environ.get("SKELETON_FUSION_DATA", ROOT.parent / "shared" / "data"))
BVH = DATA / "bvh"

# (label, split, motion, seed, preset, difficulty, sensors, frames, offsets s, drifts ppm, kw)
SIM = [
    ("boxing-v1", "tune", "boxing", 3, "kinect_v1", "normal", 3, 300,
     {"cam2": 0.37, "cam3": -1.2}, {}, dict(turn360=True)),
    ("boxing-v1-easy", "tune", "boxing", 5, "kinect_v1", "easy", 3, 300,
     {"cam2": 0.37, "cam3": -1.2}, {}, dict(turn360=True)),
    ("walk360-v1", "tune", "walk360", 3, "kinect_v1", "normal", 3, 300,
     {"cam2": 0.37, "cam3": -1.2}, {}, {}),
    ("boxing-v2", "held-out", "boxing", 101, "kinect_v2", "normal", 4, 300,
     {"cam2": 0.8, "cam3": -0.45, "cam4": 2.3}, {}, dict(turn360=True)),
    ("bvh-boxing", "held-out", "assimp_Boxing_Toes.bvh", 102, "kinect_v1", "normal", 3, 450,
     {"cam2": 0.37, "cam3": -1.2}, {}, {}),
    ("bvh-cmu-walk", "held-out", "cmu_002_01_walk.bvh", 103, "kinect_v2", "normal", 3, None,
     {"cam2": -0.6, "cam3": 0.25}, {}, dict(turn360=True)),
    ("boxing-drift", "held-out", "boxing", 104, "kinect_v1", "normal", 2, 1800,
     {"cam2": 0.37}, {"cam2": -1000.0}, dict(turn360=True)),
]
SECOND = [("walk_ring4", {1: 0.37, 2: -1.2, 3: 0.9}), ("walk_opposite2", {1: -0.8}),
          ("walk_ring3_v2", {1: 1.1, 2: -0.37})]


def errors_frames(take, res, truth_fn):
    """Per camera (true correction at its first frame, estimated, worst error over its
    frames in frames)."""
    period = 1e6 / take.fps
    out = []
    for c, cam in enumerate(take.cameras):
        ts = cam.skeleton.timestamps_us.astype(np.float64)
        true_t = truth_fn(c, ts)
        est_t = res.clocks[c].to_take_us(ts)
        err = (est_t - true_t) / period
        out.append(((true_t[0] - ts[0]) / 1e6, (est_t[0] - ts[0]) / 1e6,
                    float(np.abs(err).max())))
    return out


def run_sim(row, tmp):
    label, split, motion, seed, preset, diff, n, frames, offs, drifts, kw = row
    if motion.endswith(".bvh"):
        motion = BVH / motion
        if not motion.is_file():
            return [(label, split, "-", "BVH absent")]
    d = os.path.join(tmp, label)
    simulate(d, str(motion), sensors=n, frames=frames, seed=seed, preset=preset,
             difficulty=diff, depth=False, color=False, force=True, **kw)
    shift_clocks(d, offs, drifts)
    truth = json.load(open(os.path.join(d, "ground_truth", "clock.json")))["cameras"]
    take = load_take(d)
    t0 = time.perf_counter()
    res = estimate_clocks(take, max_offset_s=5.0)
    dt = time.perf_counter() - t0

    def tf(c, ts):
        tr = truth[take.cameras[c].name]
        return true_times_us(ts, tr["offset_s"], tr["drift_ppm"], 1_000_000)
    return _rows(label, split, take, res, tf, dt,
                 {k: v.get("drift_ppm", 0.0) for k, v in truth.items()})


def run_second(name, offs):
    d = DATA / "second_model" / name
    if not d.is_dir():
        return [(name, "held-out", "-", "second_model absent")]
    take = load_take(str(d))
    for c, o in offs.items():           # shifted in memory: camera c's clock runs o s ahead
        s = take.cameras[c].skeleton
        s.timestamps_us = s.timestamps_us + int(round(o * 1e6))
    take.reset_timeline()
    t0 = time.perf_counter()
    res = estimate_clocks(take, max_offset_s=5.0)
    dt = time.perf_counter() - t0
    return _rows(f"2nd:{name}", "held-out", take, res,
                 lambda c, ts: ts - offs.get(c, 0.0) * 1e6, dt, {})


def _rows(label, split, take, res, tf, dt, drifts):
    out = []
    for c, (tru, est, worst) in enumerate(errors_frames(take, res, tf)):
        k = res.clocks[c]
        name = take.cameras[c].name
        true_ppm = -drifts.get(name, 0.0)
        out.append((label, split, name, f"{tru:+8.4f}", f"{est:+8.4f}",
                    f"{true_ppm:+6.0f}", f"{k.drift * 1e6:+6.0f}", f"{worst:5.2f}",
                    k.source, f"{dt:5.1f}" if c == 0 else ""))
    for w in res.warnings:
        out.append((label, split, "", "warning: " + w[:110]))
    return out


def run_nwucla():
    from fusion.engine import fuse
    from fusion.params import FusionParams
    out = []
    root = DATA / "nwucla"
    if not root.is_dir():
        return [("nwucla", "real", "-", "absent")]
    for d in sorted(root.iterdir()):
        res = []
        for mode in ("off", "auto"):
            t0 = time.perf_counter()
            r = fuse(load_take(str(d)), FusionParams(method="average", clock_sync=mode))
            res.append((r, time.perf_counter() - t0))
        (r0, _), (r1, dt) = res
        offs = ", ".join(f"{n} {v['time_offset_s']:+.3f}" for n, v in
                         r1.sync["clocks"].items() if v["source"] == "estimated")
        dups = ", ".join(f"{x['duplicate']}={x['original']}" for x in r1.sync["duplicates"])
        w0 = max(r0.residuals_mm.values()) if r0.residuals_mm else float("nan")
        w1 = max(r1.residuals_mm.values()) if r1.residuals_mm else float("nan")
        out.append((d.name, "real", f"worst residual recorded {w0:6.1f} mm -> {w1:6.1f} mm",
                    f"offsets: {offs or '-'}", f"duplicates: {dups or '-'}", f"{dt:.1f} s"))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tuning rows and NW-UCLA only")
    a = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-clocks-") as tmp:
        for r in SIM:
            if a.quick and r[1] != "tune":
                continue
            rows += run_sim(r, tmp)
    if not a.quick:
        for name, offs in SECOND:
            rows += run_second(name, offs)
    rows += run_nwucla()
    print("| take | split | camera | true offset s | est. offset s | true ppm | est. ppm | "
          "worst err (frames) | source | seconds |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(str(x) for x in r) + " |")
    worst = {}
    for r in rows:
        if len(r) == 10:
            worst[r[1]] = max(worst.get(r[1], 0.0), float(r[7]))
    out = ROOT / "bench" / "results"
    out.mkdir(exist_ok=True)
    (out / "clocks.json").write_text(json.dumps(dict(
        worst_error_frames=worst, rows=[list(map(str, r)) for r in rows]), indent=1))


if __name__ == "__main__":
    main()
