"""Benchmark: opening a 10-minute take (the target: "a 10-minute take opens in about the time it
takes to read its skeleton files"). 4 cameras x 18,000 frames x 20 joints = 1.44 M CSV rows.

Figures: write time, load time (skeletons parsed + timeline built), the time to merely read
the same CSV bytes from disk (the floor), their ratio, and the loader's peak RSS (measured in
a child process so the writer's memory does not count). Writes bench/results/readers.json.
"""
import json
import pathlib
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fusion.writer import TakeWriter  # noqa: E402

FRAMES, CAMS, FPS = 18_000, 4, 30.0

CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, sys.argv[2])
from fusion.readers import load_take
t = time.perf_counter()
take = load_take(sys.argv[1])
tl = take.timeline
dt = time.perf_counter() - t
rows = sum(len(c.skeleton) for c in take.cameras)
print(json.dumps(dict(load_s=dt, timeline_frames=tl.n_frames, camera_frames=rows,
                      peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)))
"""


def main():
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as d:
        take = pathlib.Path(d) / "take"
        t = time.perf_counter()
        with TakeWriter(take, "kinect_v1", FPS) as w:
            for c in range(CAMS):
                w.add_camera(f"cam{c}", depth=False, color=False)
            pos = rng.normal(0, 0.3, (FRAMES, 20, 3)) + (0, 0, 2.5)
            st = rng.integers(0, 3, (FRAMES, 20))
            for f in range(FRAMES):
                for c in range(CAMS):
                    w.write_skeleton(f"cam{c}", f, 1_000_000 + round(f * 1e6 / FPS) + c * 3000,
                                     1, pos[f], st[f])
        write_s = time.perf_counter() - t
        csvs = sorted(take.glob("*/skeleton.csv"))
        size_mb = sum(p.stat().st_size for p in csvs) / 1e6
        t = time.perf_counter()
        for p in csvs:
            with open(p, "rb") as f:
                while f.read(1 << 24):
                    pass
        read_s = time.perf_counter() - t
        out = subprocess.run([sys.executable, "-c", CHILD, str(take), str(ROOT)],
                             capture_output=True, text=True, check=True)
        child = json.loads(out.stdout)
    res = dict(frames=FRAMES, cameras=CAMS, csv_rows=FRAMES * CAMS * 20, csv_mb=round(size_mb, 1),
               write_s=round(write_s, 2), raw_read_s=round(read_s, 3),
               load_s=round(child["load_s"], 2), peak_rss_mb=round(child["peak_rss_mb"]),
               timeline_frames=child["timeline_frames"])
    print(f"10-minute take: {res['csv_rows']:,} rows, {res['csv_mb']} MB of CSV")
    print(f"  write {res['write_s']} s, load+timeline {res['load_s']} s "
          f"(raw byte read {res['raw_read_s']} s), peak RSS {res['peak_rss_mb']} MB")
    (ROOT / "bench" / "results").mkdir(exist_ok=True)
    (ROOT / "bench" / "results" / "readers.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
