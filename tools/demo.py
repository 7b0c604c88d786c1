"""`make demo`: simulate a take, import and fuse it in headless Blender, write a report.

    python tools/demo.py [--zip dist/skeleton_fusion-0.1.0-linux_x64.zip] [--out demo/out] [TAKE ...]

With a Python that has the ``bpy`` module (.venv/4.5). Unless TAKE paths are given (a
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
sys.path[:0] = [str(ROOT), str(ROOT / "tools")]
import blender_env  # noqa: E402  (isolate + install: the same code path the tests use)
from fusion.errors import TakeError  # noqa: E402
from fusion.evaluate import load_ground_truth  # noqa: E402
from fusion.result import SOURCE_BLEND  # noqa: E402
from fusion.rigid import kabsch  # noqa: E402

# BGR colours per sensor (report) — the order of operators/bake.PALETTES' theme colours
SENSOR_BGR = [(60, 60, 230), (60, 200, 60), (230, 140, 40), (40, 200, 230), (200, 60, 200),
              (200, 200, 60), (120, 120, 255), (120, 255, 120)]
BLEND_BGR, NONE_BGR = (200, 200, 200), (40, 40, 40)


# ------------------------------------------------------------------------------------------
# ground truth and errors

def errors_mm(world_pos, gt_t, R, t):
    """Per-frame mean joint error (T,) in mm after the alignment (NaN where none)."""
    p = world_pos @ R.T + t
    e = np.linalg.norm(p - gt_t, axis=-1) * 1000.0
    ok = np.isfinite(e)
    n = ok.sum(axis=1)
    # frames where the sensor saw nothing stay NaN (a gap in the curve)
    return np.where(n > 0, np.where(ok, e, 0.0).sum(axis=1) / np.maximum(n, 1), np.nan)


# ------------------------------------------------------------------------------------------
# drawing (numpy + OpenCV)

def _text(img, s, org, scale=0.5, color=(235, 235, 235), thick=1):
    import cv2
    cv2.putText(img, s, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


def sensor_colour(code):
    if code >= 0:
        return SENSOR_BGR[code % len(SENSOR_BGR)]
    return BLEND_BGR if code == SOURCE_BLEND else NONE_BGR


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
    gt = None
    if take_dir:
        try:
            gt = load_ground_truth(take_dir)
        except TakeError:
            gt = None                     # a real take: no error curves
    if gt is not None:
        g = gt.at(result.timestamps_us)
        R, t, _ = kabsch(result.positions.reshape(-1, 3), g.reshape(-1, 3))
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
# pictures for docs/blender.md (--pictures DIR)

def _rgb(code):
    b, g, r = sensor_colour(code)
    return (r / 255.0, g / 255.0, b / 255.0, 1.0)


def render_result(bpy, ob, B, frames, path, size=(520, 440)):
    """Workbench renders of the fused armature at a few frames, bones as tubes coloured by
    their source sensor, the sensors as pyramids; side by side in one PNG. (Render engines
    do not draw armatures, so each bone gets a proxy mesh with a Skin modifier.)"""
    import cv2
    import mathutils
    sc = bpy.context.scene
    col = bpy.data.collections.new("doc_render")
    sc.collection.children.link(col)
    made = []

    def mesh_obj(name, verts, edges, faces, colour, skin=0.0):
        me = bpy.data.meshes.new(name)
        me.from_pydata(verts, edges, faces)
        o = bpy.data.objects.new(name, me)
        col.objects.link(o)
        o.color = colour
        if skin:
            m = o.modifiers.new("skin", 'SKIN')
            for v in me.skin_vertices[0].data:
                v.radius = (skin, skin)
            o.modifiers.new("sub", 'SUBSURF').levels = 1
        made.append(o)
        return o

    mesh_obj("floor", [(-4, -4, 0), (4, -4, 0), (4, 4, 0), (-4, 4, 0)], [], [(0, 1, 2, 3)],
             (0.55, 0.55, 0.55, 1.0))
    for o in [o for o in sc.objects if o.type == 'CAMERA' and o.name.endswith(".sensor")]:
        k = list(ob["sf_sensors"]).index(o.name[:-7]) if o.name[:-7] in ob["sf_sensors"] else 0
        M = o.matrix_world
        s = 0.18
        tip = M @ mathutils.Vector((0, 0, 0))
        base = [M @ mathutils.Vector(v) for v in ((-s, -s * .75, -2 * s), (s, -s * .75, -2 * s),
                                                 (s, s * .75, -2 * s), (-s, s * .75, -2 * s))]
        mesh_obj("sensor", [tuple(tip)] + [tuple(b) for b in base], [],
                 [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 1), (1, 2, 3, 4)], _rgb(k))
    cam_data = bpy.data.cameras.new("doc_cam")
    cam = bpy.data.objects.new("doc_cam", cam_data)
    col.objects.link(cam)
    sc.camera = cam
    cam_data.lens = 32
    sc.render.engine = 'BLENDER_WORKBENCH'
    sh = sc.display.shading
    sh.light = 'STUDIO'
    sh.color_type = 'OBJECT'
    sh.show_shadows = True
    sh.show_cavity = True
    sc.render.resolution_x, sc.render.resolution_y = size
    sc.render.film_transparent = False
    tiles = []
    names = list(ob["sf_joint_names"])
    for f in frames:
        sc.frame_set(f)
        bpy.context.view_layer.update()
        bones = []
        src = B.source_at(ob, f)
        for j, n in enumerate(names):
            pb = ob.pose.bones[n]
            h, t = ob.matrix_world @ pb.head, ob.matrix_world @ pb.tail
            bones.append(mesh_obj(f"bone.{n}", [tuple(h), tuple(t)], [(0, 1)], [],
                                  _rgb(int(src[j])), skin=0.04))
        root = ob.matrix_world @ ob.pose.bones[names[0]].head
        target = mathutils.Vector((root.x, root.y, 0.9))
        cam.location = target + mathutils.Vector((1.5, -3.0, 0.9))
        cam.rotation_euler = (target - cam.location).to_track_quat('-Z', 'Y').to_euler()
        sc.render.filepath = str(path) + f".{f}.png"
        bpy.ops.render.render(write_still=True)
        img = cv2.imread(sc.render.filepath)
        _text(img, f"frame {f}", (10, 24), 0.7, (20, 20, 20), 2)
        tiles.append(img)
        os.remove(sc.render.filepath)
        for o in bones:
            made.remove(o)
            me = o.data
            bpy.data.objects.remove(o)
            bpy.data.meshes.remove(me)
    cv2.imwrite(str(path), np.concatenate(tiles, axis=1))
    for o in made:
        me = o.data
        bpy.data.objects.remove(o)
        bpy.data.meshes.remove(me)
    bpy.data.objects.remove(cam)
    bpy.data.cameras.remove(cam_data)
    bpy.data.collections.remove(col)


class _Recorder:
    """A stand-in UILayout that records what the panels' own draw() calls ask for."""

    def __init__(self, out, depth=0):
        self.out, self.depth = out, depth
        self.use_property_split = self.use_property_decorate = False
        self.active = True
        self.alignment = 'LEFT'

    def _child(self):
        return _Recorder(self.out, self.depth + 1)

    def column(self, **kw):
        if kw.get("heading"):
            self.out.append((self.depth, "heading", kw["heading"]))
        return self._child()

    def row(self, **kw):
        return self._child()

    def box(self):
        self.out.append((self.depth, "box", ""))
        return self._child()

    def grid_flow(self, **kw):
        return _GridRecorder(self.out, self.depth + 1, kw.get("columns", 2))

    def label(self, text="", icon='NONE'):
        self.out.append((self.depth, "label", text))

    def prop(self, data, attr, text=None, **kw):
        pr = data.bl_rna.properties[attr]
        v = getattr(data, attr)
        if pr.type == 'FLOAT':
            unit = " m" if pr.subtype == 'DISTANCE' else ""
            v = f"{v:.4g}{unit}"
        self.out.append((self.depth, "prop", f"{text if text is not None else pr.name}: {v}"))

    def operator(self, idname, text=None, icon='NONE'):
        import bpy
        m, o = idname.split(".")
        label = getattr(getattr(bpy.ops, m), o).get_rna_type().name
        props = types_ns()
        self.out.append((self.depth, "button", (text or label, props)))
        return props

    def template_list(self, listtype, _id, data, prop, active_data, active_prop, rows=3):
        items = getattr(data, prop)
        self.out.append((self.depth, "list", [
            (("[x] " if getattr(it, "use", getattr(it, "enabled", True)) else "[ ] ") +
             (it.name if listtype.endswith("sensors") else
              f"{it.first}-{it.last} {it.mode} {it.sensor} ({it.joint or it.scope.lower()})")
             + (f"   faced {100 * it.coverage:.0f} %" if listtype.endswith("sensors") else ""))
            for it in items]))


