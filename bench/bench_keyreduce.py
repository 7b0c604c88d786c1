"""Lean-keys benchmark (no bpy): fusion.keyreduce.reduce_keys on a 5-minute take (9,000
frames at 30 fps, 25 Kinect v2 joints), noise-free and with 2 mm of tracking noise, at the
default 1 mm: seconds, keys kept, the measured bound. Writes bench/results/keyreduce.json.

    .venv/4.5/bin/python bench/bench_keyreduce.py [--frames N]
"""
import argparse
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fusion import armature as A, keyreduce as K  # noqa: E402
from fusion.joints import KINECT_V2  # noqa: E402
from fusion.sim.motion import walk360  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=9000)
    a = p.parse_args(argv)
    P = walk360(a.frames, fps=30.0, laps=a.frames / 300.0).joints(KINECT_V2)
    res = {"frames": a.frames, "joints": len(KINECT_V2), "tolerance_mm": 1.0}
    for label, noise in (("noise_free", 0.0), ("noise_2mm", 0.002)):
        Q = P + np.random.default_rng(0).normal(scale=noise, size=P.shape) if noise else P
        b = A.bake(Q, KINECT_V2)
        t = time.perf_counter()
        plan = K.reduce_keys(b, 0.001)
        dt = time.perf_counter() - t
        res[label] = {"seconds": round(dt, 2), "kept": round(plan.n_keys / plan.n_keys_full(b), 4),
                      "max_error_mm": round(plan.max_error * 1000, 4), "rounds": plan.rounds}
        print(f"{label}: {a.frames} frames reduced in {dt:.2f} s, {plan.n_keys} of "
              f"{plan.n_keys_full(b)} keys ({plan.n_keys / plan.n_keys_full(b):.1%}), "
              f"max {plan.max_error * 1000:.3f} mm, {plan.rounds} repair rounds")
    (ROOT / "bench" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "bench" / "results" / "keyreduce.json").write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
