"""docs/img/retarget.png: the fused armature (blue) and a Rigify character retargeted from
it (orange), side by side at three frames, rendered headless with Workbench.

    .venv/5.0/bin/python tools/retarget_picture.py [--out docs/img/retarget.png]

A one-sensor simulated boxing take (seed 5) is fused and baked with the add-on's import;
Rigify's human metarig is generated into a rig 1.3 m to the side; Retarget to Character
(operators/retarget.py) drives it. Render engines do not draw armatures, so each bone gets
a tube (a Skin modifier on a two-vertex mesh): the fused bones, and the Rigify deform
bones, i.e. what a mesh bound to the rig would follow.
"""
import argparse
import os
import pathlib
import sys
import tempfile

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tools")]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "docs" / "img" / "retarget.png"))
    a = p.parse_args(argv)
    import bpy
    import addon_utils
    import cv2
    import mathutils
    import batch
    import demo
    pkg = batch.addon(bpy)
    import importlib
    RTo = importlib.import_module(pkg.__name__ + ".operators.retarget")
    from fusion.sim import simulate
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="retarget_pic_"))
    simulate(tmp / "take", "boxing", sensors=1, frames=90, seed=5, depth=False, color=False,
             extrinsics=True, force=True)
    batch._empty_file(bpy)
    bpy.ops.import_scene.multikinect_fused(filepath=str(tmp / "take" / "take.json"))
    src = bpy.context.view_layer.objects.active
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.view_layer.objects.active
    bpy.ops.pose.rigify_generate()
    rig = bpy.context.view_layer.objects.active
    meta.hide_render = True
    rig.location.x = 1.3
    action, res = RTo.retarget_objects(bpy.context, src.name, rig.name)
    sc = bpy.context.scene
    col = bpy.data.collections.new("pic")
    sc.collection.children.link(col)

    def tube(name, h, t, colour, r):
        me = bpy.data.meshes.new(name)
        me.from_pydata([tuple(h), tuple(t)], [(0, 1)], [])
        o = bpy.data.objects.new(name, me)
        col.objects.link(o)
        o.color = colour
        m = o.modifiers.new("skin", 'SKIN')
        for v in me.skin_vertices[0].data:
            v.radius = (r, r)
        return o
    me = bpy.data.meshes.new("floor")
    me.from_pydata([(-4, -4, 0), (5, -4, 0), (5, 4, 0), (-4, 4, 0)], [], [(0, 1, 2, 3)])
    fl = bpy.data.objects.new("floor", me)
    col.objects.link(fl)
    fl.color = (0.6, 0.6, 0.6, 1)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    col.objects.link(cam)
    sc.camera = cam
    cam.data.lens = 30
    sc.render.engine = 'BLENDER_WORKBENCH'
    sh = sc.display.shading
    sh.light, sh.color_type, sh.show_shadows = 'STUDIO', 'OBJECT', True
    sc.render.resolution_x, sc.render.resolution_y = 560, 420
    for o in sc.objects:
        if o.type == 'CAMERA' and o is not cam:
            o.hide_render = True
    deform = [b.name for b in rig.data.bones if b.name.startswith("DEF-") and b.use_deform
              and not any(k in b.name for k in ("f_", "thumb", "palm", "breast", "pelvis"))]
    f0, f1 = (int(x) for x in action.frame_range)
    tiles = []
    for f in (f0 + 10, (f0 + f1) // 2, f1 - 10):
        sc.frame_set(f)
        made = []
        for pb in src.pose.bones:
            made.append(tube("s", src.matrix_world @ pb.head, src.matrix_world @ pb.tail,
                             (0.2, 0.45, 0.9, 1), 0.03))
        for n in deform:
            pb = rig.pose.bones[n]
            made.append(tube("t", rig.matrix_world @ pb.head, rig.matrix_world @ pb.tail,
                             (0.95, 0.55, 0.15, 1), 0.025))
        mid = 0.5 * (src.matrix_world @ src.pose.bones[0].head
                     + rig.matrix_world @ rig.pose.bones["torso"].head)
        target = mathutils.Vector((mid.x, mid.y, 0.95))
        cam.location = target + mathutils.Vector((0.6, -4.2, 0.6))
        cam.rotation_euler = (target - cam.location).to_track_quat('-Z', 'Y').to_euler()
        path = str(tmp / f"f{f}.png")
        sc.render.filepath = path
        bpy.ops.render.render(write_still=True)
        img = cv2.imread(path)
        demo._text(img, f"frame {f}", (10, 24), 0.7, (20, 20, 20), 2)
        tiles.append(img)
        for o in made:
            m = o.data
            bpy.data.objects.remove(o)
            bpy.data.meshes.remove(m)
    img = np.concatenate(tiles, axis=1)
    demo._text(img, "fused armature (blue)  ->  Rigify deform bones (orange), "
                    f"Retarget to Character, scale {res.scale:.2f}",
               (10, img.shape[0] - 14), 0.6, (20, 20, 20), 1)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    cv2.imwrite(a.out, img)
    print(f"retarget_picture: wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
