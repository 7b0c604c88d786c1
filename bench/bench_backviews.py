"""The back-facing views' measured weight (robust_mirrored_auto) against the fixed factor,
on takes whose back views are noisier than the default sensor model's.

    python bench/bench_backviews.py [--split tuning|heldout|heldout2]

- tuning: the stress takes it was developed on, back_noise_m=0.06 on walk360-pair and
  boxing-ring3, seed 31 (bench_stress.py builds the same takes);
- heldout: back_noise_m 0.04 and 0.09 on cmu-ring4 and walk360-ring3, seeds 41-42, not
  looked at while developing (run once, on the first version of the measure, reported as
  is in docs/robust.md);
- heldout2: the same with seeds 43-44, run once on the final version.

Per take: the best single sensor (true rig), paper, robust with the fixed factor
(robust_mirrored_auto off), robust as measured (the default), their ratios to the best
sensor, and the factors measured per sensor (* where not measured). Writes
bench/results/backviews-SPLIT.json.
"""
from __future__ import annotations

import argparse
import pathlib
import shutil
import sys
import tempfile
import warnings

import bench_robust as br
import bench_stress as bs


def takes(split):
    if split == "tuning":
        return [("walk360-pair-back_noise_m=0.06-s31",
                 dict(bs.WALK, sensors=2, seed=31, set=["back_noise_m=0.06"])),
                ("boxing-ring3-back_noise_m=0.06-s31",
                 dict(bs.BOX, sensors=3, seed=31, set=["back_noise_m=0.06"]))]
    out = []
    seeds = (43, 44) if split == "heldout2" else (41, 42)
    for noise in ("0.04", "0.09"):
        for name, kw in (("cmu-ring4", dict(bs.CMU, sensors=4)),
                         ("walk360-ring3", dict(bs.WALK, sensors=3))):
            for seed in seeds:
                out.append((f"{name}-back_noise_m={noise}-s{seed}",
                            dict(kw, seed=seed, set=[f"back_noise_m={noise}"])))
    return out


def run(take_list, tmp):
    rows = []
    for name, d, paper, rob, best, b, _sec in br.simulated_pairs(take_list, tmp):
        fixed = br.refuse(rob, br.FusionParams(method="robust", robust_mirrored_auto=False))
        f_a, f_f, f_p = (br.figures(x, d, 0.0) for x in (rob, fixed, paper))
        mw = rob.quality_summary["mirrored_weights"]["sensors"]
        r = dict(take=name, best_sensor=best, single=b, paper=f_p["mpjpe"],
                 fixed=f_f["mpjpe"], measured=f_a["mpjpe"], fixed_ratio=f_f["mpjpe"] / b,
                 measured_ratio=f_a["mpjpe"] / b, swaps=f_a["swaps"],
                 coverage=f_a["coverage"],
                 weights={k: dict(weight=v["weight"], status=v["status"]) for k, v in mw.items()})
        rows.append(r)
        ws = " ".join(f"{k}:{v['weight']:.2f}{'' if v['status'] == 'measured' else '*'}"
                      for k, v in mw.items())
        br.log(f"{name:<38}{b:>7.1f} {best:<5}{f_p['mpjpe']:>7.1f}{f_f['mpjpe']:>7.1f}"
               f"{f_a['mpjpe']:>7.1f}{r['fixed_ratio']:>7.2f}{r['measured_ratio']:>7.2f}"
               f"{100 * f_a['swaps']:>6.1f}{100 * f_a['coverage']:>7.1f}  {ws}")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", default="tuning", choices=("tuning", "heldout", "heldout2"))
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", RuntimeWarning)
    br.log(f"{'take':<38}{'single':>7} {'':<5}{'paper':>7}{'fixed':>7}{'meas.':>7}"
           f"{'x fix':>7}{'x meas':>7}{'swaps':>6}{'cover':>7}  factors")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_backviews_"))
    try:
        rows = run(takes(args.split), tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    br.write_results(f"backviews-{args.split}.json", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
