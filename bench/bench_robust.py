"""The robust method against `paper` and each take's best single sensor (issue 10).

    python bench/bench_robust.py [--quick] [--split tuning|heldout|all] [--no-speed]

Prints the table method x take (MPJPE, p95, L/R-swapped frames, jitter, bone-length std,
foot slide in contact, coverage, seconds) and writes bench/results/robust.json.

Takes (simulated skeleton-only, the fusion registers the sensors itself; the single sensors
are put in the world with the TRUE rig, i.e. oracle-registered):
- tuning split, seeds 2-3 (and 5-6 on the boxing BVH's frames 1200-2000): the takes the
  parameters were looked at on;
- held-out split, seeds 11-12: other seeds, the BVH motions, 3-sensor rings and Kinect v2,
  never looked at while choosing parameters;
- ../shared/data/second_model (an independent simulator, held out): scored with
  ../shared/tools/score_fused.py.
Speed: the whole fuse of a take with depth and colour against only decoding its frames,
and a re-fuse from the cache of a 10-minute (18,000-frame) 4-sensor take.

Figures (all in mm except jitter in m/s^2):
- MPJPE / p95: after one rigid alignment of the sequence (fusion.evaluate);
- swaps: fraction of frames whose limbs are nearer the truth mirrored;
- jitter: mean |acceleration| in excess of the truth's over the same joint-frames (as
  score_fused.py); "jit/paper" its ratio to paper's;
- bone: the largest per-bone standard deviation of the length over the take;
- slide: mean over the truth's planted feet (Foot joint within 3 cm of its lowest height
  and slower than 0.05 m/s for >= 5 frames) of the fused Foot joint's largest horizontal
  distance from where it was when the truth's foot was planted;
- coverage: share of the truth's joint-frames with a fused value.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time
import warnings

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fusion.sim import simulate                       # noqa: E402
from fusion.readers import load_take                  # noqa: E402
from fusion.params import FusionParams                # noqa: E402
from fusion.engine import fuse, refuse                # noqa: E402
from fusion.evaluate import evaluate_take, load_ground_truth   # noqa: E402
from fusion.fused_csv import write_fused_csv          # noqa: E402
from fusion.cleanup.bones import length_std_mm        # noqa: E402

DATA = pathlib.Path(os.environ.get("SKELETON_FUSION_DATA", ROOT.parent / "shared" / "data"))
TOOLS = DATA.parent / "tools"
BVH = DATA / "bvh"


def log(*a):
    print(*a, flush=True)


def takes(split):
    """(name, split, simulate kwargs)."""
    out = []
    for seed in (2, 3):
        out += [(f"walk360-ring4-s{seed}", "tuning", dict(builtin="walk360", sensors=4, seed=seed)),
                (f"boxing-ring4-s{seed}", "tuning", dict(builtin="boxing", sensors=4, seed=seed)),
                (f"walk360-pair-s{seed}", "tuning", dict(builtin="walk360", sensors=2, seed=seed))]
    # the boxing BVH's later part (frames 1200-2000: feet planted between steps, which the
    # built-in motions never are), so the foot lock had planted feet to be looked at on;
    # the held-out BVH takes below use its first frames
    f = BVH / "assimp_Boxing_Toes.bvh"
    if f.is_file():
        out += [("bvh-assimp-late-pair-s5", "tuning",
                 dict(motion=str(f), cut=(1200, 2000), sensors=2, seed=5)),
                ("bvh-assimp-late-ring4-s6", "tuning",
                 dict(motion=str(f), cut=(1200, 2000), sensors=4, seed=6))]
    for seed in (11, 12):
        out += [
            (f"walk360-ring4-s{seed}", "heldout", dict(builtin="walk360", sensors=4, seed=seed)),
            (f"walk360-pair-s{seed}", "heldout", dict(builtin="walk360", sensors=2, seed=seed)),
            (f"boxing-ring3-s{seed}", "heldout", dict(builtin="boxing", sensors=3, seed=seed)),
            (f"walk360-ring3-v2-s{seed}", "heldout", dict(builtin="walk360", sensors=3, seed=seed,
                                                          preset="kinect_v2",
                                                          joint_set="kinect_v2")),
        ]
    for seed in (11,):
        for b, extra in (("xia_neutral_01_000", dict(turn360=True)),
                         ("cmu_002_01_walk", dict(turn360=True)),
                         ("assimp_Boxing_Toes", dict(frames=240))):
            f = BVH / f"{b}.bvh"
            if f.is_file():
                out.append((f"bvh-{b.split('_')[0]}-ring4-s{seed}", "heldout",
                            dict(motion=str(f), sensors=4, seed=seed, **extra)))
                out.append((f"bvh-{b.split('_')[0]}-pair-s{seed}", "heldout",
                            dict(motion=str(f), sensors=2, seed=seed, **extra)))
    return [t for t in out if split == "all" or t[1] == split]


def _cut_bvh(src, start, stop, dst):
    """A BVH holding frames [start, stop) of ``src`` (same hierarchy and frame time)."""
    lines = pathlib.Path(src).read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line.strip().upper() == "MOTION")
    frames = lines[i + 3:][start:stop]
    dst.write_text("\n".join(lines[:i + 1] + [f"Frames: {len(frames)}", lines[i + 2]] + frames)
                   + "\n")
    return str(dst)


def _sim(folder, kw):
    kw = dict(kw)
    motion = kw.pop("motion", None)
    builtin = kw.pop("builtin", None)
    preset = kw.pop("preset", None)
    js = kw.pop("joint_set", None)
    cut = kw.pop("cut", None)
    if cut:
        motion = _cut_bvh(motion, *cut, pathlib.Path(str(folder) + ".bvh"))
    cmd = [sys.executable, "-m", "fusion", "simulate", "-o", str(folder), "--quiet", "--force",
           "--no-depth", "--no-color", "--sensors", str(kw.pop("sensors")),
           "--seed", str(kw.pop("seed"))]
    cmd += ["--motion", motion] if motion else ["--builtin", builtin]
    if preset:
        cmd += ["--preset", preset]
    if js:
        cmd += ["--joint-set", js]
    if kw.pop("turn360", False):
        cmd += ["--turn360"]
    if "difficulty" in kw:
        cmd += ["--difficulty", kw.pop("difficulty")]
    for setting in kw.pop("set", ()):
        cmd += ["--set", setting]
    if "frames" in kw:
        cmd += ["--frames", str(kw.pop("frames"))]
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)


def excess_jitter(pred, truth, fps):
    a_p = pred[2:] - 2 * pred[1:-1] + pred[:-2]
    a_t = truth[2:] - 2 * truth[1:-1] + truth[:-2]
    ok = np.isfinite(a_p).all(-1) & np.isfinite(a_t).all(-1)
    if not ok.any():
        return float("nan")
    return float((np.linalg.norm(a_p, axis=-1)[ok].mean() - np.linalg.norm(a_t, axis=-1)[ok].mean())
                 * fps * fps)


# a truly planted foot: the truth's Foot joint slower than this (a shuffling boxer's feet,
# 0.1-0.2 m/s on the floor, are not planted, and the truth itself drifts there)
PLANTED_MPS = 0.05


def foot_slide_mm(pred, truth, js, fps, up=np.array([0.0, 1.0, 0.0])):
    """See the module docstring; NaN where the truth has no contact."""
    out = []
    for side in ("l", "r"):
        f = js.named("foot_" + side)
        h = truth[:, f] @ up
        if not np.isfinite(h).any():
            continue
        v = np.full(len(h), np.inf)
        v[1:-1] = np.linalg.norm(truth[2:, f] - truth[:-2, f], axis=-1) * fps / 2
        c = (h < np.nanmin(h) + 0.03) & (v < PLANTED_MPS) & np.isfinite(pred[:, f]).all(-1)
        m = np.concatenate([[False], c, [False]]).astype(np.int8)
        d = np.diff(m)
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
            if b - a < 5:
                continue
            p = pred[a:b, f] - pred[a, f]
            p = p - (p @ up)[:, None] * up
            out.append(np.linalg.norm(p, axis=-1).max() * 1000)
    return float(np.mean(out)) if out else float("nan")


def write_results(name, data) -> None:
    """bench/results/NAME as JSON (numpy numbers as floats)."""
    outd = ROOT / "bench" / "results"
    outd.mkdir(exist_ok=True)
    (outd / name).write_text(json.dumps(data, indent=1, default=float))


def simulated_pairs(take_list, tmp):
    """Each (name, simulate kwargs) of take_list simulated under tmp/name and fused with
    paper and robust; yields (name, folder, paper, robust, the best sensor (graded with the
    true rig), its MPJPE, the two fuses' seconds) and removes the folder once the
    caller is done with it. A take whose BVH motion is absent is logged and skipped."""
    for name, kw in take_list:
        if "motion" in kw and not pathlib.Path(kw["motion"]).is_file():
            log(f"{name}: skipped ({kw['motion']} absent)")
            continue
        d = tmp / name
        _sim(d, kw)
        t = time.perf_counter()
        paper = fuse(load_take(d), FusionParams(method="paper"))
        rob = fuse(load_take(d), FusionParams(method="robust"))
        sec = time.perf_counter() - t
        rep = evaluate_take(rob, d)
        best = rep["best_sensor"]
        yield name, d, paper, rob, best, rep["sensors"][best]["mpjpe_mm"], sec
        shutil.rmtree(d, ignore_errors=True)


def figures(result, take_dir, seconds):
    rep = evaluate_take(result, take_dir, sensors=False)
    f = rep["fused"]
    gt = load_ground_truth(take_dir)
    truth = gt.at(result.timestamps_us)
    pos = np.asarray(result.positions)
    # the rigid alignment evaluate used, so slide is measured in the truth's frame
    al = f.get("alignment")
    if al:
        from fusion.evaluate import kabsch
        v = np.isfinite(pos).all(-1) & np.isfinite(truth).all(-1)
        R, t, s = kabsch(pos.reshape(-1, 3), truth.reshape(-1, 3), v.reshape(-1).astype(float))
        pos = pos @ R.T + t
    js = result.joint_set
    bs = length_std_mm(result.positions, js.parents)
    return dict(mpjpe=f["mpjpe_mm"], p95=f["p95_mm"], swaps=f["lr_swap_fraction"],
                jitter=excess_jitter(pos, truth, result.fps), bone=float(np.nanmax(bs)),
                slide=foot_slide_mm(pos, truth, js, result.fps), coverage=f["coverage"],
                seconds=seconds)


def run_sim(split, tmp):
    rows = []
    for name, sp, kw in takes(split):
        d = tmp / name
        _sim(d, kw)
        take = load_take(d)
        t = time.perf_counter()
        paper = fuse(take, FusionParams(method="paper"))
        tp = time.perf_counter() - t
        t = time.perf_counter()
        rob = fuse(load_take(d), FusionParams(method="robust"))
        tr = time.perf_counter() - t
        raw = refuse(rob, FusionParams(method="robust", filter="none", bone_lengths=False,
                                       foot_lock=False))
        rep = evaluate_take(rob, d)
        best = rep["best_sensor"]
        b = rep["sensors"][best]
        r = dict(take=name, split=sp, best_sensor=best,
                 single=dict(mpjpe=b["mpjpe_mm"], p95=b["p95_mm"], swaps=b["lr_swap_fraction"],
                             coverage=b["coverage"]),
                 paper=figures(paper, d, tp), robust=figures(rob, d, tr),
                 robust_unfiltered=figures(raw, d, float("nan")))
        rows.append(r)
        log(_line(r))
        shutil.rmtree(d, ignore_errors=True)
    return rows


def _fmt(v, p=1):
    return "-" if v is None or not np.isfinite(v) else f"{v:.{p}f}"


HEAD = (f"{'take':<26}{'split':<8}{'method':<10}{'MPJPE':>7}{'x best':>7}{'p95':>7}"
        f"{'swaps':>7}{'jitter':>8}{'jit/pap':>8}{'bone':>6}{'slide':>7}{'cover':>7}{'s':>6}")


def _line(r):
    out = []
    b = r["single"]["mpjpe"]
    pj = r["paper"]["jitter"]
    for m in ("single", "paper", "robust", "robust_unfiltered"):
        x = r[m]
        lab = {"single": f"best:{r['best_sensor']}"[:10], "robust_unfiltered": "rob-nofilt"}.get(m, m)
        ratio = x["mpjpe"] / b if b else float("nan")
        jr = x.get("jitter", float("nan")) / pj if pj and m in ("robust", "robust_unfiltered") \
            else float("nan")
        out.append(f"{r['take']:<26}{r['split']:<8}{lab:<10}{_fmt(x['mpjpe']):>7}"
                   f"{_fmt(ratio, 2):>7}{_fmt(x['p95'], 0):>7}{_fmt(100 * x['swaps']):>7}"
                   f"{_fmt(x.get('jitter')):>8}{_fmt(jr, 2):>8}{_fmt(x.get('bone')):>6}"
                   f"{_fmt(x.get('slide')):>7}{_fmt(100 * x['coverage']):>7}"
                   f"{_fmt(x.get('seconds', float('nan')), 2):>6}")
    return "\n".join(out)


def run_second_model(tmp):
    """The independent simulator's takes: robust and paper fused.csv and every single
    sensor (true rig) scored by ../shared/tools/score_fused.py."""
    base = DATA / "second_model"
    tool = TOOLS / "score_fused.py"
    if not base.is_dir() or not tool.is_file():
        log(f"second_model skipped: {base} or {tool} absent")
        return []
    rows = []
    for td in sorted(p for p in base.iterdir() if p.is_dir() and not p.name.endswith(".gt")):
        gt = base / f"{td.name}.gt"
        rig = json.loads((gt / "rig.json").read_text())["cameras"]
        score = lambda csv: json.loads(subprocess.run(           # noqa: E731
            [sys.executable, str(tool), str(csv), str(gt)], capture_output=True, text=True,
            check=True).stdout)
        r = dict(take=td.name)
        for m in ("paper", "robust"):
            t = time.perf_counter()
            res = fuse(load_take(td), FusionParams(method=m))
            sec = time.perf_counter() - t
            p = tmp / f"{td.name}_{m}.csv"
            write_fused_csv(p, res.joint_set, res.timestamps_us, res.positions,
                            res.source_names())
            r[m] = dict(score(p), seconds=sec)
        take = load_take(td)
        singles = {}
        for c, cam in enumerate(take.cameras):
            cam.skeleton.pick_actor()
            pos, _, _ = take.aligned(c)
            T = np.asarray(rig[cam.name]["camera_to_world"])
            w = pos @ T[:3, :3].T + T[:3, 3]
            p = tmp / f"{td.name}_{cam.name}.csv"
            src = np.full(w.shape[:2], cam.name, dtype=object)
            write_fused_csv(p, take.joint_set, take.timeline.timestamps_us, w, src)
            singles[cam.name] = score(p)
        best = min(singles, key=lambda k: singles[k]["mpjpe_mm"])
        r["best_sensor"], r["single"] = best, singles[best]
        rows.append(r)
        b = singles[best]["mpjpe_mm"]
        for m in ("single", "paper", "robust"):
            x = r[m]
            log(f"{td.name:<26}{'held':<8}{(m if m != 'single' else 'best:' + best)[:10]:<10}"
                f"{_fmt(x['mpjpe_mm']):>7}{_fmt(x['mpjpe_mm'] / b, 2):>7}"
                f"{_fmt(x['p95_mm'], 0):>7}{_fmt(100 * x['lr_swap_frames']):>7}"
                f"{_fmt(x['jitter']):>8}{'':>8}{'':>6}{'':>7}{_fmt(100 * x['coverage']):>7}"
                f"{_fmt(x.get('seconds', float('nan')), 2):>6}")
    return rows


def decode_floor(take, workers=1):
    """Seconds to only decode the depth and colour frames the fuse reads. ``workers`` > 1:
    the cameras decoded on that many threads at once (the fuse's own decode runs on a pool
    of threads, so the fair floor does too; OpenCV's decoders release the GIL)."""
    tl = take.timeline

    def one(c):
        cam = take.cameras[c]
        for t in range(tl.n_frames):
            r = tl.rows[c, t]
            if r < 0:
                continue
            f = int(cam.skeleton.frames[r])
            if cam.depth_reader is not None:
                cam.read_depth(f)
            if cam.color_reader is not None:
                cam.read_gray(f)
    t0 = time.perf_counter()
    if workers <= 1:
        for c in range(len(take.cameras)):
            one(c)
    else:
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(workers) as ex:
            list(ex.map(one, range(len(take.cameras))))
    return time.perf_counter() - t0


def run_speed(tmp, quick):
    out = {}
    d = tmp / "speed"
    n = 60 if quick else 150
    simulate(str(d), "walk360", sensors=4, seed=5, frames=n, force=True)
    serial = decode_floor(load_take(d))
    # the floor on as many threads as the fuse's decode pool (evidence.collect: the CPU
    # count, at most the cameras)
    workers = max(1, min(4, os.cpu_count() or 1))
    c = time.process_time()
    floor = min(decode_floor(load_take(d), workers), serial)
    # CPU seconds beside the wall ones: on a shared machine the wall ratio moves with the
    # load, the CPU ratio much less (it is what the ratio tends to when no core is free)
    out["decode_only_cpu_s"] = floor_cpu = time.process_time() - c
    out["decode_only_serial_s"] = serial
    out["decode_only_s"] = floor
    out["decode_workers"] = workers
    for m in ("robust", "paper"):
        t, c = time.perf_counter(), time.process_time()
        fuse(load_take(d), FusionParams(method=m))
        out[f"fuse_{m}_s"] = time.perf_counter() - t
        out[f"fuse_{m}_cpu_s"] = time.process_time() - c
        out[f"fuse_{m}_x_decode"] = out[f"fuse_{m}_s"] / floor
    log(f"speed ({n} frames, 4 sensors, depth + colour): decode only {floor:.2f} s on "
        f"{workers} threads ({serial:.2f} s on one; {floor_cpu:.2f} s CPU); "
        f"robust {out['fuse_robust_s']:.2f} s ({out['fuse_robust_x_decode']:.2f}x; "
        f"{out['fuse_robust_cpu_s']:.2f} s CPU), "
        f"paper {out['fuse_paper_s']:.2f} s ({out['fuse_paper_x_decode']:.2f}x) "
        f"(load average {os.getloadavg()[0]:.1f})")
    shutil.rmtree(d, ignore_errors=True)
    # re-fuse from the cache of a 10-minute take
    d = tmp / "long"
    frames = 3000 if quick else 18000
    subprocess.run([sys.executable, "-m", "fusion", "simulate", "--builtin", "walk360", "-o",
                    str(d), "--sensors", "4", "--seed", "6", "--frames", str(frames),
                    "--no-depth", "--no-color", "--quiet", "--force"], check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    res = fuse(load_take(d), FusionParams(method="robust"))
    # the take's clocks are all true (offset 0); its walk repeats every 2.2 s, so the clock
    # stage should keep every recorded clock (and may say the offsets are ambiguous)
    moved = [n for n, c in ((res.sync or {}).get("clocks") or {}).items()
             if c.get("source", "recorded") != "recorded"]
    out["long_take_clocks_moved"] = moved
    log(f"long take's clocks: {'all kept as recorded' if not moved else 'MOVED: ' + ', '.join(moved)}")
    for label, p in (("sigma/rho", FusionParams(method="robust", sigma=1.3, rho=2.2)),
                     ("leg cutoff", FusionParams(method="robust", filter_legs_hz=5.0))):
        t, c = time.perf_counter(), time.process_time()
        refuse(res, p)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        out[f"refuse_long_{label}_s"], out[f"refuse_long_{label}_cpu_s"] = wall, cpu
        log(f"re-fuse from the cache ({label} changed), {frames} frames x 4 sensors (robust): "
            f"{wall:.2f} s wall, {cpu:.2f} s CPU (load average {os.getloadavg()[0]:.1f})")
    out["refuse_long_frames"] = frames
    shutil.rmtree(d, ignore_errors=True)
    return out


def summary(rows, sm):
    out = {}
    for sp in ("tuning", "heldout"):
        rs = [r for r in rows if r["split"] == sp]
        if not rs:
            continue
        ratio = [r["robust"]["mpjpe"] / r["single"]["mpjpe"] for r in rs]
        jr = [r["robust"]["jitter"] / r["paper"]["jitter"] for r in rs]
        out[sp] = dict(
            takes=len(rs), robust_vs_best_mean=float(np.mean(ratio)),
            robust_vs_best_max=float(np.max(ratio)),
            robust_beats_paper=int(sum(r["robust"]["mpjpe"] < r["paper"]["mpjpe"] for r in rs)),
            swapped_frames_max=float(max(r["robust"]["swaps"] for r in rs)),
            coverage_min=float(min(r["robust"]["coverage"] for r in rs)),
            jitter_vs_paper_max=float(np.max(jr)),
            filter_mpjpe_gain_mm=float(np.mean([r["robust_unfiltered"]["mpjpe"]
                                                 - r["robust"]["mpjpe"] for r in rs])),
            bone_std_max_mm=float(max(r["robust"]["bone"] for r in rs)),
            foot_slide_mean_mm=float(np.nanmean([r["robust"]["slide"] for r in rs])))
    if sm:
        out["second_model"] = dict(
            robust_vs_best=[r["robust"]["mpjpe_mm"] / r["single"]["mpjpe_mm"] for r in sm],
            paper_vs_best=[r["paper"]["mpjpe_mm"] / r["single"]["mpjpe_mm"] for r in sm],
            swaps=[r["robust"]["lr_swap_frames"] for r in sm],
            coverage=[r["robust"]["coverage"] for r in sm])
    return out


def markdown(res) -> str:
    """The table of a results file as markdown (docs/accuracy.md)."""
    f = lambda v, p=1: _fmt(v, p)                                  # noqa: E731
    out = ["| take | split | best single (oracle) | paper | robust | robust / best | p95 | "
           "swaps % | jitter (paper) | bone std max | slide | coverage % | robust unfiltered |",
           "|" + "---|" * 13]
    for r in res["rows"]:
        b, p, x, u = r["single"], r["paper"], r["robust"], r["robust_unfiltered"]
        out.append(f"| {r['take']} | {r['split']} | {f(b['mpjpe'])} ({r['best_sensor']}) | "
                   f"{f(p['mpjpe'])} | **{f(x['mpjpe'])}** | {f(x['mpjpe'] / b['mpjpe'], 2)} | "
                   f"{f(x['p95'], 0)} | {f(100 * x['swaps'])} | {f(x['jitter'])} "
                   f"({f(p['jitter'])}) | {f(x['bone'])} | {f(x['slide'])} | "
                   f"{f(100 * x['coverage'])} | {f(u['mpjpe'])} |")
    for r in res.get("second_model", []):
        b, p, x = r["single"], r["paper"], r["robust"]
        out.append(f"| second_model/{r['take']} | held-out | {f(b['mpjpe_mm'])} "
                   f"({r['best_sensor']}) | {f(p['mpjpe_mm'])} | **{f(x['mpjpe_mm'])}** | "
                   f"{f(x['mpjpe_mm'] / b['mpjpe_mm'], 2)} | {f(x['p95_mm'], 0)} | "
                   f"{f(100 * x['lr_swap_frames'])} | {f(x['jitter'])} ({f(p['jitter'])}) | - | "
                   f"- | {f(100 * x['coverage'])} | - |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--only-speed", action="store_true")
    ap.add_argument("--markdown", metavar="RESULTS_JSON",
                    help="print the table of a results file as markdown and exit")
    ap.add_argument("--split", default="all", choices=("tuning", "heldout", "all"))
    ap.add_argument("--quick", action="store_true", help="fewer takes, a shorter long take")
    ap.add_argument("--no-speed", action="store_true")
    args = ap.parse_args(argv)
    if args.markdown:
        print(markdown(json.loads(pathlib.Path(args.markdown).read_text())))
        return 0
    warnings.simplefilter("ignore", RuntimeWarning)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_robust_"))
    try:
        log(HEAD)
        rows = [] if args.only_speed else run_sim(args.split, tmp)
        sm = run_second_model(tmp) if args.split != "tuning" and not args.only_speed else []
        speed = {} if args.no_speed else run_speed(tmp, args.quick)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    s = summary(rows, sm)
    log(json.dumps(s, indent=1))
    res = dict(rows=rows, second_model=sm, speed=speed, summary=s)
    write_results("robust_speed.json" if args.only_speed else "robust.json", res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
