"""Write a small sample take (format v1, skeletons only) with ``fusion.writer.TakeWriter``.

    python tools/make_sample.py OUT_FOLDER [--frames 60] [--cameras 3] [--no-extrinsics]

A procedural actor (kinect_v1 joints) walks on the spot, swinging arms and legs and drifting
sideways, seen by cameras on a circle of radius 2.5 m at 1 m height, all looking at the
actor. Each camera starts a few milliseconds after the previous one with a little timestamp
jitter, camera 1 drops two frames, and a hand goes untracked for a few frames, so the
importer's timeline handling has something to do. Deterministic (seeded). The simulator
(``fusion.sim``) is for real tests of the fusion; this is the importer's fixture.
"""
from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fusion.joints import get_joint_set  # noqa: E402
from fusion.writer import TakeWriter  # noqa: E402

# Rest pose, world metres, y up, actor facing -z (towards camera 0 at z = -2.5).
# Right-handed: facing -z with +y up, the actor's right is +x and its left -x (as in Kinect
# camera space, where +x is the sensor's left = the right of an actor facing the sensor).
REST = {
    "HipCenter": (0.0, 0.95, 0.0), "Spine": (0.0, 1.15, 0.0),
    "ShoulderCenter": (0.0, 1.42, 0.0), "Head": (0.0, 1.62, 0.0),
    "ShoulderLeft": (-0.19, 1.38, 0.0), "ElbowLeft": (-0.22, 1.10, 0.0),
    "WristLeft": (-0.23, 0.86, 0.0), "HandLeft": (-0.23, 0.78, 0.0),
    "ShoulderRight": (0.19, 1.38, 0.0), "ElbowRight": (0.22, 1.10, 0.0),
    "WristRight": (0.23, 0.86, 0.0), "HandRight": (0.23, 0.78, 0.0),
    "HipLeft": (-0.09, 0.90, 0.0), "KneeLeft": (-0.10, 0.50, 0.0),
    "AnkleLeft": (-0.10, 0.08, 0.0), "FootLeft": (-0.10, 0.03, -0.10),
    "HipRight": (0.09, 0.90, 0.0), "KneeRight": (0.10, 0.50, 0.0),
    "AnkleRight": (0.10, 0.08, 0.0), "FootRight": (0.10, 0.03, -0.10),
}


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 0, 0] = 1.0
    R[..., 1, 1], R[..., 1, 2] = c, -s
    R[..., 2, 1], R[..., 2, 2] = s, c
    return R


def world_motion(n: int, fps: float) -> np.ndarray:
    """(n, 20, 3) world positions of the procedural actor."""
    js = get_joint_set("kinect_v1")
    rest = np.array([REST[name] for name in js.names])
    t = np.arange(n) / fps
    phase = 2 * np.pi * 0.9 * t                              # ~0.9 strides per second
    P = np.repeat(rest[None], n, axis=0)
    # Swing each limb about its root joint around the x axis (forward/backward).
    limbs = [("ShoulderLeft", ("ElbowLeft", "WristLeft", "HandLeft"), -0.5),
             ("ShoulderRight", ("ElbowRight", "WristRight", "HandRight"), 0.5),
             ("HipLeft", ("KneeLeft", "AnkleLeft", "FootLeft"), 0.45),
             ("HipRight", ("KneeRight", "AnkleRight", "FootRight"), -0.45)]
    for root, chain, amp in limbs:
        R = _rot_x(amp * np.sin(phase))                      # (n, 3, 3)
        r = js.index[root]
        idx = [js.index[c] for c in chain]
        P[:, idx] = P[:, [r]] + np.einsum("nij,kj->nki", R, rest[idx] - rest[r])
    P[:, :, 1] += 0.02 * np.abs(np.sin(phase))[:, None]      # bob
    P[:, :, 0] += 0.3 * np.sin(2 * np.pi * t / max(t[-1] if n > 1 else 1.0, 1e-9))[:, None]
    return P


def camera_to_world(angle: float, radius: float = 2.5, height: float = 1.0) -> np.ndarray:
    """4x4 Kinect camera-to-world for a camera on the circle looking at the actor."""
    C = np.array([radius * np.sin(angle), height, -radius * np.cos(angle)])
    z = np.array([0.0, 1.0, 0.0]) - C
    z[1] = 0.0                                               # look level
    z /= np.linalg.norm(z)
    y = np.array([0.0, 1.0, 0.0])
    x = np.cross(y, z)                                       # right-handed: x = y cross z
    E = np.eye(4)
    E[:3, 0], E[:3, 1], E[:3, 2], E[:3, 3] = x, y, z, C
    return E


def make_sample(out, frames: int = 60, cameras: int = 3, fps: float = 30.0,
                extrinsics: bool = True, seed: int = 0) -> pathlib.Path:
    """Write the sample take into ``out``; returns the path of its take.json."""
    out = pathlib.Path(out)
    rng = np.random.default_rng(seed)
    W = world_motion(frames, fps)
    J = W.shape[1]
    names = ["north", "east", "south", "west", "up", "down"][:cameras] if cameras <= 6 else \
        [f"cam{i}" for i in range(cameras)]
    period_us = 1e6 / fps
    with TakeWriter(out, "kinect_v1", fps) as w:
        for c, name in enumerate(names):
            E = camera_to_world(2 * np.pi * c / cameras)
            w.add_camera(name, extrinsics=E if extrinsics else None, depth=False, color=False)
            Einv = np.linalg.inv(E)
            Pc = W @ Einv[:3, :3].T + Einv[:3, 3]            # (frames, J, 3) camera space
            start = 1_000_000 + 7_000 * c                     # staggered starts
            jitter = rng.integers(-2_000, 2_001, frames)
            for f in range(frames):
                if c == 1 and f in (20, 21):                  # two dropped frames
                    continue
                S = np.full(J, 2, np.int8)
                P = Pc[f].copy()
                if c == 0 and 30 <= f < 34:                   # a hand the sensor lost
                    P[7] = np.nan
                    S[7] = 0
                if c == cameras - 1 and f % 10 == 5:          # an inferred knee now and then
                    S[13] = 1
                ts = int(start + round(f * period_us) + jitter[f])
                w.write_skeleton(name, f, ts, body=1, positions=P, states=S)
    return out / "take.json"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", help="folder to write the take into")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--cameras", type=int, default=3)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--no-extrinsics", action="store_true",
                   help="leave the cameras uncalibrated (no extrinsics in take.json)")
    a = p.parse_args(argv)
    path = make_sample(a.out, a.frames, a.cameras, a.fps, not a.no_extrinsics)
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
