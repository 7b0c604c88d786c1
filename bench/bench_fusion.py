"""Fusion engine benchmark: speed against the decode floor, face search in the head
region against the whole frame, peak memory against take length, and the MPJPE table.

    python bench/bench_fusion.py [--frames 200] [--long 3000] [--quick]

Prints its figures and writes bench/results/fusion.json. Simulated takes go to a temporary
folder that is removed afterwards. Numbers depend on the machine and its load (the project's
CI box has 2 shared cores): they are measurements, not pass/fail criteria.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import pathlib
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fusion.sim import simulate                      # noqa: E402
from fusion.readers import load_take                # noqa: E402
from fusion.params import FusionParams              # noqa: E402
from fusion.engine import fuse, refuse              # noqa: E402
from fusion.engine import faces as F                # noqa: E402


def log(*a):
    print(*a, flush=True)


def decode_floor(take, gray=False) -> float:
    """Seconds to only decode the depth and colour files the fusion reads (each camera frame
    on the timeline once), in the same order, on one thread. ``gray``: the colour files
    decoded straight to grey, as the fusion does (the face search needs only luminance)."""
    tl = take.timeline
    t0 = time.perf_counter()
    for t in range(tl.n_frames):
        for c, cam in enumerate(take.cameras):
            r = tl.rows[c, t]
            if r < 0:
                continue
            f = int(cam.skeleton.frames[r])
            if cam.depth_reader is not None:
                cam.read_depth(f)
            if cam.color_reader is not None:
                cam.read_gray(f) if gray else cam.read_color(f)
    return time.perf_counter() - t0


def speed(take_dir) -> dict:
    take = load_take(take_dir)
    floor = min(decode_floor(take) for _ in range(2))     # warm file cache, best of two
    floor_gray = min(decode_floor(take, gray=True) for _ in range(2))
    runs = []
    for _ in range(2):                                    # best of two, like the floor
        t0 = time.perf_counter()
        # this benchmark measures the paper method (bench_robust.py measures the default)
        res = fuse(take, FusionParams(method="paper"))
        runs.append(time.perf_counter() - t0)
    t_fuse = min(runs)
    t0 = time.perf_counter()
    refuse(res, res.params.with_(sigma=1.5))
    t_refuse = time.perf_counter() - t0
    T = res.n_frames
    out = dict(frames=T, sensors=len(take.cameras), fuse_s=t_fuse, fused_fps=T / t_fuse,
               decode_floor_s=floor, ratio_to_floor=t_fuse / floor, refuse_s=t_refuse,
               fuse_runs_s=runs, decode_floor_gray_s=floor_gray,
               ratio_to_gray_floor=t_fuse / floor_gray,
               stage_s={k: round(v, 3) for k, v in res.evidence.timing_s.items()},
               evidence_mb=res.evidence.nbytes / 2 ** 20)
    log(f"speed: {T} frames x {len(take.cameras)} sensors: fuse {t_fuse:.1f} s "
        f"({T / t_fuse:.1f} fused frames/s); decode only {floor:.1f} s; ratio {t_fuse / floor:.2f}"
        f" (target <= 1.5); against decoding the colour to grey as the fusion does "
        f"{floor_gray:.1f} s, ratio {t_fuse / floor_gray:.2f}; refuse {1000 * t_refuse:.0f} ms; "
        f"stages {out['stage_s']}")
    return out, res


def face_search(take_dir, n_per_camera: int = 25) -> dict:
    """Head-region search vs whole-frame detection on the same colour frames: time per frame,
    hit rate on frames where the actor faces the sensor (< 30 degrees, ground truth) and the
    rate of 'faces' on frames where the actor faces away (> 120 degrees)."""
    take = load_take(take_dir)
    det = F.FaceDetector()
    head = take.joint_set.named("head")
    samples = []
    for c, cam in enumerate(take.cameras):
        pos, _, fr = take.aligned(c)
        with open(os.path.join(take_dir, "ground_truth", f"{cam.name}_frames.csv")) as f:
            ang = {int(r["frame"]): float(r["facing_deg"]) for r in csv.DictReader(f)}
        ts = [t for t in range(len(fr)) if fr[t] >= 0 and np.isfinite(pos[t, head]).all()]
        front = [t for t in ts if ang.get(int(fr[t]), 999) < 30]
        back = [t for t in ts if ang.get(int(fr[t]), 0) > 120]
        for group, lst in (("front", front), ("back", back)):
            for t in lst[:: max(1, len(lst) // n_per_camera)][:n_per_camera]:
                samples.append((group, cam.read_color(int(fr[t])),
                                *F.head_in_color(cam, pos[t, head])))
    p = FusionParams()
    res = {}
    for mode in ("region", "whole"):
        hits = {"front": [], "back": []}
        t0 = time.perf_counter()
        for group, img, uv, hp in samples:
            if mode == "region":
                cand = det.detect(img, uv, hp, p.face_region_scale, p.face_min_neighbors)
                ok = F.accept_candidates(cand[None, None], p.face_max_dist, 1e9, 1e9)[0, 0]
            else:
                ok = len(det.detect_full(img, p.face_min_neighbors)) > 0
            hits[group].append(bool(ok))
        dt = (time.perf_counter() - t0) / max(len(samples), 1)
        res[mode] = dict(ms_per_frame=1000 * dt,
                         hit_rate_front=float(np.mean(hits["front"])) if hits["front"] else None,
                         detections_back=float(np.mean(hits["back"])) if hits["back"] else None,
                         n_front=len(hits["front"]), n_back=len(hits["back"]))
    res["time_ratio_whole_over_region"] = res["whole"]["ms_per_frame"] / res["region"]["ms_per_frame"]
    log(f"faces: region {res['region']['ms_per_frame']:.1f} ms/frame, hit {res['region']['hit_rate_front']:.2f} "
        f"front, {res['region']['detections_back']:.2f} on back views; whole frame "
        f"{res['whole']['ms_per_frame']:.1f} ms/frame, hit {res['whole']['hit_rate_front']:.2f}, "
        f"{res['whole']['detections_back']:.2f} on back views (any face anywhere); "
        f"{res['time_ratio_whole_over_region']:.1f}x faster in the region")
    return res


def lengthen(src_dir, dst_dir, frames: int):
    """A long take from a short one without simulating it: the skeleton CSVs repeated with
    frame numbers and timestamps continued; the short take's images copied once and every
    later frame a relative symlink to the image of the same phase. The fusion decodes every
    frame as usual."""
    src_dir, dst_dir = pathlib.Path(src_dir), pathlib.Path(dst_dir)
    manifest = json.loads((src_dir / "take.json").read_text())
    for cam in manifest["cameras"]:
        name = cam["name"]
        rows = list(csv.reader(open(src_dir / cam["skeleton"], newline="")))
        head, body = rows[0], rows[1:]
        nsrc = max(int(r[0]) for r in body) + 1
        ts = sorted({int(r[1]) for r in body})
        period = int(np.median(np.diff(ts)))
        span = ts[-1] - ts[0] + period
        (dst_dir / name).mkdir(parents=True, exist_ok=True)
        with open(dst_dir / cam["skeleton"], "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(head)
            reps = -(-frames // nsrc)
            for k in range(reps):
                for r in body:
                    fr = int(r[0]) + k * nsrc
                    if fr >= frames:
                        continue
                    w.writerow([fr, int(r[1]) + k * span] + r[2:])
        for key in ("depth", "color"):
            if key not in cam:
                continue
            pat = cam[key]
            (dst_dir / os.path.dirname(pat)).mkdir(parents=True, exist_ok=True)
            for fr in range(frames):
                s = src_dir / pat.format(frame=fr % nsrc)
                if not s.exists():
                    continue
                dst = dst_dir / pat.format(frame=fr)
                if fr < nsrc:
                    shutil.copyfile(s, dst)
                else:   # a relative link inside the take (links out of a take are refused)
                    os.symlink(os.path.basename(pat.format(frame=fr % nsrc)), dst)
    (dst_dir / "take.json").write_text(json.dumps(manifest))


_CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, sys.argv[2])
from fusion.readers import load_take
from fusion.engine import fuse
from fusion.params import FusionParams
take = load_take(sys.argv[1])
t0 = time.perf_counter()
res = fuse(take, FusionParams(method="paper"))
dt = time.perf_counter() - t0
# VmHWM (peak RSS of this process image): ru_maxrss would carry the parent's peak over exec
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM")]
peak = int(hwm[0].split()[1]) / 1024 if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(dict(frames=res.n_frames, seconds=dt, peak_rss_mb=peak,
                      evidence_mb=res.evidence.nbytes / 2 ** 20)))
"""


