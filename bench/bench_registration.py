"""Registration benchmark: rig x motion on skeleton-only simulated takes, the second model's
takes and the real multi-view takes.

For every simulated take (the actor turning 420 degrees while acting in place, skeleton only,
no faces) it fuses with the default parameters and prints, once with free-running clocks
(the simulator's default) and once with clocks in step: sensors registered, the worst
pair's rotation (deg) and translation (mm) error of the relative pose against the
simulator's true rig; then the worst pair residual after registration (mm) and the seconds
of both fusions. The second model's takes are graded against their rig.json the same
way; the real takes (no ground truth) by their residuals and which sensors were refused.

    python bench/bench_registration.py [--quick] [--seeds 11,12] [--out bench/results/registration.json]

Seeds 3 and 5 were used while developing (tuning); the default seeds 11 and 12 are held out.
A measurement, not a test: it never fails on numbers.
"""
import argparse
import json
import os
import pathlib
import shutil
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fusion.engine import fuse                   # noqa: E402
from fusion.engine.report import build_report    # noqa: E402
from fusion.params import FusionParams           # noqa: E402
from fusion.readers import load_take             # noqa: E402
from fusion.sim import simulate, get_model       # noqa: E402

DATA = pathlib.Path(os.environ.get("SKELETON_FUSION_DATA", ROOT.parent / "shared" / "data"))
BVH = DATA / "bvh"

RIGS = {"front/back 2": 2, "ring 3": 3, "ring 4": 4}
MOTIONS = {
    "walk360 (builtin)": "walk360",
    "boxing (builtin)": "boxing",
    "xia walk (BVH)": str(BVH / "xia_neutral_01_000.bvh"),
    "cmu walk (BVH)": str(BVH / "cmu_002_01_walk.bvh"),
    "assimp boxing (BVH)": str(BVH / "assimp_Boxing_Toes.bvh"),
}


