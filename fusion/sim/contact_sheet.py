"""A contact sheet of a take: per camera (rows) the colour and depth frames at a few moments.

    python -m fusion.sim.contact_sheet TAKE_DIR out.png [--moments 4] [--width 160]

Depth is shown colour-mapped (near = warm), no reading black; each tile is labelled with the
camera, the frame and, for simulated takes, the actor's facing angle to that sensor.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from ..errors import TakeError


def _label(img, text):
    import cv2
    cv2.putText(img, text, (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 2,
                cv2.LINE_AA)
    cv2.putText(img, text, (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1,
                cv2.LINE_AA)


def depth_view(d: np.ndarray, near_m=0.8, far_m=4.5) -> np.ndarray:
    import cv2
    z = d.astype(np.float32) / 1000.0
    v = np.clip((far_m - z) / (far_m - near_m), 0, 1)
    img = cv2.applyColorMap((v * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[d == 0] = 0
    return img


def contact_sheet(take_dir, out_png, moments: int = 4, width: int = 160) -> str:
    import cv2
    from ..readers import load_take
    take = load_take(take_dir)
    facing = {}
    gt = os.path.join(os.fspath(take_dir), "ground_truth")
    if os.path.isdir(gt):
        from ..evaluate import load_ground_truth
        g = load_ground_truth(gt)
        for c in take.cameras:
            try:
                rec = g.frames(c.name)
                facing[c.name] = dict(zip(rec["frame"].astype(int), rec["facing_deg"]))
            except TakeError:
                pass
    rows = []
    for cam in take.cameras:
        frames = cam.skeleton.frames
        if not len(frames):
            continue
        pick = frames[np.linspace(0, len(frames) - 1, moments).astype(int)]
        tiles = []
        for f in pick:
            pair = []
            for kind in ("color", "depth"):
                if kind not in cam.streams:
                    continue
                img = cam.read_color(f) if kind == "color" else depth_view(cam.read_depth(f))
                h = int(round(img.shape[0] * width / img.shape[1]))
                img = cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA)
                txt = f"{cam.name} f{int(f)}"
                if kind == "color" and f in facing.get(cam.name, {}):
                    txt += f" {facing[cam.name][f]:.0f}deg"
                _label(img, txt if kind == "color" else "depth")
                pair.append(img)
            if pair:
                hh = max(p.shape[0] for p in pair)
                pair = [np.pad(p, ((0, hh - p.shape[0]), (0, 0), (0, 0))) for p in pair]
                tiles.append(np.hstack(pair))
        if tiles:
            rows.append(np.hstack(tiles + [np.full((tiles[0].shape[0], 4, 3), 255, np.uint8)]))
    if not rows:
        raise TakeError("the take has no colour or depth frames to show", take_dir)
    w = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 4), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    sheet = np.vstack(rows)
    if not cv2.imwrite(os.fspath(out_png), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise TakeError("could not write the image", out_png)
    return os.fspath(out_png)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m fusion.sim.contact_sheet",
                                description=__doc__.splitlines()[0])
    p.add_argument("take")
    p.add_argument("out")
    p.add_argument("--moments", type=int, default=4)
    p.add_argument("--width", type=int, default=160)
    a = p.parse_args(argv)
    try:
        print(contact_sheet(a.take, a.out, max(1, min(a.moments, 12)),
                            max(32, min(a.width, 640))))
    except TakeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