def memory(tmp, short: int, long: int) -> dict:
    """Peak RSS of a fuse in a fresh process, for a short and a long take (images half size;
    the long one is the short one lengthened with symlinks, see ``lengthen``)."""
    base = tmp / "mem_base"
    simulate(str(base), "walk360", sensors=4, frames=short, seed=7, image_scale=0.5,
             color_scale=0.5)
    longd = tmp / "mem_long"
    lengthen(base, longd, long)
    out = {}
    for label, d in (("short", base), ("long", longd)):
        p = subprocess.run([sys.executable, "-c", _CHILD, str(d), str(ROOT)],
                           capture_output=True, text=True)
        if p.returncode:
            raise RuntimeError(p.stderr[-2000:])
        out[label] = json.loads(p.stdout.strip().splitlines()[-1])
        log(f"memory: {out[label]['frames']} frames: peak RSS {out[label]['peak_rss_mb']:.0f} MB "
            f"(evidence {out[label]['evidence_mb']:.1f} MB), {out[label]['seconds']:.0f} s")
    per_frame_kb = ((out["long"]["peak_rss_mb"] - out["short"]["peak_rss_mb"]) * 1024
                    / max(out["long"]["frames"] - out["short"]["frames"], 1))
    out["growth_kb_per_frame"] = per_frame_kb
    out["extrapolated_10min_mb"] = out["short"]["peak_rss_mb"] + per_frame_kb * 18000 / 1024
    out["images"] = "320x240 depth and colour; the long take repeats the short one (symlinked images)"
    log(f"memory: growth {per_frame_kb:.1f} KB per frame -> a 10-minute (18,000-frame) take "
        f"~{out['extrapolated_10min_mb']:.0f} MB")
    return out


