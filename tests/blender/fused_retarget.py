"""Blender scenarios of Retarget to Character and the motion export (FBX / BVH).

Executed by ``scenarios.py`` in its namespace, like fused_scenarios.py (``scenario``,
``Skip``, ``_close``, ``_counts``, ``_sim`` and ``_fused_import`` are the harness's). The
characters are a real Rigify rig generated from its human metarig, a Mixamo-named rig in
A-pose with scrambled bone rolls under an FBX-style object transform (rotated, 0.01 scale),
and an Unreal-mannequin-named rig with a ground root bone.
"""

RETARGET_LIMBS = ("upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r", "thigh_l",
                  "thigh_r", "shin_l", "shin_r", "spine", "neck")


def _rt_source(ctx, name, motion="walk360", frames=60, seed=21, sensors=1):
    # one sensor: the skeleton-only simulator (no colour, so no face gating) makes the
    # multi-sensor fusion swap feet between frames, which no retarget should "fix"
    take_json = _sim(ctx, name, motion=motion, frames=frames, seed=seed, sensors=sensors)
    _top, ob = _fused_import(ctx, [take_json])
    return ob


def _rt_character(ctx, name, style="mixamo", apose=40.0, scale=1.12, seed=7,
                  matrix_world=None, root=False):
    """A humanoid armature named like ``style`` with arms ``apose`` degrees down, elbows
    bent a little, bone rolls scrambled; built in world space then expressed under
    ``matrix_world`` (as an FBX import leaves Mixamo characters: rotated, scaled)."""
    import numpy as np
    from mathutils import Matrix
    bpy = ctx.bpy
    RT = ctx.mod("fusion.retarget")
    rng = np.random.default_rng(seed)
    s = scale
    j = {"hips": (0, 0, 0.98), "spine": (0, 0.01, 1.08), "spine1": (0, 0.0, 1.2),
         "spine2": (0, -0.01, 1.32), "neck": (0, 0.0, 1.48), "head": (0, -0.02, 1.58),
         "head_end": (0, -0.02, 1.78), "root": (0, 0, 0), "root_end": (0, 0.25, 0)}
    a = np.radians(apose)
    for side, x in (("l", 1.0), ("r", -1.0)):
        sh = np.array([x * 0.18, 0.0, 1.44])
        d = np.array([x * np.cos(a), 0.0, -np.sin(a)])
        j.update({f"clav_{side}": (x * 0.04, -0.02, 1.42), f"sh_{side}": sh,
                  f"el_{side}": sh + 0.28 * d})
        j[f"wr_{side}"] = j[f"el_{side}"] + 0.25 * (d + np.array([0, -0.15, 0]))
        j[f"ha_{side}"] = j[f"wr_{side}"] + 0.09 * d
        j.update({f"hip_{side}": (x * 0.1, 0.0, 0.94), f"kn_{side}": (x * 0.1, -0.01, 0.52),
                  f"an_{side}": (x * 0.1, 0.02, 0.09), f"toe_{side}": (x * 0.1, -0.12, 0.02),
                  f"toe_end_{side}": (x * 0.1, -0.2, 0.02)})
    j = {k: np.asarray(v, float) * s for k, v in j.items()}
    if style == "mixamo":
        N = {k: f"mixamorig:{v}" for k, v in dict(hips="Hips", spine="Spine", spine1="Spine1",
             spine2="Spine2", neck="Neck", head="Head").items()}
        L = {"clav": "mixamorig:{S}Shoulder", "sh": "mixamorig:{S}Arm", "el": "mixamorig:{S}ForeArm",
             "wr": "mixamorig:{S}Hand", "hip": "mixamorig:{S}UpLeg", "kn": "mixamorig:{S}Leg",
             "an": "mixamorig:{S}Foot", "toe": "mixamorig:{S}ToeBase"}
    else:
        N = dict(hips="pelvis", spine="spine_01", spine1="spine_02", spine2="spine_03",
                 neck="neck_01", head="head")
        L = {"clav": "clavicle_{s}", "sh": "upperarm_{s}", "el": "lowerarm_{s}", "wr": "hand_{s}",
             "hip": "thigh_{s}", "kn": "calf_{s}", "an": "foot_{s}", "toe": "ball_{s}"}
    bones = []
    if root:
        bones.append(("root", None, "root", "root_end"))
    for key, par, tail in (("hips", "root" if root else None, "spine"), ("spine", "hips", "spine1"),
                           ("spine1", "spine", "spine2"), ("spine2", "spine1", "neck"),
                           ("neck", "spine2", "head"), ("head", "neck", "head_end")):
        bones.append((N[key], (N.get(par) or par) if par else None, key, tail))
    for side, S in (("l", "Left"), ("r", "Right")):
        nm = {k: v.replace("{S}", S).replace("{s}", side) for k, v in L.items()}
        bones += [(nm["clav"], N["spine2"], f"clav_{side}", f"sh_{side}"),
                  (nm["sh"], nm["clav"], f"sh_{side}", f"el_{side}"),
                  (nm["el"], nm["sh"], f"el_{side}", f"wr_{side}"),
                  (nm["wr"], nm["el"], f"wr_{side}", f"ha_{side}"),
                  (nm["hip"], N["hips"], f"hip_{side}", f"kn_{side}"),
                  (nm["kn"], nm["hip"], f"kn_{side}", f"an_{side}"),
                  (nm["an"], nm["kn"], f"an_{side}", f"toe_{side}"),
                  (nm["toe"], nm["an"], f"toe_{side}", f"toe_end_{side}")]
    Wm = np.eye(4) if matrix_world is None else np.asarray(matrix_world, float)
    Wi = np.linalg.inv(Wm)
    arm = bpy.data.armatures.new(name)
    ob = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(ob)
    ob.matrix_world = Matrix([list(map(float, r)) for r in Wm])
    vl = bpy.context.view_layer
    prev = vl.objects.active
    vl.objects.active = ob
    bpy.ops.object.mode_set(mode='EDIT')
    ebs = {}
    for n, par, h, t in bones:
        M = RT.bone_matrix(j[h], j[t], z_ref=(0.3, -1.0, 0.2), roll_deg=float(rng.uniform(-170, 170)))
        Ma = Wi @ M
        Ma[:3, :3] /= np.linalg.norm(Ma[:3, 0])
        eb = arm.edit_bones.new(n)
        eb.head = (0.0, 0.0, 0.0)
        eb.tail = (0.0, float(np.linalg.norm(Wi[:3, :3] @ (j[t] - j[h]))), 0.0)
        eb.matrix = Matrix([list(map(float, r)) for r in Ma])
        if par:
            eb.parent = ebs[par]
        ebs[n] = eb
    bpy.ops.object.mode_set(mode='OBJECT')
    vl.objects.active = prev
    for pb in ob.pose.bones:
        pb.rotation_mode = 'XYZ' if "Arm" in pb.name else 'QUATERNION'   # mixed modes
    return ob


