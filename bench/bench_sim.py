"""Simulator benchmark: 4 Kinect v1 sensors x 300 frames with 640x480 depth and colour.

Prints seconds per frame (per sensor frame, and per take frame = all 4 sensors), split into
skeleton, depth, colour and file writing, and writes bench/results/sim.json. A measurement,
not a test: a busy machine gives slow numbers, never a failure.
"""
import json
import os
import pathlib
import shutil
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fusion.sim import simulate  # noqa: E402

SENSORS, FRAMES = 4, 300


def main():
    tmp = tempfile.mkdtemp(prefix="bench_sim_")
    try:
        out = os.path.join(tmp, "take")
        t = time.perf_counter()
        info = simulate(out, "walk360", sensors=SENSORS, frames=FRAMES, seed=0)
        wall = time.perf_counter() - t
        n = sum(len(c["frames"]) for c in info.cameras)
        size = sum(f.stat().st_size for f in pathlib.Path(out).rglob("*") if f.is_file())
        t = time.perf_counter()
        simulate(os.path.join(tmp, "skel"), "walk360", sensors=SENSORS, frames=FRAMES,
                 seed=0, depth=False, color=False)
        skel_only = time.perf_counter() - t
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    s = info.seconds
    res = dict(
        sensors=SENSORS, frames=FRAMES, sensor_frames=n, image="640x480 depth + colour",
        wall_s=round(wall, 2),
        s_per_sensor_frame=round(wall / n, 4),
        s_per_take_frame=round(wall / FRAMES, 4),
        depth_s_per_frame=round(s["depth"] / n, 4),
        color_s_per_frame=round(s["color"] / n, 4),
        skeleton_s_per_frame=round(s["skeleton"] / n, 5),
        write_s_per_frame=round(s["write"] / n, 4),
        skeleton_only_take_s=round(skel_only, 2),
        take_mb=round(size / 1e6, 1),
        cpus=os.cpu_count(), load_avg_1min=round(os.getloadavg()[0], 2),
    )
    print(f"simulate walk360, {SENSORS} sensors x {FRAMES} frames, depth + colour 640x480:")
    print(f"  {wall:.1f} s wall, {res['s_per_sensor_frame']*1000:.1f} ms per sensor frame, "
          f"{res['s_per_take_frame']:.3f} s per take frame")
    print(f"  per sensor frame: depth {res['depth_s_per_frame']*1000:.1f} ms, colour "
          f"{res['color_s_per_frame']*1000:.1f} ms, skeleton "
          f"{res['skeleton_s_per_frame']*1000:.2f} ms, writing {res['write_s_per_frame']*1000:.1f} ms")
    print(f"  skeleton-only take: {skel_only:.2f} s; take on disk {res['take_mb']} MB; "
          f"load average {res['load_avg_1min']} on {res['cpus']} CPUs")
    (ROOT / "bench" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "bench" / "results" / "sim.json").write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
