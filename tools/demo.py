"""`make demo`: simulate a take, import and fuse it in headless Blender, write a report.

    python tools/demo.py [--zip dist/skeleton_fusion-0.1.0.zip] [--out demo/out] [TAKE ...]

With a Python that has the ``bpy`` module (.venv/5.0). Unless TAKE paths are given (a
take.json, NTU .skeleton files, ...), the simulator (``fusion.sim``) writes a sample take:
its built-in 360-degree walk seen by 4 Kinect v1 sensors with depth and colour, ground truth
beside it. The extension zip is installed with Blender's own installer into a throw-away
user folder (your Blender configuration is not touched), File > Import > Multi-Kinect Take
(the real operator) fuses the take and bakes the armature, and ``demo/out/`` receives:

- ``demo.blend``: the fused armature with its action, the hidden raw skeletons, the sensors;
- ``demo.bvh``: the fused motion through Blender's BVH exporter;
- ``report.png``: the four colour frames at a few moments with the detected faces, the
  per-joint source timeline, and the error against the ground truth over time (fused and
  each single sensor), drawn with numpy + OpenCV.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tools"), str(ROOT / "tests" / "blender")]
import scenarios  # noqa: E402  (isolate + install: the same code path the tests use)

# BGR colours per sensor (report) — the order of operators/bake.PALETTES' theme colours
SENSOR_BGR = [(60, 60, 230), (60, 200, 60), (230, 140, 40), (40, 200, 230), (200, 60, 200),
              (200, 200, 60), (120, 120, 255), (120, 255, 120)]
BLEND_BGR, NONE_BGR = (200, 200, 200), (40, 40, 40)


# ------------------------------------------------------------------------------------------
# ground truth and errors

def load_ground_truth(take_dir: pathlib.Path, joint_set):
    """(timestamps_us (N,), positions (N, J, 3)) of ground_truth/joints.csv, or None."""
    p = take_dir / "ground_truth" / "joints.csv"
    if not p.is_file():
        return None
    raw = np.genfromtxt(p, delimiter=",", skip_header=1, dtype=None, encoding="utf-8")
    J = len(joint_set)
    frames = np.array([r[0] for r in raw])
    n = int(frames.max()) + 1
    ts = np.zeros(n, np.int64)
    pos = np.full((n, J, 3), np.nan)
    for r in raw:
        j = joint_set.index[r[2]]
        ts[r[0]] = r[1]
        pos[r[0], j] = (r[3], r[4], r[5])
    return ts, pos


def gt_on_timeline(gt, timestamps_us):
    """Ground truth interpolated to the fused timeline's timestamps (T, J, 3)."""
    ts, pos = gt
    out = np.empty((len(timestamps_us),) + pos.shape[1:])
    for j in range(pos.shape[1]):
        for k in range(3):
            out[:, j, k] = np.interp(timestamps_us, ts, pos[:, j, k])
    return out


def rigid_fit(src, dst):
    """Least-squares rotation + translation (no scale) mapping src (N,3) onto dst (N,3)."""
    ok = np.isfinite(src).all(1) & np.isfinite(dst).all(1)
    a, b = src[ok], dst[ok]
    ca, cb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca


def errors_mm(world_pos, gt_t, R, t):
    """Per-frame mean joint error (T,) in mm after the alignment (NaN where none)."""
    p = world_pos @ R.T + t
    e = np.linalg.norm(p - gt_t, axis=-1) * 1000.0
    with np.errstate(invalid="ignore"):
        return np.nanmean(np.where(np.isfinite(e), e, np.nan), axis=1)


# ------------------------------------------------------------------------------------------
# drawing (numpy + OpenCV)