_RIGIFY = {}


def _rt_rigify(ctx):
    """A Rigify rig generated from Rigify's own human metarig (Rigify ships with Blender)."""
    bpy = ctx.bpy
    if "rig" in _RIGIFY and _RIGIFY["rig"] in bpy.data.objects:
        return bpy.data.objects[_RIGIFY["rig"]]
    import addon_utils
    addon_utils.enable("rigify", default_set=True)
    if not hasattr(bpy.ops.pose, "rigify_generate"):
        raise Skip("the rigify add-on is not available in this Blender")
    vl = bpy.context.view_layer
    prev = vl.objects.active
    bpy.ops.object.armature_human_metarig_add()
    meta = vl.objects.active
    bpy.ops.pose.rigify_generate()
    rig = vl.objects.active
    assert rig is not meta and rig.type == 'ARMATURE' and "upper_arm_fk.L" in rig.pose.bones
    meta.hide_set(True)
    vl.objects.active = prev
    _RIGIFY["rig"] = rig.name
    return rig


def _rt_user_action(ctx, ob):
    """Give the character an action of its own (keys on two bones) and return its snapshot."""
    import numpy as np
    compat = ctx.mod("operators.compat")
    B = ctx.mod("operators.bake")
    act = compat.ensure_action(ob, f"{ob.name}.Idle")
    for n in list(ob.pose.bones.keys())[:2]:
        fc = compat.fcurve(act, ob, f'pose.bones["{n}"].location', 2, group=n)
        compat.write_keys(fc, np.array([1.0, 10.0]), np.array([0.0, 0.05]))
    return act.name, B.action_hash(act, ob)