def rot_deg(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def grade(rep, true):
    """Worst pair rotation / translation error of registered sensors against true
    camera_to_world matrices (the measure of ../shared/tools/rig_error.py sim)."""
    sens = rep["sensors"]
    reg = [n for n in sorted(true) if sens.get(n, {}).get("registered")]
    wr = wt = 0.0
    for i, a in enumerate(reg):
        for b in reg[i + 1:]:
            Wa, Wb = (np.array(sens[n]["world_from_camera"], float) for n in (a, b))
            tool = np.linalg.inv(Wa) @ Wb
            tr = np.linalg.inv(true[a]) @ true[b]
            wr = max(wr, rot_deg((np.linalg.inv(tr) @ tool)[:3, :3]))
            wt = max(wt, float(np.linalg.norm(tool[:3, 3] - tr[:3, 3]) * 1000))
    return reg, wr, wt


def run_take(path, true=None):
    take = load_take(path)
    t0 = time.perf_counter()
    res = fuse(take, FusionParams())
    dt = time.perf_counter() - t0
    rep = build_report(res)
    res_mm = [v for v in rep["registration"]["residuals_mm"].values() if v is not None]
    row = dict(sensors=len(rep["sensors"]),
               states={n: s["state"] for n, s in rep["sensors"].items()},
               worst_residual_mm=round(max(res_mm), 1) if res_mm else None,
               seconds=round(dt, 2))
    if true is not None:
        reg, wr, wt = grade(rep, true)
        row.update(registered=len(reg), rot_deg=round(wr, 2), trans_mm=round(wt, 1))
    else:
        row.update(registered=sum(s["registered"] for s in rep["sensors"].values()))
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="11,12", help="simulator seeds (3,5 were the tuning ones)")
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--quick", action="store_true", help="builtin motions, one seed, v1 only")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "registration.json"))
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    motions = dict(MOTIONS)
    presets = ["kinect_v1", "kinect_v2"]
    if a.quick:
        motions = {k: v for k, v in motions.items() if "builtin" in k}
        seeds, presets = seeds[:1], presets[:1]
    n = max(len(seeds), len(presets))
    seeds = (seeds * n)[:n]
    presets = (presets * n)[:n]
    rows = []
    tmp = tempfile.mkdtemp(prefix="benchreg-")
    hdr = (f"{'rig':<13} {'motion':<20} {'sensor':<9} {'seed':>4} "
           f"{'free clocks: reg':>5} {'deg':>6} {'mm':>7} {'synced: reg':>5} {'deg':>6} "
           f"{'mm':>7} {'resid mm':>8} {'s':>6}")
    print(hdr)
    print("-" * len(hdr))
    try:
        k = 0
        for rig, n in RIGS.items():
            for mname, motion in motions.items():
                if motion.endswith(".bvh") and not os.path.exists(motion):
                    continue
                # per cell: Kinect v1 with the first seed, Kinect v2 with the second (a
                # mix, not the full product, keeps the bench to a few minutes)
                for preset, seed in zip(presets, seeds):
                    if True:
                        js = "kinect_v2" if preset == "kinect_v2" else "kinect_v1"
                        out = {}
                        # free-running clocks (the simulator's default: each sensor starts
                        # 0-0.3 s late, so frames are up to half a period apart), and clocks
                        # in step (registration on its own)
                        for clocks, model in (("free", get_model("normal")),
                                              ("synced", get_model("normal",
                                                                   start_offset_max_s=0.0))):
                            k += 1
                            d = os.path.join(tmp, f"t{k}")
                            simulate(d, motion, sensors=n, seed=seed, frames=a.frames,
                                     joint_set=js, preset=preset, depth=False, color=False,
                                     turn_deg=420.0, in_place=True, force=True, model=model)
                            gt = json.load(open(os.path.join(d, "ground_truth", "rig.json")))
                            true = {c["name"]: np.array(c["cam_to_world"])
                                    for c in gt["cameras"]}
                            out[clocks] = run_take(d, true)
                            shutil.rmtree(d, ignore_errors=True)
                        f, y = out["free"], out["synced"]
                        row = dict(rig=rig, motion=mname, preset=preset, seed=seed,
                                   free=f, synced=y)
                        rows.append(row)
                        print(f"{rig:<13} {mname:<20} {preset:<9} {seed:>4} "
                              f"{f['registered']}/{f['sensors']:<3} {f['rot_deg']:>6.2f} "
                              f"{f['trans_mm']:>7.1f} {y['registered']}/{y['sensors']:<3} "
                              f"{y['rot_deg']:>6.2f} {y['trans_mm']:>7.1f} "
                              f"{max(f['worst_residual_mm'] or 0, y['worst_residual_mm'] or 0):>8.1f} "
                              f"{f['seconds'] + y['seconds']:>6.2f}", flush=True)
        sm = DATA / "second_model"
        if sm.is_dir():
            print("\nsecond model (held out: independent simulator and Kinect model)")
            for t in sorted(p for p in sm.iterdir() if p.is_dir() and not p.name.endswith(".gt")):
                rig = json.load(open(sm / (t.name + ".gt") / "rig.json"))["cameras"]
                true = {n: np.array(v["camera_to_world"]) for n, v in rig.items()}
                row = dict(rig="second_model", motion=t.name, **run_take(str(t), true))
                rows.append(row)
                print(f"  {t.name:<22} {row['registered']}/{row['sensors']} rot "
                      f"{row['rot_deg']:.2f} deg trans {row['trans_mm']:.1f} mm resid "
                      f"{row['worst_residual_mm']} mm {row['seconds']:.2f} s", flush=True)
        real = []
        for t in sorted((DATA / "nwucla").glob("*/take.json")):
            real.append((t.parent.name, str(t.parent)))
        for t in sorted((DATA / "ntu3").glob("*")):
            files = sorted(str(f) for f in t.glob("*.skeleton"))
            if files:
                real.append((t.name, files))
        if real:
            print("\nreal (no ground truth: residuals after registration, states)")
        for name, path in real:
            row = dict(rig="real", motion=name, **run_take(path))
            rows.append(row)
            print(f"  {name:<22} {row['registered']}/{row['sensors']} worst residual "
                  f"{row['worst_residual_mm']} mm {row['states']} {row['seconds']:.2f} s",
                  flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(rows, f, indent=1)
    print(f"\nwrote {a.out}")


if __name__ == "__main__":
    main()