def _text(img, s, org, scale=0.5, color=(235, 235, 235), thick=1):
    import cv2
    cv2.putText(img, s, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


def sensor_colour(code):
    if code >= 0:
        return SENSOR_BGR[code % len(SENSOR_BGR)]
    return BLEND_BGR if code == -2 else NONE_BGR


def frames_panel(take, result, moments, width):
    """The colour frame of every sensor at a few moments, with the face candidates the
    engine found (yellow) and a green border where the sensor was faced (a candidate)."""
    import cv2
    from fusion.engine import faces as F
    ev = result.evidence
    C = len(result.sensor_names)
    tw = width // C
    th = tw * 3 // 4
    rows = []
    head = result.joint_set.named("head")
    for t in moments:
        row = np.zeros((th + 22, tw * C, 3), np.uint8)
        for c, name in enumerate(result.sensor_names):
            cam = take.camera(name)
            f = int(ev.frames[c, t])
            tile = np.full((th, tw, 3), 30, np.uint8)
            if f >= 0 and cam.color_reader is not None:
                img = cam.read_color(f).copy()
                uv, hp = F.head_in_color(cam, ev.positions[c, t, head])
                for dx, dy, size, kind in ev.faces[c, t]:
                    if np.isfinite([dx, dy, size]).all() and np.isfinite(hp):
                        cx, cy = uv[0] + dx * hp, uv[1] + dy * hp
                        s = size * hp / 2
                        cv2.rectangle(img, (int(cx - s), int(cy - s)), (int(cx + s), int(cy + s)),
                                      (0, 230, 255), 2)
                tile = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
            faced = bool(result.faced[c, t])
            reason = F.REASONS[int(result.face_reason[c, t])]
            cv2.rectangle(tile, (1, 1), (tw - 2, th - 2), (60, 220, 60) if faced else (60, 60, 60), 3)
            row[22:, c * tw:(c + 1) * tw] = tile
            _text(row, f"{name} t={t}: {reason}", (c * tw + 6, 16), 0.45, sensor_colour(c))
        rows.append(row)
    return np.concatenate(rows, axis=0)


def timeline_panel(result, width, frame_start=1):
    """Per joint (rows) and frame (columns): the colour of the sensor the joint came from."""
    import cv2
    J = len(result.joint_set)
    T = result.n_frames
    label_w, rh = 150, 14
    body = np.zeros((J, T, 3), np.uint8)
    src = result.source.T                                  # (J, T)
    for code in np.unique(src):
        body[src == code] = sensor_colour(int(code))
    plot_w = width - label_w - 10
    body = cv2.resize(body, (plot_w, J * rh), interpolation=cv2.INTER_NEAREST)
    img = np.full((J * rh + 60, width, 3), 18, np.uint8)
    img[30:30 + J * rh, label_w:label_w + plot_w] = body
    _text(img, "source sensor per joint and frame", (10, 20), 0.55)
    for j, n in enumerate(result.joint_set.names):
        _text(img, n, (6, 30 + j * rh + rh - 3), 0.38)
    x = label_w
    y = 30 + J * rh + 20
    for c, name in enumerate(result.sensor_names):
        cv2.rectangle(img, (x, y - 10), (x + 14, y + 2), sensor_colour(c), -1)
        _text(img, name, (x + 18, y), 0.45)
        x += 110
    cv2.rectangle(img, (x, y - 10), (x + 14, y + 2), BLEND_BGR, -1)
    _text(img, "blend", (x + 18, y), 0.45)
    x += 90
    cv2.rectangle(img, (x, y - 10), (x + 14, y + 2), (90, 90, 90), 1)
    _text(img, "none", (x + 18, y), 0.45)
    _text(img, f"frames {frame_start}..{frame_start + T - 1}", (width - 200, y), 0.45)
    return img


def error_panel(curves, width, height=300):
    """Error against the ground truth over time: {label: ((T,) mm, BGR)}; fused on top."""
    import cv2
    img = np.full((height, width, 3), 18, np.uint8)
    left, right, top, bottom = 60, 20, 30, 40
    allv = np.concatenate([v[np.isfinite(v)] for v, _ in curves.values()] or [np.zeros(1)])
    ymax = float(np.percentile(allv, 98)) * 1.15 if allv.size else 1.0
    ymax = max(ymax, 10.0)
    T = max(len(v) for v, _ in curves.values())
    pw, ph = width - left - right, height - top - bottom
    for k in range(5):
        yv = ymax * k / 4
        y = int(top + ph - ph * yv / ymax)
        cv2.line(img, (left, y), (left + pw, y), (50, 50, 50), 1)
        _text(img, f"{yv:.0f}", (6, y + 4), 0.4)
    _text(img, "error vs ground truth (mm, mean over joints, after one rigid alignment)",
          (left, 20), 0.55)
    x = left
    for label, (v, col) in curves.items():
        pts = [(int(left + pw * i / max(T - 1, 1)), int(top + ph - ph * min(e, ymax) / ymax))
               for i, e in enumerate(v) if np.isfinite(e)]
        if len(pts) > 1:
            cv2.polylines(img, [np.array(pts, np.int32)], False, col,
                          3 if label.startswith("fused") else 1, cv2.LINE_AA)
        cv2.line(img, (x, height - 14), (x + 20, height - 14), col, 3)
        _text(img, label, (x + 24, height - 10), 0.42)
        x += 18 + 9 * len(label) + 20
    return img


def draw_report(take, result, take_dir, out_png, frame_start=1):
    """Write the PNG report; returns the error summary (mm) when ground truth exists."""
    import cv2
    width = 1280
    T = result.n_frames
    moments = sorted({int(T * f) for f in (0.15, 0.5, 0.85)})
    parts = []
    title = np.full((40, width, 3), 18, np.uint8)
    _text(title, f"Skeleton Fusion demo: take {take.name}, {len(result.sensor_names)} sensors, "
                 f"{T} frames, method {result.params.method}", (10, 27), 0.7)
    parts.append(title)
    if any(take.camera(n).color_reader is not None for n in result.sensor_names):
        parts.append(frames_panel(take, result, moments, width))
    parts.append(timeline_panel(result, width, frame_start))
    summary = None
    gt = load_ground_truth(pathlib.Path(take_dir), result.joint_set) if take_dir else None
    if gt is not None:
        g = gt_on_timeline(gt, result.timestamps_us)
        R, t = rigid_fit(result.positions.reshape(-1, 3), g.reshape(-1, 3))
        curves = {}
        ev = result.evidence
        summary = {}
        for c, name in enumerate(result.sensor_names):
            W = result.world_from_camera[c]
            pw = ev.positions[c] @ W[:3, :3].T + W[:3, 3]
            e = errors_mm(pw, g, R, t)
            curves[f"{name} alone"] = (e, sensor_colour(c))
            summary[name] = float(np.nanmean(e))
        e = errors_mm(result.positions, g, R, t)
        curves["fused"] = (e, (255, 255, 255))
        summary["fused"] = float(np.nanmean(e))
        parts.append(error_panel(curves, width))
    img = np.concatenate(parts, axis=0)
    cv2.imwrite(str(out_png), img)
    return summary


# ------------------------------------------------------------------------------------------

def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("takes", nargs="*", help="take(s) to import instead of the simulated one")
    p.add_argument("--zip", default=str(ROOT / "dist" / "skeleton_fusion-0.1.0.zip"))
    p.add_argument("--out", default=str(ROOT / "demo" / "out"))
    p.add_argument("--frames", type=int, default=120, help="simulated take length")
    p.add_argument("--motion", default="walk360", help="simulator motion (walk360, boxing, "
                                                       "a .bvh file)")
    p.add_argument("--image-scale", type=float, default=1.0,
                   help="simulated image size factor (1: 640x480)")
    a = p.parse_args(argv)
    out = pathlib.Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    zip_path = pathlib.Path(a.zip)
    if not zip_path.is_file():
        print(f"demo: {zip_path} not found; run `make extension` first", file=sys.stderr)
        return 1
    t0 = time.perf_counter()
    take_dir = None
    if a.takes:
        takes = [os.path.abspath(t) for t in a.takes]
        what = ", ".join(os.path.basename(t) for t in takes)
    else:
        from fusion.sim import simulate
        take_dir = out / "sample_take"

        def prog(f, msg=""):
            print(f"\rdemo: simulating {100 * f:5.1f} % {msg:30.30s}", end="", file=sys.stderr)
        simulate(take_dir, a.motion, sensors=4, frames=a.frames, seed=0, force=True,
                 image_scale=a.image_scale, progress=prog)
        print(file=sys.stderr)
        takes = [str(take_dir / "take.json")]
        what = f"simulated take {take_dir} ({a.motion}, 4 sensors, {a.frames} frames)"
    print(f"demo: {what} ({time.perf_counter() - t0:.1f} s)")

    with tempfile.TemporaryDirectory(prefix="skeleton_fusion_demo_") as tmp:
        scenarios.isolate(tmp)
        import bpy
        print(f"demo: Blender {bpy.app.version_string} (bpy module), installing {zip_path.name}")
        scenarios.install(zip_path)
        for name in ("Cube",):       # the factory scene's cube is in the way
            if bpy.data.objects.get(name) is not None:
                bpy.data.objects.remove(bpy.data.objects[name])
        t1 = time.perf_counter()
        if len(takes) == 1:
            res = bpy.ops.import_scene.multikinect_fused(filepath=takes[0])
        else:
            res = bpy.ops.import_scene.multikinect_fused(
                directory=os.path.dirname(takes[0]),
                files=[{"name": os.path.basename(t)} for t in takes])
        t_import = time.perf_counter() - t1
        if res != {'FINISHED'}:
            print(f"demo: import failed: {res}", file=sys.stderr)
            return 1
        ob = bpy.context.view_layer.objects.active
        s = ob.skeleton_fusion
        IF = sys.modules[f"{scenarios.PKG}.operators.import_fused"]
        entry = IF.CACHE[IF.cache_key(json.loads(s.source))]
        blend, bvh, png = out / "demo.blend", out / "demo.bvh", out / "report.png"
        for o in bpy.context.view_layer.objects:
            o.select_set(False)
        ob.select_set(True)
        import addon_utils
        addon_utils.enable("io_anim_bvh", default_set=False)
        sc = bpy.context.scene
        bpy.ops.export_anim.bvh(filepath=str(bvh), frame_start=sc.frame_start,
                                frame_end=sc.frame_end)
        sc.frame_set(sc.frame_start + s.n_frames // 2)
        bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False)
        act = ob.animation_data.action
        print(f"demo: fused armature {ob.name!r}, action {act.name!r}: {len(ob.data.bones)} "
              f"bones, {s.n_frames} frames, sensors "
              f"{', '.join(f'{x.name} (faced {100 * x.coverage:.0f} %)' for x in s.sensors)}")
        print(f"demo: registration {s.residuals_text}")
        print(f"demo: import + fusion + bake {t_import:.1f} s")
        summary = draw_report(entry["take"], entry["result"], take_dir, png, s.frame_start)
        if summary:
            single = {k: v for k, v in summary.items() if k != "fused"}
            best = min(single, key=single.get)
            print(f"demo: mean joint error vs ground truth: fused {summary['fused']:.1f} mm, "
                  f"best single sensor {best} {single[best]:.1f} mm "
                  f"({', '.join(f'{k} {v:.0f}' for k, v in single.items())})")
        print(f"demo: wrote {blend}, {bvh}, {png}")
        print(f"demo: total {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