def _rt_constraints(bpy):
    return sum(len(pb.constraints) for o in bpy.data.objects if o.type == 'ARMATURE'
               for pb in o.pose.bones) + sum(len(o.constraints) for o in bpy.data.objects)


def _rt_landmarks(ctx, ob, bone_map, frames):
    """World landmarks of ``ob`` over ``frames`` from the bones of ``bone_map``."""
    import numpy as np
    bpy = ctx.bpy
    RT = ctx.mod("fusion.retarget")
    names = [b.name for b in ob.data.bones]
    idx = {n: i for i, n in enumerate(names)}
    parents = [idx[b.parent.name] if b.parent else -1 for b in ob.data.bones]
    segs = RT.chains(bone_map, names, parents)
    used = sorted({b for v in segs.values() for b in v})
    H = np.zeros((len(frames), len(names), 3))
    Tl = np.zeros_like(H)
    for i, f in enumerate(frames):
        bpy.context.scene.frame_set(int(f))
        W = ob.matrix_world
        for b in used:
            pb = ob.pose.bones[names[b]]
            H[i, b] = tuple(W @ pb.head)
            Tl[i, b] = tuple(W @ pb.tail)
    return RT.landmarks(H, Tl, segs)


def _rt_check(ctx, source, target, measure_map, action, frames, hands_tol=10.0,
              require_plants=False, expect_path=True):
    """Limb directions (median 5 deg, 95th pct 10 deg), hands and feet, scaled root path."""
    import numpy as np
    RT = ctx.mod("fusion.retarget")
    src_kind, src_map = RT.detect_map([b.name for b in source.data.bones])
    S = _rt_landmarks(ctx, source, src_map, frames)
    T = _rt_landmarks(ctx, target, measure_map, frames)
    err = RT.angle_errors(RT.segment_directions(T), RT.segment_directions(S))
    report = {}
    for k in RETARGET_LIMBS:
        med, p95 = float(np.median(err[k])), float(np.percentile(err[k], 95))
        report[k] = (round(med, 2), round(p95, 2))
        assert med < 5.0 and p95 < 10.0, f"{target.name} {k}: median {med:.2f}, 95% {p95:.2f} deg"
    for part, a, b in (("hand", "wrist", "hand"), ("foot", "ankle", "toe")):
        for s in "lr":
            dt = T.pts[f"{b}_{s}"] - T.pts[f"{a}_{s}"]
            ds = S.pts[f"{b}_{s}"] - S.pts[f"{a}_{s}"]
            c = np.sum(dt * ds, -1) / np.linalg.norm(dt, axis=-1) / np.linalg.norm(ds, axis=-1)
            ang = np.degrees(np.arccos(np.clip(c, -1, 1)))
            report[f"{part}_{s}"] = round(float(np.median(ang)), 2)
            assert np.median(ang) < hands_tol, f"{target.name} {part}_{s}: {np.median(ang):.1f} deg"
    k = float(action["sf_retarget_scale"])
    dt = T.pts["pelvis"][:, :2] - T.pts["pelvis"][:1, :2]
    ds = S.pts["pelvis"][:, :2] - S.pts["pelvis"][:1, :2]
    path_err = np.linalg.norm(dt - k_world(target, k) * ds, axis=-1)
    if np.ptp(ds, axis=0).max() < 0.2:
        assert not expect_path or "boxing" in source.name or require_plants, \
            "the source barely moves: the path check is empty"
    assert np.percentile(path_err, 95) < 0.03, f"root path not scaled by k={k:.3f}: {path_err.max():.3f} m"
    # feet: where a source ankle is planted (the retarget's own plant test), the target's
    # ankle slides at most k times as much per frame: no new skate
    fps = ctx.bpy.context.scene.render.fps / ctx.bpy.context.scene.render.fps_base
    leg = float(np.median(np.linalg.norm(S.pts["knee_l"] - S.pts["hip_l"], axis=-1)
                          + np.linalg.norm(S.pts["ankle_l"] - S.pts["knee_l"], axis=-1)))
    n_planted = 0
    for s in "lr":
        w = RT.plant_weight(S.pts[f"ankle_{s}"], leg, fps)
        # skate is horizontal sliding (the fused ankle's vertical jitter is not)
        vs = np.linalg.norm(np.diff(S.pts[f"ankle_{s}"][:, :2], axis=0), axis=-1)
        vt = np.linalg.norm(np.diff(T.pts[f"ankle_{s}"][:, :2], axis=0), axis=-1)
        planted = (w[1:] > 0.999) & (w[:-1] > 0.999)
        n_planted += int(planted.sum())
        if planted.sum():
            skate_s, skate_t = float(np.mean(vs[planted])), float(np.mean(vt[planted]))
            report[f"skate_{s}_mm"] = (round(1000 * skate_s, 2), round(1000 * skate_t, 2))
            assert skate_t <= k * skate_s + 1e-3, f"new skate on the {s} foot: {skate_s} -> {skate_t} m/frame"
    if require_plants:
        assert n_planted >= 10, f"only {n_planted} planted frames: the skate check is empty"
    print(f"    retarget {target.name}: {report}")
    return report


