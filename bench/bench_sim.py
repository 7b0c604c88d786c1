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


def face_rates(take_dir, step=3):
    """Frontal Haar hit rate on whole colour frames by the actor's facing angle to the
    sensor (15-degree bins): any detection, and a detection on the head (centre within
    40 px of the projected true Head joint)."""
    import cv2
    import numpy as np
    from fusion.evaluate import load_ground_truth
    from fusion.readers import load_take
    take, gt = load_take(take_dir), load_ground_truth(take_dir)
    casc = cv2.CascadeClassifier(cv2.data.haarcascades +
                                 "haarcascade_frontalface_default.xml")
    head = gt.joint_set.index["Head"]
    bins = {}
    for cam in take.cameras:
        rec = gt.frames(cam.name)
        T = np.linalg.inv(gt.camera_to_world(cam.name))
        truth = gt.at(rec["timestamp_us"])[:, head] @ T[:3, :3].T + T[:3, 3]
        uv = cam.color_K.project(cam.depth_to_color_points(truth))
        for k in range(0, len(rec["frame"]), step):
            img = cv2.cvtColor(cam.read_color(int(rec["frame"][k])), cv2.COLOR_BGR2GRAY)
            det = casc.detectMultiScale(img, 1.1, 3)
            on_head = any(np.hypot(x + w / 2 - uv[k, 0], y + h / 2 - uv[k, 1]) < 40
                          for x, y, w, h in det)
            b = min(int(rec["facing_deg"][k] // 15) * 15, 165)
            bins.setdefault(b, []).append((len(det) > 0, on_head))
    return {f"{b}-{b + 15}": dict(frames=len(v), any=round(float(np.mean([a for a, _ in v])), 2),
                                  head=round(float(np.mean([h for _, h in v])), 2))
            for b, v in sorted(bins.items())}


def main():
    tmp = tempfile.mkdtemp(prefix="bench_sim_")
    try:
        out = os.path.join(tmp, "take")
        t = time.perf_counter()
        info = simulate(out, "walk360", sensors=SENSORS, frames=FRAMES, seed=0)
        wall = time.perf_counter() - t
        n = sum(len(c["frames"]) for c in info.cameras)
        size = sum(f.stat().st_size for f in pathlib.Path(out).rglob("*") if f.is_file())
        faces = face_rates(out)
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
        face_hit_rate_by_facing_deg=faces,
    )
    print(f"simulate walk360, {SENSORS} sensors x {FRAMES} frames, depth + colour 640x480:")
    print(f"  {wall:.1f} s wall, {res['s_per_sensor_frame']*1000:.1f} ms per sensor frame, "
          f"{res['s_per_take_frame']:.3f} s per take frame")
    print(f"  per sensor frame: depth {res['depth_s_per_frame']*1000:.1f} ms, colour "
          f"{res['color_s_per_frame']*1000:.1f} ms, skeleton "
          f"{res['skeleton_s_per_frame']*1000:.2f} ms, writing {res['write_s_per_frame']*1000:.1f} ms")
    print(f"  skeleton-only take: {skel_only:.2f} s; take on disk {res['take_mb']} MB; "
          f"load average {res['load_avg_1min']} on {res['cpus']} CPUs")
    print("  frontal Haar on whole frames by facing angle (deg): share of frames with a "
          "detection anywhere / on the head")
    for b, v in faces.items():
        print(f"    {b:>8}: {v['any'] * 100:5.0f} % / {v['head'] * 100:5.0f} %  "
              f"({v['frames']} frames)")
    (ROOT / "bench" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "bench" / "results" / "sim.json").write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