def mpjpe_table(tmp, frames: int) -> dict:
    from fusion.evaluate import evaluate_take
    table = {}
    motions = [("walk360", "walk360"), ("boxing", "boxing")]
    real = ROOT.parent / "shared" / "data" / "bvh" / "assimp_Boxing_Toes.bvh"
    if real.is_file():      # real mocap boxing, a motion nobody on the project designed
        motions.append(("boxing_mocap", str(real)))
    else:
        log(f"MPJPE: {real} not found, the real-mocap boxing row is skipped")
    for label, motion in motions:
        d = tmp / f"acc_{label}"
        simulate(str(d), motion, sensors=4, frames=frames, seed=11)
        take = load_take(str(d))
        res = fuse(take, FusionParams(method="paper"))
        rep = evaluate_take(res, str(d))
        avg = refuse(res, FusionParams(method="average"))
        rep_avg = evaluate_take(avg, str(d), sensors=False)
        # the same method with the untracked gating (front from face-found sensors only,
        # stale between faces; no un-mirroring): what tracking the front adds
        s1 = refuse(res, res.params.with_(front_tracking=False, unmirror_last_resort=False))
        rep_s1 = evaluate_take(s1, str(d), sensors=False)
        best = rep["best_sensor"]
        row = dict(
            best_single_sensor=best,
            best_single_mm=rep["sensors"][best]["mpjpe_mm"],
            best_single_coverage=rep["sensors"][best]["coverage"],
            average_true_rig_mm=rep["average"]["mpjpe_mm"],
            average_mm=rep_avg["fused"]["mpjpe_mm"],
            paper_mm=rep["fused"]["mpjpe_mm"],
            paper_coverage=rep["fused"]["coverage"],
            paper_on_best_frames_mm=rep["fused_on_best_frames"]["mpjpe_mm"],
            paper_session1_gating_mm=rep_s1["fused"]["mpjpe_mm"],
            face_found_fraction=float((res.face_reason == F.FACE).any(axis=0).mean()),
            paper_p95_mm=rep["fused"]["p95_mm"],
            paper_lr_swap=rep["fused"]["lr_swap_fraction"],
            best_single_lr_swap=rep["sensors"][best]["lr_swap_fraction"],
            singles_mm={k: v["mpjpe_mm"] for k, v in rep["sensors"].items()},
            residuals_mm=res.residuals_mm, warnings=res.warnings)
        table[label] = row
        log(f"MPJPE {label} ({frames} frames, 4 sensors, 640x480): best single sensor {best} "
            f"{row['best_single_mm']:.1f} mm (coverage {row['best_single_coverage']:.2f}); "
            f"naive average {row['average_mm']:.1f} mm (true rig: {row['average_true_rig_mm']:.1f});"
            f" paper {row['paper_mm']:.1f} mm (coverage {row['paper_coverage']:.2f}, "
            f"L/R swaps {row['paper_lr_swap']:.2f} vs {row['best_single_lr_swap']:.2f}); "
            f"paper on {best}'s own joint-frames {row['paper_on_best_frames_mm']:.1f} mm; "
            f"with untracked gating {row['paper_session1_gating_mm']:.1f} mm; faces found in "
            f"{100 * row['face_found_fraction']:.0f} % of frames")
    return table


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--short", type=int, default=300)
    ap.add_argument("--long", type=int, default=3000)
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    ap.add_argument("--only", choices=("speed", "faces", "mpjpe", "memory"), action="append",
                    help="run only these parts (results merged into fusion.json)")
    a = ap.parse_args(argv)
    parts = set(a.only or ("speed", "faces", "mpjpe", "memory"))
    if a.quick:
        a.frames, a.short, a.long = 40, 40, 120
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_fusion_"))
    res_dir = ROOT / "bench" / "results"
    res_dir.mkdir(parents=True, exist_ok=True)
    out = {}
    if a.only and (res_dir / "fusion.json").is_file():
        out = json.loads((res_dir / "fusion.json").read_text())
    out["machine"] = dict(cpus=os.cpu_count(), load=os.getloadavg())
    try:
        if parts & {"speed", "faces"}:
            d = tmp / "speed"
            t0 = time.perf_counter()
            simulate(str(d), "walk360", sensors=4, frames=a.frames, seed=5)
            log(f"simulated {a.frames} frames x 4 sensors at 640x480 in "
                f"{time.perf_counter() - t0:.0f} s")
            if "speed" in parts:
                out["speed"], _ = speed(str(d))
            if "faces" in parts:
                out["faces"] = face_search(str(d))
        if "mpjpe" in parts:
            out["mpjpe"] = mpjpe_table(tmp, a.frames)
        if "memory" in parts:
            out["memory"] = memory(tmp, a.short, a.long)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    (res_dir / "fusion.json").write_text(json.dumps(out, indent=1, default=float))
    log(f"wrote {res_dir / 'fusion.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