def k_world(target, k):
    """The leg ratio k is a pure ratio (both legs measured in the same space)."""
    return k


def _rt_run(ctx, source, target, **kw):
    """Retarget with the operator (headless: the two names), checking what it leaves."""
    bpy = ctx.bpy
    before = _counts(bpy)
    cons = _rt_constraints(bpy)
    res = bpy.ops.skeleton_fusion.retarget(source=source.name, target=target.name, **kw)
    assert res == {'FINISHED'}, res
    after = _counts(bpy)
    want = dict(before)
    want["actions"] += 1
    assert after == want, f"retarget left more than a new action: {before} -> {after}"
    assert _rt_constraints(bpy) == cons, "constraints were added"
    act = target.animation_data.action
    assert act.get("sf_retarget_source") == source.name
    return act


def _rt_keys_ok(ctx, target, act, frames, mapped):
    """Clean keys: every mapped bone has rotation keys on every frame."""
    compat = ctx.mod("operators.compat")
    import numpy as np
    paths = {}
    for fc in compat.action_fcurves(act, target):
        paths.setdefault(fc.data_path, []).append(fc)
        kf, kv = compat.read_keys(fc)
        assert np.isfinite(kv).all()
        _close(kf, frames, 1e-6, f"{fc.data_path} key frames")
    for n in mapped:
        base = f'pose.bones["{n}"]'
        assert any(p.startswith(base + ".rotation") for p in paths), f"{n} has no rotation keys"


def _rt_frames(source):
    import numpy as np
    f0, f1 = source.animation_data.action.frame_range
    return np.arange(int(f0), int(f1) + 1)


@scenario
def retarget_mixamo_apose(ctx):
    """A Mixamo-named A-pose character with odd bone rolls, rotated and scaled like an FBX
    import: limb directions follow, hands and feet, scaled root, nothing left behind, the
    character's own action intact; then FBX and BVH exports re-import with the same motion."""
    import numpy as np
    bpy = ctx.bpy
    src = _rt_source(ctx, "rt_mixamo_src")
    W = np.eye(4)
    W[:3, :3] = 0.01 * np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])   # Y-up cm, as FBX imports
    W[:3, 3] = (1.5, 0.5, 0.0)
    tgt = _rt_character(ctx, "MixamoGuy", "mixamo", matrix_world=W)
    user, h = _rt_user_action(ctx, tgt)
    act = _rt_run(ctx, src, tgt)
    B = ctx.mod("operators.bake")
    old = bpy.data.actions[user]
    assert B.action_hash(old, tgt) == h, "the character's own action changed"
    assert old in list(tgt["sf_previous_actions"]), "the old action is not kept alive"
    RT = ctx.mod("fusion.retarget")
    kind, m = RT.detect_map([b.name for b in tgt.data.bones])
    assert kind == "mixamo"
    frames = _rt_frames(src)
    _rt_keys_ok(ctx, tgt, act, frames, m)
    assert all(b not in m for b in tgt.data.bones.keys() if "ToeBase" in b)
    _rt_check(ctx, src, tgt, m, act, frames)
    _rt_export_round_trip(ctx, tgt, frames, list(m))