def types_ns():
    import types
    return types.SimpleNamespace()


class _GridRecorder(_Recorder):
    """grid_flow: labels fill rows of ``columns`` cells."""

    def __init__(self, out, depth, columns):
        super().__init__(out, depth)
        self.columns, self.cells = columns, []

    def label(self, text="", icon='NONE'):
        if not self.cells or len(self.cells[-1]) == self.columns:
            self.cells.append([])
            self.out.append((self.depth, "gridrow", self.cells[-1]))
        self.cells[-1].append(text)


def draw_panel_schematic(bpy, panel_mod, path):
    """A schematic of the Mocap sidebar, drawn from what the panels' own draw() functions
    request (headless Blender has no UI to screenshot)."""
    import types
    import cv2
    lines = []
    for cls in panel_mod.classes:
        lines.append((0, "title", cls.bl_label))
        rec = _Recorder(lines, 1)
        cls.draw(types.SimpleNamespace(layout=rec), bpy.context)
    rows = []
    for depth, kind, text in lines:
        if kind == "list":
            for t in text or ["(empty)"]:
                rows.append((depth, "listitem", t))
        else:
            rows.append((depth, kind, text))
    rows = rows[:80]
    W, lh = 560, 22
    img = np.full((lh * len(rows) + 20, W, 3), (48, 48, 48), np.uint8)
    y = 10
    for depth, kind, text in rows:
        x = 12 + 14 * max(depth - 1, 0)
        if kind == "title":
            cv2.rectangle(img, (4, y), (W - 4, y + lh - 2), (70, 70, 70), -1)
            _text(img, "v " + text, (10, y + 16), 0.52, (250, 250, 250))
        elif kind == "button":
            label, props = text
            extra = ", ".join(f"{k}={v}" for k, v in vars(props).items())
            cv2.rectangle(img, (x, y + 1), (W - 14, y + lh - 3), (95, 95, 95), -1)
            _text(img, label + (f"  ({extra})" if extra else ""), (x + 10, y + 15), 0.45,
                  (240, 240, 240))
        elif kind == "gridrow":
            cw = (W - 14 - x) // max(len(text), 1)
            for i, cell in enumerate(text):
                _text(img, cell, (x + 4 + i * cw, y + 15), 0.42,
                      (250, 220, 120) if cell.startswith(">") else (205, 205, 205))
        elif kind == "prop":
            cv2.rectangle(img, (x, y + 1), (W - 14, y + lh - 3), (34, 34, 34), -1)
            _text(img, text, (x + 8, y + 15), 0.44, (220, 220, 220))
        elif kind == "listitem":
            cv2.rectangle(img, (x, y + 1), (W - 14, y + lh - 3), (40, 40, 52), -1)
            _text(img, text, (x + 8, y + 15), 0.42, (220, 220, 230))
        elif kind in ("heading", "box"):
            if text:
                _text(img, text, (x, y + 15), 0.45, (180, 180, 180))
            else:
                cv2.line(img, (x, y + lh // 2), (W - 14, y + lh // 2), (80, 80, 80), 1)
        else:
            _text(img, text[:70], (x, y + 15), 0.42, (205, 205, 205))
        y += lh
    cv2.imwrite(str(path), img)


# ------------------------------------------------------------------------------------------

def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("takes", nargs="*", help="take(s) to import instead of the simulated one")
    p.add_argument("--zip", default=None,
                   help="the extension zip (default: this platform's zip in dist/)")
    p.add_argument("--out", default=str(ROOT / "demo" / "out"))
    p.add_argument("--frames", type=int, default=120, help="simulated take length")
    p.add_argument("--motion", default="walk360", help="simulator motion (walk360, boxing, "
                                                       "a .bvh file)")
    p.add_argument("--image-scale", type=float, default=1.0,
                   help="simulated image size factor (1: 640x480)")
    p.add_argument("--pictures", default=None,
                   help="also write the docs pictures (blender_result.png, blender_panel.png) "
                        "into this folder")
    a = p.parse_args(argv)
    out = pathlib.Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    if a.zip is None:
        import build_extension
        plat = build_extension.current_platform()
        a.zip = str(ROOT / "dist" / f"skeleton_fusion-0.1.0-{plat.replace('-', '_')}.zip")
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
        blender_env.isolate(tmp)
        import bpy
        print(f"demo: Blender {bpy.app.version_string} (bpy module), installing {zip_path.name}")
        blender_env.install(zip_path)
        for name in ("Cube",):       # the factory scene's cube is in the way
            if bpy.data.objects.get(name) is not None:
                bpy.data.objects.remove(bpy.data.objects[name])
        t1 = time.perf_counter()
        # the demo's file is the take's own: the scene runs at the take's rate
        if len(takes) == 1:
            res = bpy.ops.import_scene.multikinect_fused(filepath=takes[0], scene_rate='TAKE')
        else:
            res = bpy.ops.import_scene.multikinect_fused(
                directory=os.path.dirname(takes[0]), scene_rate='TAKE',
                files=[{"name": os.path.basename(t)} for t in takes])
        t_import = time.perf_counter() - t1
        if res != {'FINISHED'}:
            print(f"demo: import failed: {res}", file=sys.stderr)
            return 1
        ob = bpy.context.view_layer.objects.active
        s = ob.skeleton_fusion
        IF = sys.modules[f"{blender_env.PKG}.operators.session"]
        entry = IF.cached(ob)
        blend, bvh, png = out / "demo.blend", out / "demo.bvh", out / "report.png"
        for o in bpy.context.view_layer.objects:
            o.select_set(False)
        ob.select_set(True)
        import addon_utils
        addon_utils.enable("io_anim_bvh", default_set=False)
        sc = bpy.context.scene
        bpy.ops.export_anim.bvh(filepath=str(bvh), frame_start=s.frame_start,
                                frame_end=s.frame_start + s.n_frames_scene - 1)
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
        if a.pictures:
            pics = pathlib.Path(a.pictures)
            pics.mkdir(parents=True, exist_ok=True)
            B = sys.modules[f"{blender_env.PKG}.operators.bake"]
            panel = sys.modules[f"{blender_env.PKG}.ui.panel"]
            # an override rule and an active bone, so the panel shows them
            O = sys.modules[f"{blender_env.PKG}.operators.overrides"]
            f0 = s.frame_start + s.n_frames // 2
            O.add_rule(ob, f0, f0 + 9, s.sensors[0].name, "force", ["ElbowLeft", "WristLeft"])
            ob.data.bones.active = ob.data.bones["ElbowLeft"]
            sc.frame_set(f0)
            draw_panel_schematic(bpy, panel, pics / "blender_panel.png")
            T = s.n_frames
            render_result(bpy, ob, B, [s.frame_start + int(T * f) for f in (0.2, 0.5, 0.8)],
                          pics / "blender_result.png")
            print(f"demo: wrote {pics / 'blender_panel.png'}, {pics / 'blender_result.png'}")
        print(f"demo: total {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
