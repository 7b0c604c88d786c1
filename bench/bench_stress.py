"""Stress takes outside bench_robust's tuning and held-out splits: how the robust method
holds up where the sensors behave otherwise than in the splits.

- the simulator's ``hard`` sensor model (more noise, guesses, glitches, dropped frames,
  clock offsets), the Azure Kinect preset, a 2-sensor boxing rig, seeds 21-22;
- one sensor-model parameter at a time far from its default (``--set``), seed 31, on three
  rigs and motions;
- short fast-turning 2-sensor BVH walks (Xia, CMU, 360-degree turn in under 3 s), seeds
  23-28, normal and hard.

Some of these were looked at while changing the method (docs/accuracy.md, "Stress takes",
names them); they are not a held-out split. Per take: the best single sensor (true rig),
paper and robust MPJPE (mm), robust / best, swapped frames, coverage, foot slide, and
whether the result warned about its orientation. `--markdown FILE` renders a results file.
Writes bench/results/stress.json.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys
import tempfile
import warnings

import bench_robust as br

WALK, BOX = dict(builtin="walk360"), dict(builtin="boxing")
CMU = dict(motion=str(br.BVH / "cmu_002_01_walk.bvh"), turn360=True)
XIA = dict(motion=str(br.BVH / "xia_neutral_01_000.bvh"), turn360=True)
ASSIMP = str(br.BVH / "assimp_Boxing_Toes.bvh")
KNOBS = ("bias_towards_sensor_m=0.05", "back_angle_deg=110", "side_band_deg=40",
         "glitch_rate=0.1", "inferred_error_m=0.3", "noise_corr_frames=8", "noise_m=0.02",
         "back_noise_m=0.06", "drop_rate=0.1", "timestamp_jitter_us=8000",
         "start_offset_max_s=2.0")


def takes(quick=False):
    out = []
    for s in ((21,) if quick else (21, 22)):
        out += [
            (f"walk360-ring4-hard-s{s}", dict(WALK, sensors=4, seed=s, difficulty="hard")),
            (f"walk360-pair-hard-s{s}", dict(WALK, sensors=2, seed=s, difficulty="hard")),
            (f"boxing-ring3-hard-s{s}", dict(BOX, sensors=3, seed=s, difficulty="hard")),
            (f"boxing-pair-s{s}", dict(BOX, sensors=2, seed=s)),
            (f"walk360-ring3-azure-s{s}", dict(WALK, sensors=3, seed=s, preset="azure_kinect",
                                               joint_set="azure_kinect")),
            (f"assimp-pair-azure-s{s}", dict(motion=ASSIMP, cut=(300, 700), sensors=2, seed=s,
                                             preset="azure_kinect", joint_set="azure_kinect")),
            (f"assimp-ring3-hard-s{s}", dict(motion=ASSIMP, cut=(2000, 2400), sensors=3,
                                             seed=s, difficulty="hard")),
            (f"xia-pair-hard-s{s}", dict(XIA, sensors=2, seed=s, difficulty="hard")),
        ]
    rigs = (("walk360-pair", dict(WALK, sensors=2)), ("boxing-ring3", dict(BOX, sensors=3)),
            ("cmu-ring4", dict(CMU, sensors=4)))
    for name, kw in rigs[:1] if quick else rigs:
        for k in (("normal",) + KNOBS)[: 3 if quick else None]:
            extra = {} if k == "normal" else dict(set=[k])
            out.append((f"{name}-{k}-s31", dict(kw, seed=31, **extra)))
    if not quick:
        for diff in ("normal", "hard"):
            for name, kw in (("xia", XIA), ("cmu", CMU)):
                for s in range(23, 29):
                    out.append((f"{name}-pair-{diff}-s{s}",
                                dict(kw, sensors=2, seed=s, difficulty=diff)))
    return out


def run(take_list, tmp):
    rows = []
    for name, d, paper, rob, best, b, sec in br.simulated_pairs(take_list, tmp):
        f, fp = br.figures(rob, d, sec), br.figures(paper, d, 0.0)
        warned = any(w.startswith("orientation:") for w in rob.warnings)
        r = dict(take=name, best_sensor=best, single=b, paper=fp["mpjpe"], robust=f["mpjpe"],
                 ratio=f["mpjpe"] / b, swaps=f["swaps"], coverage=f["coverage"],
                 slide=f["slide"], orientation_warning=warned, seconds=sec)
        rows.append(r)
        br.log(f"{name:<46}{b:>7.1f} {best:<6}{fp['mpjpe']:>7.1f}{f['mpjpe']:>7.1f}"
               f"{r['ratio']:>6.2f}{100 * f['swaps']:>7.1f}{100 * f['coverage']:>7.1f}"
               f"{br._fmt(f['slide']):>7}{'  warned' if warned else ''}")
    return rows


def markdown(rows) -> str:
    out = ["| take | best single | paper | robust | robust / best | swaps % | coverage % | "
           "slide | orientation warning |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['take']} | {r['single']:.1f} ({r['best_sensor']}) | {r['paper']:.1f} "
                   f"| **{r['robust']:.1f}** | {r['ratio']:.2f} | {100 * r['swaps']:.1f} | "
                   f"{100 * r['coverage']:.1f} | {br._fmt(r['slide'])} | "
                   f"{'yes' if r['orientation_warning'] else ''} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="a few takes only")
    ap.add_argument("--markdown", metavar="RESULTS_JSON")
    args = ap.parse_args(argv)
    if args.markdown:
        print(markdown(json.loads(pathlib.Path(args.markdown).read_text())["rows"]))
        return 0
    warnings.simplefilter("ignore", RuntimeWarning)
    br.log(f"{'take':<46}{'single':>7} {'':<6}{'paper':>7}{'robust':>7}{'x':>6}"
           f"{'swaps':>7}{'cover':>7}{'slide':>7}")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_stress_"))
    try:
        rows = run(takes(args.quick), tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    worst = max(rows, key=lambda r: r["ratio"]) if rows else None
    summary = dict(takes=len(rows),
                   over_0_6x=[r["take"] for r in rows if r["ratio"] > 0.6],
                   with_swaps=[r["take"] for r in rows if r["swaps"] > 0],
                   silent_swaps=[r["take"] for r in rows
                                 if r["swaps"] > 0.05 and not r["orientation_warning"]],
                   worst=worst and dict(take=worst["take"], ratio=worst["ratio"]))
    br.log(json.dumps(summary, indent=1))
    br.write_results("stress.json", dict(rows=rows, summary=summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