@scenario
def retarget_unreal_root_motion(ctx):
    """An Unreal-mannequin-named rig with a ground root bone: root motion on the root (on
    the ground, carrying the path), in place keeps the pelvis still."""
    import numpy as np
    bpy = ctx.bpy
    src = _rt_source(ctx, "rt_ue_src", motion="walk360", seed=22)
    tgt = _rt_character(ctx, "UEMannequin", "unreal", apose=10.0, scale=0.95, root=True)
    act = _rt_run(ctx, src, tgt, root_motion=True)
    RT = ctx.mod("fusion.retarget")
    kind, m = RT.detect_map([b.name for b in tgt.data.bones])
    assert kind == "unreal" and m.get("root") == "root"
    frames = _rt_frames(src)
    _rt_check(ctx, src, tgt, m, act, frames)
    root = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        root.append(tuple(tgt.matrix_world @ tgt.pose.bones["root"].head))
    root = np.array(root)
    _close(root[:, 2], np.zeros(len(frames)), 1e-5, "root bone on the ground")
    assert np.ptp(root[:, :2], axis=0).max() > 0.2, "the root bone does not carry the path"
    act2 = _rt_run(ctx, src, tgt, in_place=True)
    assert act2 != act and act.name in bpy.data.actions
    L = _rt_landmarks(ctx, tgt, m, frames)
    assert np.ptp(L.pts["pelvis"][:, :2], axis=0).max() < 1e-4, "in place still moves"


@scenario
def retarget_rigify(ctx):
    """A Rigify rig generated from the human metarig: the FK controls are keyed (limbs
    switched to FK), the deform bones follow the source; one undo step."""
    import numpy as np
    bpy = ctx.bpy
    src = _rt_source(ctx, "rt_rigify_src", motion="boxing", seed=23)
    rig = _rt_rigify(ctx)
    user, h = _rt_user_action(ctx, rig)
    bpy.ops.ed.undo_push(message="before retarget")
    before = _counts(bpy)
    act = _rt_run(ctx, src, rig)
    assert act.get("sf_retarget_rig") == "rigify"
    RT = ctx.mod("fusion.retarget")
    kind, fk = RT.detect_map([b.name for b in rig.data.bones])
    assert kind == "rigify" and "upper_arm_fk.L" in fk
    frames = _rt_frames(src)
    _rt_keys_ok(ctx, rig, act, frames, [b for b, s in fk.items() if s != "root"])
    # measured on the deform bones, i.e. what the mesh does
    deform = RT._apply_table(RT._RIGIFY_DEF, [b.name for b in rig.data.bones])
    _rt_check(ctx, src, rig, deform, act, frames, require_plants=True)
    B = ctx.mod("operators.bake")
    assert B.action_hash(bpy.data.actions[user], rig) == h
    bpy.ops.ed.undo_push(message="Retarget to Character")
    bpy.ops.ed.undo()
    assert _counts(bpy) == before, f"undo left {_counts(bpy)} (before: {before})"
    bpy.ops.ed.redo()
    assert _counts(bpy)["actions"] == before["actions"] + 1


def _rt_export_round_trip(ctx, ob, frames, bones, tol=1e-3):
    """FBX and BVH exports of ``ob``'s action re-import (Blender's importers) with every
    bone head within ``tol`` of the original over all frames."""
    import numpy as np
    bpy = ctx.bpy
    RTo = ctx.mod("operators.retarget")
    sc = bpy.context.scene

    def heads(o, names):
        out = np.zeros((len(frames), len(names), 3))
        for i, f in enumerate(frames):
            sc.frame_set(int(f))
            for k, n in enumerate(names):
                out[i, k] = tuple(o.matrix_world @ o.pose.bones[n].head)
        return out
    want = heads(ob, bones)
    errs = {}
    for fmt in ("FBX", "BVH"):
        path = str(ctx.work / f"rt_{ob.name}.{fmt.lower()}")
        state = (sc.frame_start, sc.frame_end, sc.render.fps, [o.name for o in bpy.context.selected_objects])
        res = bpy.ops.skeleton_fusion.export_motion(object=ob.name, filepath=path, format=fmt)
        assert res == {'FINISHED'}
        assert (sc.frame_start, sc.frame_end, sc.render.fps,
                [o.name for o in bpy.context.selected_objects]) == state, "export changed the scene"
        before = set(bpy.data.objects.keys())
        if fmt == "FBX":
            bpy.ops.import_scene.fbx(filepath=path, **RTo.FBX_IMPORT_SETTINGS)
        else:
            text = open(path).read()
            assert "Frames: %d" % len(frames) in text
            st = ob.skeleton_fusion
            fps = st.fps if st.is_take else sc.render.fps / sc.render.fps_base
            assert "Frame Time: %.6f" % (1.0 / fps) in text, "BVH not at the take's fps"
            bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0)
        new = [bpy.data.objects[n] for n in bpy.data.objects.keys() if n not in before]
        arm = [o for o in new if o.type == 'ARMATURE'][0]
        got = heads(arm, bones)
        e = np.linalg.norm(got - want, axis=-1)
        errs[fmt] = (float(np.median(e)), float(e.max()))
        acts = [o.animation_data.action for o in new if o.animation_data and o.animation_data.action]
        bpy.data.batch_remove(new + acts)
        assert e.max() < tol, \
            f"{fmt} round trip of {ob.name}: median {1000 * np.median(e):.3f} mm, max {1000 * e.max():.3f} mm"
    print(f"    export round trip {ob.name}: {errs}")
    return errs


@scenario
def export_round_trip_fused(ctx):
    """The fused armature (per-bone location keys) exported as FBX and BVH re-imports with
    every joint within 1 mm over all frames (was 95 mm median off through FBX)."""
    src = _rt_source(ctx, "rt_export_src", motion="boxing", frames=40, seed=24)
    _rt_export_round_trip(ctx, src, _rt_frames(src), [b.name for b in src.data.bones])


@scenario
def retarget_bone_map_ui(ctx):
    """Detect fills the panel's list; a JSON preset saves and loads; the panel draws;
    an edited map is what the retarget uses; a bad preset is a clear error."""
    import json
    bpy = ctx.bpy
    tgt = _rt_character(ctx, "MapGuy", "unreal")
    res = bpy.ops.skeleton_fusion.bone_map_detect(target=tgt.name)
    assert res == {'FINISHED'}
    st = tgt.skeleton_fusion_retarget
    assert len(st.bone_map) == len(tgt.data.bones) and st.rig_kind == "unreal"
    seg = {it.bone: it.segment for it in st.bone_map}
    assert seg["upperarm_l"] == "upper_arm_l" and seg["ball_l"] == "NONE"
    path = ctx.work / "map.json"
    assert bpy.ops.skeleton_fusion.bone_map_save(target=tgt.name, filepath=str(path)) == {'FINISHED'}
    d = json.loads(path.read_text())
    assert d["bones"]["calf_r"] == "shin_r"
    # edit: unmap the left hand, save, clear, load
    for it in st.bone_map:
        if it.bone == "hand_l":
            it.segment = 'NONE'
    bpy.ops.skeleton_fusion.bone_map_save(target=tgt.name, filepath=str(path))
    st.bone_map.clear()
    assert bpy.ops.skeleton_fusion.bone_map_load(target=tgt.name, filepath=str(path)) == {'FINISHED'}
    assert {it.bone: it.segment for it in st.bone_map}["hand_l"] == 'NONE'
    src = _rt_source(ctx, "rt_map_src", frames=20, seed=25)
    act = _rt_run(ctx, src, tgt)
    paths = {fc.data_path for fc in ctx.mod("operators.compat").action_fcurves(act, tgt)}
    assert not any('"hand_l"' in p for p in paths), "an unmapped bone got keys"
    assert any('"hand_r"' in p for p in paths)
    bad = ctx.work / "bad_map.json"
    bad.write_text('{"format": "skeleton-fusion-bone-map", "bones": {"nope": "hips"}}')
    try:
        bpy.ops.skeleton_fusion.bone_map_load(target=tgt.name, filepath=str(bad))
    except RuntimeError as e:
        assert "nope" in str(e) and str(bad) in str(e), e
    else:
        raise AssertionError("a preset naming missing bones loaded")
    # the panel draws for a character and for the fused take
    P = bpy.types.SKELETON_FUSION_PT_retarget
    for ob in (tgt, src):
        bpy.context.view_layer.objects.active = ob
        log = []
        P.draw(type("P", (), {"layout": _Layout(log)})(), bpy.context)
        assert any("export" in str(x).lower() for x in log)


@scenario
def retarget_batch(ctx):
    """tools/batch.py --retarget CHARACTER.blend --export fbx,bvh --report: per take a
    .blend with the character and its new action, FBX and BVH that re-import within 1 mm
    of the .blend, and a JSON report."""
    import contextlib
    import importlib.util
    import io
    import json
    import numpy as np
    bpy = ctx.bpy
    spec = importlib.util.spec_from_file_location("sf_batch_rt", ROOT / "tools" / "batch.py")
    batch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(batch)
    good = _sim(ctx, "rt_batch_take", frames=30, seed=26)
    # the character, saved alone in its own .blend
    tgt = _rt_character(ctx, "BatchGuy", "mixamo")
    char_blend = ctx.work / "character.blend"
    bpy.data.libraries.write(str(char_blend), {tgt}, fake_user=True)
    out = ctx.work / "rt_batch_out"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = batch.main([str(good), "--out", str(out), "--retarget", str(char_blend),
                           "--export", "fbx,bvh", "--report"])
    text = buf.getvalue()
    assert code == 0, text
    line = [l for l in text.splitlines() if l.startswith("OK")][0]
    name = line.split()[1]
    rep = json.loads((out / f"{name}.report.json").read_text())
    assert rep["retarget"]["character"] == "BatchGuy" and rep["retarget"]["rig"] == "mixamo"
    for ext in (".blend", ".fbx", ".bvh"):
        assert (out / f"{name}{ext}").is_file()
    # the .blend holds the retargeted character; its joints are what the exports must show
    bpy.ops.wm.open_mainfile(filepath=str(out / f"{name}.blend"))
    bpy = ctx.bpy
    ch = bpy.data.objects["BatchGuy"]
    assert ch.animation_data.action.get("sf_retarget_source")
    f0, f1 = ch.animation_data.action.frame_range
    frames = np.arange(int(f0), int(f1) + 1)
    RT = ctx.mod("fusion.retarget")
    _k, m = RT.detect_map([b.name for b in ch.data.bones])
    sc = bpy.context.scene
    want = []
    for f in frames:
        sc.frame_set(int(f))
        want.append([tuple(ch.matrix_world @ ch.pose.bones[n].head) for n in m])
    want = np.array(want)
    RTo = ctx.mod("operators.retarget")
    for ext in (".fbx", ".bvh"):
        before = set(bpy.data.objects.keys())
        if ext == ".fbx":
            bpy.ops.import_scene.fbx(filepath=str(out / f"{name}{ext}"), **RTo.FBX_IMPORT_SETTINGS)
        else:
            bpy.ops.import_anim.bvh(filepath=str(out / f"{name}{ext}"))
        arm = [bpy.data.objects[n] for n in bpy.data.objects.keys()
               if n not in before and bpy.data.objects[n].type == 'ARMATURE'][0]
        got = []
        for f in frames:
            sc.frame_set(int(f))
            got.append([tuple(arm.matrix_world @ arm.pose.bones[n].head) for n in m])
        e = np.linalg.norm(np.array(got) - want, axis=-1)
        assert e.max() < 1e-3, f"batch {ext}: max {1000 * e.max():.2f} mm"


@scenario
def batch_fused_export_round_trip(ctx):
    """tools/batch.py without a character: the fused take's FBX and BVH re-import with every
    joint within 1 mm of the saved .blend on every frame (the batch FBX used to be 95 mm off
    and the batch test only checked the file size)."""
    import contextlib
    import importlib.util
    import io
    import numpy as np
    bpy = ctx.bpy
    spec = importlib.util.spec_from_file_location("sf_batch_rt2", ROOT / "tools" / "batch.py")
    batch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(batch)
    good = _sim(ctx, "rt_batch_fused", frames=30, seed=27)     # 4 sensors, as fused_batch
    out = ctx.work / "rt_batch_fused_out"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = batch.main([str(good), "--out", str(out)])
    assert code == 0, buf.getvalue()
    name = [l for l in buf.getvalue().splitlines() if l.startswith("OK")][0].split()[1]
    bpy.ops.wm.open_mainfile(filepath=str(out / f"{name}.blend"))
    bpy = ctx.bpy
    ob = [o for o in bpy.data.objects if o.type == 'ARMATURE' and o.skeleton_fusion.is_take][0]
    names = [b.name for b in ob.data.bones]
    f0, f1 = ob.animation_data.action.frame_range
    frames = np.arange(int(f0), int(f1) + 1)
    sc = bpy.context.scene

    def heads(o):
        out_ = np.zeros((len(frames), len(names), 3))
        for i, f in enumerate(frames):
            sc.frame_set(int(f))
            for k, n in enumerate(names):
                out_[i, k] = tuple(o.matrix_world @ o.pose.bones[n].head)
        return out_
    want = heads(ob)
    RTo = ctx.mod("operators.retarget")
    for ext in (".fbx", ".bvh"):
        before = set(bpy.data.objects.keys())
        if ext == ".fbx":
            bpy.ops.import_scene.fbx(filepath=str(out / f"{name}{ext}"), **RTo.FBX_IMPORT_SETTINGS)
        else:
            text = (out / f"{name}{ext}").read_text()
            assert f"Frames: {len(frames)}" in text
            bpy.ops.import_anim.bvh(filepath=str(out / f"{name}{ext}"))
        arm = [bpy.data.objects[n] for n in bpy.data.objects.keys()
               if n not in before and bpy.data.objects[n].type == 'ARMATURE'][0]
        e = np.linalg.norm(heads(arm) - want, axis=-1)
        assert e.max() < 1e-3, f"batch {ext}: median {1000 * np.median(e):.3f} mm, max {1000 * e.max():.3f} mm"


@scenario
def retarget_bad_inputs(ctx):
    """Clear errors, and the file untouched: a missing target, a rig whose names match no
    scheme, a source without an action, an export without an action."""
    bpy = ctx.bpy
    src = _rt_source(ctx, "rt_bad_src", frames=10, seed=28)
    arm = bpy.data.armatures.new("Blob")
    blob = bpy.data.objects.new("Blob", arm)
    bpy.context.scene.collection.objects.link(blob)
    vl = bpy.context.view_layer
    prev = vl.objects.active
    vl.objects.active = blob
    bpy.ops.object.mode_set(mode='EDIT')
    for i in range(3):
        eb = arm.edit_bones.new(f"Bone.{i:03d}")
        eb.head, eb.tail = (0, 0, i * 0.3), (0, 0, i * 0.3 + 0.3)
    bpy.ops.object.mode_set(mode='OBJECT')
    vl.objects.active = prev
    cases = [(dict(source=src.name, target="NoSuchCharacter"), "no object named 'NoSuchCharacter'"),
             (dict(source=src.name, target="Blob"), "could not recognise the bone names"),
             (dict(source="Blob", target=src.name), "has no action to retarget"),
             (dict(source=src.name, target=src.name), "the same armature")]
    for kw, msg in cases:
        before = _counts(bpy)
        try:
            bpy.ops.skeleton_fusion.retarget(**kw)
        except RuntimeError as e:
            assert msg in str(e), f"{kw}: {e}"
        else:
            raise AssertionError(f"retarget {kw} did not fail")
        assert _counts(bpy) == before, f"a failed retarget changed the file: {kw}"
    try:
        bpy.ops.skeleton_fusion.export_motion(object="Blob", filepath=str(ctx.work / "x.fbx"))
    except RuntimeError as e:
        assert "has no action to export" in str(e), e
    else:
        raise AssertionError("an export without an action did not fail")
    assert not (ctx.work / "x.fbx").exists()


@scenario
def retarget_real_ntu(ctx):
    """Real Kinect v2 recordings (NTU RGB+D, held out: never used while developing the
    retarget) through the fused import, retargeted onto the Mixamo-named A-pose rig and
    onto an Unreal-named one: the same direction, hand/foot, path and skate checks."""
    files = sorted(NTU_DATA.glob("*.skeleton")) if NTU_DATA.is_dir() else []
    if not files:
        raise Skip(f"real NTU data {NTU_DATA} is absent")
    RT = ctx.mod("fusion.retarget")
    for i, p in enumerate(files):
        _top, src = _fused_import(ctx, [p])
        assert src.skeleton_fusion.joint_set == "kinect_v2"
        frames = _rt_frames(src)
        style = ("mixamo", "unreal")[i % 2]
        tgt = _rt_character(ctx, f"Ntu{i}", style, apose=35.0, scale=1.05, seed=31 + i)
        act = _rt_run(ctx, src, tgt)
        _k, m = RT.detect_map([b.name for b in tgt.data.bones])
        _rt_check(ctx, src, tgt, m, act, frames, expect_path=False)
