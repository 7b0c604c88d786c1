"""Blender scenarios of the fused import, Re-fuse, overrides and the Mocap panel.

Not a module of its own: ``scenarios.py`` executes this file in its namespace (so the
``scenario`` decorator, ``Ctx``, ``_counts``, ``_close``, ``_sample`` and ``Skip`` are the
harness's), and the scenarios run against the installed extension like the others.
"""


def _sim(ctx, name, motion="boxing", frames=60, sensors=4, seed=3, **kw):
    """A skeleton-only simulated take (fast: no depth/colour), with registered sensors."""
    out = ctx.work / name
    sim = ctx.mod("fusion.sim")
    sim.simulate(out, motion, sensors=sensors, frames=frames, seed=seed, depth=False,
                 color=False, extrinsics=True, force=True, **kw)
    return out / "take.json"


def _fused_import(ctx, paths, **kw):
    bpy = ctx.bpy
    top = _import(ctx, paths, operator="multikinect_fused", label="fused import", **kw)
    ob = bpy.data.objects[top["sf_fused"]]
    assert ob.type == 'ARMATURE' and ob.name in top.objects
    return top, ob


def _entry(ctx, ob):
    """The cached fusion baked on ``ob`` (by its fusion hash)."""
    entry = ctx.mod("operators.session").cached(ob)
    assert entry is not None, f"{ob.name}: its fusion {ob.get('sf_fusion_hash')} is not cached"
    return entry


def _expected_targets(ctx, ob, result):
    """The engine's positions through the documented world conversion (with this
    armature's floor shift), gaps filled: what the bone heads must show."""
    import numpy as np
    A = ctx.mod("fusion.armature")
    b = A.bake(result.positions, result.joint_set,
               lengths=np.asarray(ob["sf_lengths"]), world=np.asarray(ob["sf_world"]).reshape(4, 4))
    return b


def _heads(ctx, ob, frames):
    import numpy as np
    bpy = ctx.bpy
    names = list(ob["sf_joint_names"])
    out = np.zeros((len(frames), len(names), 3))
    for i, f in enumerate(frames):
        bpy.context.scene.frame_set(int(f))
        for j, n in enumerate(names):
            out[i, j] = tuple(ob.matrix_world @ ob.pose.bones[n].head)
    return out


def _keys(ctx, ob):
    """{(data_path, index): (frames, values)} of the armature's action."""
    compat = ctx.mod("operators.compat")
    act = ob.animation_data.action
    return {(f.data_path, f.array_index): compat.read_keys(f)
            for f in compat.action_fcurves(act, ob)}


def _check_fused(ctx, top, ob, take_name, n_sensors, first=True):
    """Bones of the joint set, one action named after the take with keys on every frame,
    heads on the engine's positions (after the documented world conversion) within 1 mm,
    raw skeletons hidden, one camera object per sensor."""
    import numpy as np
    bpy = ctx.bpy
    R = np.array(KINECT_TO_BLENDER)
    res = _entry(ctx, ob)["result"]
    js = res.joint_set
    T = res.n_frames
    assert [b.name for b in ob.data.bones] and set(b.name for b in ob.data.bones) == set(js.names)
    act = ob.animation_data.action
    assert act.name.startswith(take_name), f"action {act.name!r} not named after {take_name!r}"
    assert act.get("sf_owner") == "skeleton_fusion"
    keys = _keys(ctx, ob)
    frames = ob.skeleton_fusion.frame_start + np.arange(T)
    for n in js.names:
        for k in range(4):
            kf, kv = keys[(f'pose.bones["{n}"].rotation_quaternion', k)]
            _close(kf, frames, 0, f"{n} rotation key frames (every frame)")
            assert np.isfinite(kv).all()
    root = js.names[0]
    for k in range(3):
        _close(keys[(f'pose.bones["{root}"].location', k)][0], frames, 0, "root location keys")
    # world conversion: the armature's world matrix is the documented rotation + floor shift
    W = np.asarray(ob["sf_world"]).reshape(4, 4)
    _close(W[:3, :3], R, 1e-12, "world rotation (Kinect y-up -> Blender z-up)")
    _close(W[:2, 3], [0.0, 0.0], 0, "world shift is vertical only")
    # bone heads vs the engine's fused positions, at a spread of frames
    pick = np.unique(np.linspace(0, T - 1, 7).astype(int))
    heads = _heads(ctx, ob, frames[pick])
    want = res.positions[pick] @ R.T + W[:3, 3]
    ok = np.isfinite(want).all(axis=-1)
    assert ok.mean() > 0.8, f"only {ok.mean():.0%} of the joints fused"
    _close(heads[ok], want[ok], 1e-3, "pose-bone heads vs the engine's fused joints (m)")
    # feet on the floor: the low percentile of the foot heights is z = 0
    feet = [js.named("foot_l"), js.named("foot_r")]
    fz = (res.positions[:, feet] @ R.T + W[:3, 3])[..., 2]
    # (a Re-fuse keeps the first import's floor, so the actor does not jump)
    assert abs(np.nanpercentile(fz, 2.0)) < (1e-6 if first else 0.1), np.nanpercentile(fz, 2.0)
    # sign-continuous quaternions
    q = np.stack([keys[(f'pose.bones["{n}"].rotation_quaternion', k)][1]
                  for n in js.names for k in range(4)]).reshape(len(js), 4, T)
    assert (np.einsum("jkt,jkt->jt", q[:, :, 1:], q[:, :, :-1]) >= -1e-6).all(), "q sign flips"
    # the sensors as cameras, the raw skeletons hidden
    cams = [o for o in top.all_objects if o.type == 'CAMERA']
    assert len(cams) == n_sensors, f"{len(cams)} sensor cameras for {n_sensors} sensors"
    raw = [o for o in top.all_objects if o.get("sf_role") == "joint"]
    if raw:
        assert all(o.hide_get() for o in raw), "raw skeleton joints are not hidden"
    return res


@scenario
def fused_import_sim(ctx):
    """A simulated 4-sensor take through File > Import: armature, action, sensors."""
    bpy = ctx.bpy
    take_json = _sim(ctx, "fused_sim")
    top, ob = _fused_import(ctx, [take_json])
    res = _check_fused(ctx, top, ob, top.name.split(".")[0], 4)
    # the registration placed each sensor camera: its world position is the engine's
    import numpy as np
    R = np.array(KINECT_TO_BLENDER)
    W = np.asarray(ob["sf_world"]).reshape(4, 4)
    bpy.context.view_layer.update()
    for c, name in enumerate(res.sensor_names):
        cam = [o for o in top.all_objects if o.type == 'CAMERA' and o.name.startswith(name)][0]
        want = R @ res.world_from_camera[c][:3, 3] + W[:3, 3]
        _close(np.array(cam.matrix_world.translation), want, 1e-4, f"sensor {name} position")
    # switches on the timeline, bones coloured by source
    marks = [m for m in bpy.context.scene.timeline_markers if m.name.startswith("SF:")]
    assert marks, "no sensor-switch markers"
    bpy.context.scene.frame_set(ob.skeleton_fusion.frame_start + 5)
    B = ctx.mod("operators.bake")
    src = B.source_at(ob, bpy.context.scene.frame_current)
    for j, n in enumerate(ob["sf_joint_names"]):
        assert ob.pose.bones[n].color.palette == B.palette_for(int(src[j])), n


@scenario
def fused_import_sample_take(ctx):
    """The calibrated sample take (tools/make_sample.py) (kinect_v1, 3 sensors) fuses and bakes."""
    take_json, _ = _sample(ctx, "fused_sample", frames=30, cameras=3)
    top, ob = _fused_import(ctx, [take_json])
    _check_fused(ctx, top, ob, "fused_sample", 3)


@scenario
def fused_import_ntu(ctx):
    """A real NTU RGB+D file (Kinect v2, one camera) through the fused import."""
    p = NTU_DATA / "S001C001P001R001A011.skeleton"
    if not p.is_file():
        raise Skip(f"real NTU data {p} is absent")
    top, ob = _fused_import(ctx, [p])
    _check_fused(ctx, top, ob, top.name.split(".")[0], 1)


@scenario
def fused_import_azure(ctx):
    """An Azure Kinect body-tracking JSON (written from the simulator's truth in the SDK's
    own units and axes: mm, y down) through the fused import."""
    import json
    import numpy as np
    js = ctx.mod("fusion.joints").AZURE_KINECT
    T, J = 20, len(js)
    rng = np.random.default_rng(0)
    rig = ctx.mod("fusion.armature").build_rig(js, np.array([0.0] + [0.12] * (J - 1)))
    # T-pose in camera space: Blender rest -> Kinect axes, 2.5 m in front of the device
    kin = rig.heads @ np.array(KINECT_TO_BLENDER) + [0.0, -0.9, 2.5]
    frames = []
    for t in range(T):
        p = kin + rng.normal(scale=0.003, size=kin.shape)
        sdk = np.stack([-p[:, 0], -p[:, 1], p[:, 2]], axis=1) * 1000.0   # x right, y down, mm
        frames.append({"timestamp_usec": 1_000_000 + t * 33_333, "frame_id": t,
                       "bodies": [{"body_id": 1, "joint_positions": sdk.tolist(),
                                   "joint_confidences": [2] * J}]})
    path = ctx.work / "azure" / "device0.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"frames": frames}))
    try:
        top, ob = _fused_import(ctx, [path])
    except AssertionError:
        take = ctx.mod("fusion.readers").load_take([str(path)])   # reader's message, if any
        raise
    _check_fused(ctx, top, ob, top.name.split(".")[0], 1)
    assert ob.skeleton_fusion.joint_set == "azure_kinect"


def _changed_frames(a, b, atol=1e-7):
    import numpy as np
    return set(np.nonzero(np.abs(a - b).reshape(a.shape[0], -1).max(axis=1) > atol)[0].tolist())


def _key_matrix(ctx, ob):
    """(T, bones, 7): every bone's quaternion and location keys (zeros where unkeyed)."""
    import numpy as np
    keys = _keys(ctx, ob)
    names = list(ob["sf_joint_names"])
    T = len(keys[(f'pose.bones["{names[0]}"].rotation_quaternion', 0)][1])
    out = np.zeros((T, len(names), 7))
    for j, n in enumerate(names):
        for k in range(4):
            out[:, j, k] = keys[(f'pose.bones["{n}"].rotation_quaternion', k)][1]
        for k in range(3):
            kv = keys.get((f'pose.bones["{n}"].location', k))
            if kv is not None and len(kv[1]):
                out[:, j, 4 + k] = kv[1]
    return out


def _changed_keys(k0, k1, atol=1e-5):
    """Frames whose baked pose differs (q and -q are the same rotation)."""
    import numpy as np
    dq = np.minimum(np.abs(k0[..., :4] - k1[..., :4]).max(-1),
                    np.abs(k0[..., :4] + k1[..., :4]).max(-1))
    dl = np.abs(k0[..., 4:] - k1[..., 4:]).max(-1)
    return set(np.nonzero(np.maximum(dq, dl).max(axis=1) > atol)[0].tolist())


def _assert_changes_match(k0, k1, t0, t1, what):
    """Keys change on exactly the frames whose fused joints changed: nowhere else (any
    change at all in the targets), and everywhere they changed by more than 0.1 mm."""
    got = _changed_keys(k0, k1)
    loose = _changed_frames(t0, t1, 1e-9)
    strict = _changed_frames(t0, t1, 1e-4)
    assert strict, f"{what}: no frame changed, the test take is too easy"
    assert got <= loose, f"{what}: keys changed on frames the fusion did not: {sorted(got - loose)}"
    assert strict <= got, f"{what}: fused joints changed but keys did not: {sorted(strict - got)}"
    return got


@scenario
def fused_refuse_changes_exactly(ctx):
    """Re-fuse with other sigma/rho, then with an override: the engine's own refuse gives the
    same positions, and the keys change on exactly the frames whose fused joints changed."""
    import numpy as np
    bpy = ctx.bpy
    take_json = _sim(ctx, "fused_refuse", frames=90, seed=2)
    # the paper method: its changes stay on the frames they concern (the robust method's
    # bone lengths and filter spread a change over the take by design)
    top, ob = _fused_import(ctx, [take_json], method="paper")
    s = ob.skeleton_fusion
    eng = ctx.mod("fusion.engine")
    P = ctx.mod("fusion.params")
    res0 = _entry(ctx, ob)["result"]
    keys0 = _key_matrix(ctx, ob)
    tgt0 = _expected_targets(ctx, ob, res0).targets
    # 1. sigma / rho
    s.sigma, s.rho = 1.05, 1.1
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    res1 = _entry(ctx, ob)["result"]
    direct = eng.refuse(res0, P.FusionParams(method="paper", sigma=1.05, rho=1.1))
    _close(np.nan_to_num(res1.positions, nan=9.0), np.nan_to_num(direct.positions, nan=9.0),
           1e-12, "Re-fuse vs the engine's refuse (sigma/rho)")
    keys1 = _key_matrix(ctx, ob)
    tgt1 = _expected_targets(ctx, ob, res1).targets
    _assert_changes_match(keys0, keys1, tgt0, tgt1, "sigma/rho")
    assert ob.animation_data.action.get("sf_owner") == "skeleton_fusion"
    assert len([a for a in bpy.data.actions if a.get("sf_take") == s.take_name]) == 1, \
        "an unedited own action must be replaced, not duplicated"
    # 2. an override forcing one sensor on frames 20-29 (scene frames 21-30)
    forced = res1.sensor_names[2]
    O = ctx.mod("operators.overrides")
    O.add_rule(ob, s.frame_start + 20, s.frame_start + 29, forced, "force")
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    res2 = _entry(ctx, ob)["result"]
    k = res2.sensor_names.index(forced)
    seen = np.isfinite(res2.evidence.positions[k, 20:30]).all(axis=-1) if hasattr(
        res2.evidence, "positions") else np.ones((10, len(res2.joint_set)), bool)
    assert (res2.source[20:30][seen] == k).all(), "the override did not force the sensor"
    direct = eng.refuse(res0, P.FusionParams(method="paper", sigma=1.05, rho=1.1, overrides=(
        P.Override(20, 29, forced, "force"),)))
    _close(np.nan_to_num(res2.positions, nan=9.0), np.nan_to_num(direct.positions, nan=9.0),
           1e-12, "Re-fuse vs the engine's refuse (override)")
    keys2 = _key_matrix(ctx, ob)
    tgt2 = _expected_targets(ctx, ob, res2).targets
    got = _assert_changes_match(keys1, keys2, tgt1, tgt2, "override")
    assert min(got) >= 20, f"frames before the rule changed: {sorted(got)[:5]}"
    # bake still matches the engine
    _check_fused(ctx, top, ob, s.take_name, 4, first=False)


@scenario
def fused_overrides_survive_reload(ctx):
    """Rules added with the operator are saved in the .blend, come back after reopening it,
    and apply on the next Re-fuse; without the evidence cache Re-fuse reads the files."""
    import numpy as np
    bpy = ctx.bpy
    take_json = _sim(ctx, "fused_reload", frames=40, seed=4)
    top, ob = _fused_import(ctx, [take_json])
    name = ob.name
    bpy.context.scene.frame_set(ob.skeleton_fusion.frame_start + 7)
    sensor = ob.skeleton_fusion.sensors[1].name
    O = ctx.mod("operators.overrides")
    O.select_bones(ob, [ob["sf_joint_names"][5], ob["sf_joint_names"][6]])
    assert O.selected_bones(ob) == [ob["sf_joint_names"][5], ob["sf_joint_names"][6]]
    assert bpy.ops.skeleton_fusion.override_add(range='FRAME', sensor=sensor,
                                                mode='force') == {'FINISHED'}
    ob.skeleton_fusion.overrides[0].last = ob.skeleton_fusion.frame_start + 12
    path = ctx.work / "fused_reload.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    ob = bpy.data.objects[name]
    s = ob.skeleton_fusion
    assert s.is_take and len(s.overrides) == 1
    r = s.overrides[0]
    assert (r.first, r.last, r.sensor, r.mode, r.scope) == (s.frame_start + 7, s.frame_start + 12,
                                                           sensor, "force", "LIST"), r
    # the evidence cache is Python state: drop it to act like a fresh Blender session
    ctx.mod("operators.session").CACHE.clear()
    bpy.context.view_layer.objects.active = ob
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    assert "files" in s.last_fuse, s.last_fuse
    res = _entry(ctx, ob)["result"]
    k = res.sensor_names.index(sensor)
    j5, j6 = 5, 6
    assert (res.source[7:13, [j5, j6]] == k).all(), res.source[7:13, [j5, j6]]
    # and now from the cache, fast
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    assert "cached" in s.last_fuse, s.last_fuse


@scenario
def fused_failed_and_cancelled_untouched(ctx):
    """A corrupt take, a cancelled fusion and a failure while writing the scene all leave
    bpy.data (datablock counts) and the scene's frame range as they were."""
    bpy = ctx.bpy
    IF = ctx.mod("operators.import_fused")
    errors = ctx.mod("fusion.errors")
    take_json = _sim(ctx, "fused_cancel", frames=40, seed=5)
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = 3, 77
    before = _counts(bpy), (sc.frame_start, sc.frame_end), len(sc.timeline_markers)
    # corrupt: a joint name the joint set does not have
    bad = _sim(ctx, "fused_corrupt", frames=10, seed=6)
    csv = bad.parent / "cam2" / "skeleton.csv"
    csv.write_text(csv.read_text().replace(",HandLeft,", ",Hand_Left,", 1))
    try:     # background Blender turns the operator's error report into RuntimeError
        res = bpy.ops.import_scene.multikinect_fused(filepath=str(bad))
    except RuntimeError as e:
        assert "Hand_Left" in str(e) and "skeleton.csv" in str(e), e
    else:
        assert res == {'CANCELLED'}, res
    now = _counts(bpy), (sc.frame_start, sc.frame_end), len(sc.timeline_markers)
    assert now == before, f"corrupt take changed the file: {before} -> {now}"
    # cancelled: the engine's cancel callback says stop after a few frames
    calls = {"n": 0}

    def cancel():
        calls["n"] += 1
        return calls["n"] > 5
    params = ctx.mod("fusion.params").FusionParams()
    try:
        IF.import_take(bpy.context, [str(take_json)], params=params, cancel=cancel)
    except errors.Cancelled:
        pass
    else:
        raise AssertionError("cancel() was never honoured")
    now = _counts(bpy), (sc.frame_start, sc.frame_end), len(sc.timeline_markers)
    assert now == before, f"cancelled import changed the file: {before} -> {now}"

    # a failure midway through writing the scene (raised from the progress callback)
    class Boom(Exception):
        pass

    def progress(step):
        if step == 30:
            raise Boom()
    try:
        IF.import_take(bpy.context, [str(take_json)], params=params, progress=progress)
    except Boom:
        pass
    else:
        raise AssertionError("the injected failure did not propagate")
    now = _counts(bpy), (sc.frame_start, sc.frame_end), len(sc.timeline_markers)
    assert now == before, f"failed import left: {before} -> {now}"


@scenario
def fused_user_action_untouched(ctx):
    """Re-fuse never modifies an action the user made or edited: it bakes a new one."""
    import numpy as np
    bpy = ctx.bpy
    compat = ctx.mod("operators.compat")
    take_json = _sim(ctx, "fused_user", frames=30, seed=7)
    top, ob = _fused_import(ctx, [take_json])
    own = ob.animation_data.action
    # 1. the user edits the add-on's action: a Re-fuse must not overwrite the edit
    fc = [f for f in compat.action_fcurves(own, ob) if f.data_path.endswith("rotation_quaternion")][0]
    fc.keyframe_points[3].co[1] += 0.25
    fc.update()
    edited = compat.read_keys(fc)[1].copy()
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    assert ob.animation_data.action != own, "the edited action was re-baked in place"
    _close(compat.read_keys(fc)[1], edited, 0, "the user's edit")
    assert own.name in bpy.data.actions
    # 2. the user's own action, assigned to the armature
    user = bpy.data.actions.new("MyHandmadeAction")
    compat.assign_action(ob, user)
    ufc = compat.fcurve(user, ob, 'pose.bones["%s"].location' % ob["sf_joint_names"][0], 2)
    compat.write_keys(ufc, [1, 10], [0.0, 1.0])
    snap = (compat.read_keys(ufc), dict(user.items()), user.name)
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    assert ob.animation_data.action != user
    assert "MyHandmadeAction" in bpy.data.actions
    after = (compat.read_keys(ufc), dict(user.items()), user.name)
    _close(after[0][0], snap[0][0], 0, "user action key frames")
    _close(after[0][1], snap[0][1], 0, "user action values")
    assert after[1] == snap[1] and after[2] == snap[2], "user action's properties changed"
    assert user.users >= 1, "the user's action would be lost on save"


@scenario
def fused_undo_restores_scene(ctx):
    """Undo after a fused import restores bpy.data; redo brings the take back. Headless
    Blender pushes no undo steps by itself, so the steps the UI pushes around an operator
    with the UNDO option are pushed here (as in scenarios.undo_restores_scene)."""
    bpy = ctx.bpy
    assert {'REGISTER', 'UNDO'} <= bpy.types.IMPORT_SCENE_OT_multikinect_fused.bl_options
    take_json = _sim(ctx, "fused_undo", frames=20, seed=8)
    bpy.ops.ed.undo_push(message="before import")
    before = _counts(bpy)
    top, ob = _fused_import(ctx, [take_json])
    name = top.name
    bpy.ops.ed.undo_push(message="Import Multi-Kinect Take")
    after = _counts(bpy)
    assert after["armatures"] == before["armatures"] + 1
    bpy.ops.ed.undo()
    assert _counts(bpy) == before, f"undo left {_counts(bpy)} (before: {before})"
    assert bpy.data.collections.get(name) is None
    bpy.ops.ed.redo()
    assert _counts(bpy) == after and bpy.data.collections.get(name) is not None


class _Layout:
    """Stands in for a UILayout: accepts every call, checks the properties it is given."""

    def __init__(self, log):
        self.log = log

    def __getattr__(self, name):
        def call(*args, **kw):
            if name in ("prop",) and len(args) >= 2:
                data, attr = args[0], args[1]
                assert attr in data.bl_rna.properties, f"panel draws unknown property {attr}"
                self.log.append(attr)
            if name == "label":
                self.log.append("label:" + str(kw.get("text", args[0] if args else "")))
            if name in ("operator",):
                idname = args[0]
                mod, op = idname.split(".")
                assert hasattr(getattr(ctx_bpy().ops, mod), op), f"unknown operator {idname}"
                return _Props()
            return _Layout(self.log)
        return call

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)


class _Props:
    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)


def ctx_bpy():
    import bpy
    return bpy


@scenario
def fused_panel_draws(ctx):
    """Every Mocap panel draws (against a stand-in layout) with a fused take active, and
    every property has a tooltip; lengths carry units."""
    bpy = ctx.bpy
    take_json = _sim(ctx, "fused_panel", frames=20, seed=9)
    top, ob = _fused_import(ctx, [take_json])
    panel = ctx.mod("ui.panel")
    ob.data.bones.active = ob.data.bones[0]
    for show_all in (False, True):
        ob.skeleton_fusion.show_all_terms = show_all
        for cls in panel.classes:
            assert cls.bl_category == "Mocap" and cls.bl_space_type == 'VIEW_3D'
            assert cls.poll(bpy.context)
            import types
            log = []
            cls.draw(types.SimpleNamespace(layout=_Layout(log)), bpy.context)
            if cls.bl_idname == "SKELETON_FUSION_PT_params":
                assert {"sigma", "rho", "preset", "occlusion_tol_m"} <= set(log), log
            if cls.bl_idname == "SKELETON_FUSION_PT_frame":
                # each sensor's gating state at the current frame, with the reason
                rows = [x for x in log if x.startswith("label:cam") and ": " in x]
                assert "label:Sensors at this frame:" in log, log
                assert len(rows) == len(ob["sf_sensors"]), rows
                assert all("(" in r and ("candidate" in r or "not used" in r) for r in rows)
            if cls.bl_idname == "SKELETON_FUSION_PT_registration":
                # each sensor's registration state (this take has extrinsics: every sensor
                # is placed by them, none is the reference of a fit)
                rows = [x for x in log if x.startswith("label:cam") and ": " in x]
                assert len(rows) == len(ob["sf_sensors"]), rows
                assert all(r.split(": ")[1] in ("reference", "registered", "refused",
                                                "unreachable") for r in rows), rows
    props = ctx.mod("ui.props")
    for cls in props.classes:
        for pr in cls.bl_rna.properties:
            if pr.identifier in ("rna_type", "name"):
                continue
            assert pr.description, f"{cls.__name__}.{pr.identifier} has no tooltip"
            if pr.identifier.endswith("_m"):
                assert pr.subtype == 'DISTANCE', f"{pr.identifier} has no length unit"
    IF = ctx.mod("operators.import_fused")
    op = bpy.ops.import_scene.multikinect_fused.get_rna_type()
    own = set(IF.IMPORT_SCENE_OT_multikinect_fused.__annotations__) - {
        "filter_glob", "files", "directory"}
    assert {"method", "sigma", "rho", "sensors", "joint_set", "up_axis", "scale"} <= own
    for name in own:
        assert op.properties[name].description, f"import option {name} has no tooltip"
    assert op.properties["spacing"].subtype == 'DISTANCE'
    for ocls in (ctx.mod("operators.refuse").classes + ctx.mod("operators.overrides").classes):
        m, o = ocls.bl_idname.split(".")
        rna = getattr(getattr(bpy.ops, m), o).get_rna_type()
        for name in getattr(ocls, "__annotations__", {}):
            assert rna.properties[name].description, f"{ocls.__name__}.{name}"


@scenario
def fused_batch(ctx):
    """tools/batch.py with the installed add-on: .blend, BVH and FBX per good take, a FAIL
    line and exit status 1 for a bad one; the BVH re-imports with every joint and frame."""
    import io
    import contextlib
    import importlib.util
    bpy = ctx.bpy
    spec = importlib.util.spec_from_file_location("sf_batch", ROOT / "tools" / "batch.py")
    batch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(batch)
    good = _sim(ctx, "fused_batch_take", frames=30, seed=11)
    bad = ctx.work / "fused_batch_bad" / "take.json"
    bad.parent.mkdir(parents=True, exist_ok=True)
    bad.write_text('{"format": "multi-kinect-take", "version": 1}')
    out = ctx.work / "fused_batch_out"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = batch.main([str(good), str(bad), "--out", str(out)])
    text = buf.getvalue()
    assert code == 1, f"exit {code} with a failed take:\n{text}"
    lines = [l for l in text.splitlines() if l.startswith(("OK", "FAIL"))]
    assert len(lines) == 2 and lines[0].startswith("OK") and lines[1].startswith("FAIL"), text
    assert str(bad) in lines[1], lines[1]
    name = lines[0].split()[1]
    for ext in (".blend", ".bvh", ".fbx"):
        f = out / f"{name}{ext}"
        assert f.is_file() and f.stat().st_size > 1000, f
    # Blender's own BVH importer reads the export back: same joints, same frame count
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    bpy.ops.import_anim.bvh(filepath=str(out / f"{name}.bvh"))
    arm = [o for o in bpy.data.objects if o.type == 'ARMATURE'][0]
    js = ctx.mod("fusion.joints").KINECT_V1
    assert set(b.name for b in arm.data.bones) == set(js.names)
    assert batch.main([str(good), "--out", str(out)]) == 0
    # the registration mode reaches the import
    assert batch.main([str(good), "--out", str(out), "--registration", "frame"]) == 0
    ob = bpy.context.view_layer.objects.active
    assert ob.skeleton_fusion.registration == "frame"


@scenario
def fused_raw_only_option(ctx):
    """The import's 'Raw Skeletons Only' option runs the raw importer: no armature."""
    bpy = ctx.bpy
    take_json = _sim(ctx, "fused_rawonly", frames=10, seed=12)
    before = _counts(bpy)
    res = bpy.ops.import_scene.multikinect_fused(filepath=str(take_json), raw_only=True)
    assert res == {'FINISHED'}, res
    after = _counts(bpy)
    assert after["armatures"] == before["armatures"] and after["objects"] > before["objects"]


def O_none_selected(curves):
    import numpy as np
    for fc in curves:
        sel = np.zeros(len(fc.keyframe_points), dtype=bool)
        fc.keyframe_points.foreach_get("select_control_point", sel)
        if sel.any():
            return False
    return True


@scenario
def fused_sensor_toggle_and_key_range(ctx):
    """Unticking a sensor in the panel's list leaves it out of the next Re-fuse; the
    'selected keys' button makes a rule spanning the selected keyframes; an exclude rule keeps
    its sensor out of those frames."""
    import numpy as np
    bpy = ctx.bpy
    compat = ctx.mod("operators.compat")
    take_json = _sim(ctx, "fused_toggle", frames=40, seed=13)
    top, ob = _fused_import(ctx, [take_json])
    s = ob.skeleton_fusion
    off = s.sensors[3].name
    s.sensors[3].use = False
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    res = _entry(ctx, ob)["result"]
    assert off not in res.sensor_names and len(res.sensor_names) == 3, res.sensor_names
    _check_fused(ctx, top, ob, s.take_name, 4, first=False)
    s.sensors[3].use = True
    # a fresh bake selects no key; select the keys of frames 11..16 on a few curves
    curves = compat.action_fcurves(ob.animation_data.action, ob)
    assert O_none_selected(curves), "baked keys come selected"
    for fc in curves[:6]:
        n = len(fc.keyframe_points)
        co = np.empty(2 * n, np.float32)
        fc.keyframe_points.foreach_get("co", co)
        sel = (co[0::2] >= 11) & (co[0::2] <= 16)
        fc.keyframe_points.foreach_set("select_control_point", sel)
    O = ctx.mod("operators.overrides")
    assert O.selected_key_range(ob) == (11, 16), O.selected_key_range(ob)
    O.select_bones(ob, [])
    ex = s.sensors[0].name
    assert bpy.ops.skeleton_fusion.override_add(range='KEYS', sensor=ex,
                                                mode='exclude') == {'FINISHED'}
    r = s.overrides[-1]
    assert (r.first, r.last, r.scope, r.mode) == (11, 16, 'ALL', 'exclude'), (r.first, r.last)
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    res = _entry(ctx, ob)["result"]
    k = res.sensor_names.index(ex)
    t0, t1 = 11 - s.frame_start, 16 - s.frame_start
    assert not (res.source[t0:t1 + 1] == k).any(), "excluded sensor still chosen"
    assert bpy.ops.skeleton_fusion.override_remove() == {'FINISHED'} and not len(s.overrides)


@scenario
def fused_worker_thread_and_cancel(ctx):
    """The modal import's worker thread (what runs while the UI shows progress; headless
    Blender cannot run the modal loop itself): it fuses without touching bpy, reports
    progress, and Esc (cancel_flag) stops it with nothing written to the file."""
    import time as _t
    bpy = ctx.bpy
    IF = ctx.mod("operators.import_fused")
    take_json = _sim(ctx, "fused_worker", frames=60, seed=14)
    before = _counts(bpy)
    w = IF._Worker([str(take_json)], ctx.mod("fusion.params").FusionParams(), "AUTO")
    w.start()
    w.join(120)
    assert not w.is_alive() and w.error is None and not w.cancelled, w.error
    assert w.result is not None and w.result.n_frames > 50 and w.fraction == 1.0
    assert _counts(bpy) == before, "the worker wrote to bpy.data"
    # cancelled right away: the engine's cancel() is polled every frame
    w = IF._Worker([str(take_json)], ctx.mod("fusion.params").FusionParams(), "AUTO")
    w.cancel_flag = True
    w.start()
    w.join(120)
    assert w.cancelled and w.result is None, (w.cancelled, w.error)
    # a joint-set mismatch is an error message, not an exception in the thread
    w = IF._Worker([str(take_json)], ctx.mod("fusion.params").FusionParams(), "azure_kinect")
    w.start()
    w.join(120)
    assert w.error and "azure_kinect" in w.error, w.error
    assert _counts(bpy) == before


@scenario
def params_spec_in_blender(ctx):
    """Every parameter of fusion.params.SPEC is a property of the take settings (default,
    tooltip, range) and round-trips: settings -> FusionParams -> settings, exactly; the import
    dialog has every ``on_import`` one; the panel draws every parameter."""
    import dataclasses
    import types
    import numpy as np
    bpy = ctx.bpy
    P = ctx.mod("fusion.params")
    S = ctx.mod("operators.session")
    IF = ctx.mod("operators.import_fused")
    take_json = _sim(ctx, "params_spec", frames=20, seed=21)
    _top, ob = _fused_import(ctx, [take_json])
    s = ob.skeleton_fusion
    rna = s.bl_rna.properties
    for p in P.SPEC:
        assert p.name in rna, f"no Blender property for parameter {p.name}"
        pr = rna[p.name]
        assert pr.description == p.description and pr.name == p.label, p.name
        if p.type is float:
            assert np.float32(pr.default) == np.float32(p.default), p.name
        elif p.type is str:
            assert pr.default == p.default and {i.identifier for i in pr.enum_items} == set(
                p.choice_ids), p.name
        else:
            assert pr.default == p.default, p.name
        if p.min is not None:
            assert pr.hard_min == p.min, p.name
    op = bpy.ops.import_scene.multikinect_fused.get_rna_type()
    for p in P.SPEC:
        if p.on_import:
            assert p.name in op.properties, f"import option {p.name} missing"
    # the import stored exactly the parameters it fused with
    assert S.params_from_settings(s) == S.cached(ob)["result"].params == P.FusionParams()
    # settings -> params: every parameter changed in the panel arrives, exactly
    other = {}
    for p in P.SPEC:
        if p.type is bool:
            v = not p.default
        elif p.choices:
            v = next(c for c in p.choice_ids if c != p.default)
        elif p.type is int:
            v = p.default + 1
        else:
            v = p.default + 0.25 if p.max is None or p.default + 0.25 <= p.max else p.default - 0.25
        other[p.name] = v
        setattr(s, p.name, v)
    got = S.params_from_settings(s)
    for p in P.SPEC:
        assert getattr(got, p.name) == (np.float32(other[p.name]) if p.type is float
                                        else other[p.name]), p.name
    # params -> settings -> params, exactly (floats come back as the doubles they were)
    want = P.FusionParams(**other)
    res = dataclasses.replace(S.cached(ob)["result"], params=want)
    S.write_settings(ob, S.cached(ob)["take"], res, json.loads(s.source), s.frame_start)
    assert S.params_from_settings(s) == want
    # the panel draws every parameter (main box + Advanced)
    panel = ctx.mod("ui.panel")
    log = []
    for cls in (panel.SKELETON_FUSION_PT_params, panel.SKELETON_FUSION_PT_params_advanced):
        cls.draw(types.SimpleNamespace(layout=_Layout(log)), bpy.context)
    missing = [p.name for p in P.SPEC if p.name not in log]
    assert not missing, missing
    assert IF.IMPORT_PARAMS


@scenario
def params_preset_applies(ctx):
    """Choosing a preset in the panel sets every parameter (but the method) to the preset's
    values, and Re-fuse then uses them exactly; a bad value is a clean error."""
    bpy = ctx.bpy
    P = ctx.mod("fusion.params")
    S = ctx.mod("operators.session")
    take_json = _sim(ctx, "params_preset", frames=20, seed=22)
    _top, ob = _fused_import(ctx, [take_json])
    s = ob.skeleton_fusion
    s.method = "average"
    s.face_gap_frames = 9
    s.preset = "boxing"
    got = S.params_from_settings(s)
    want = P.FusionParams(**{**P.preset_values("boxing"), "method": "average"})
    assert got == want, (got, want)
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    assert S.cached(ob)["result"].params == want
    s.preset = "default"
    assert S.params_from_settings(s) == P.FusionParams(method="average")
    # sigma > rho: the Re-fuse reports the validation error and changes nothing
    s.sigma, s.rho = 3.0, 2.0
    try:
        res = bpy.ops.skeleton_fusion.refuse()
    except RuntimeError as e:
        assert "sigma <= rho" in str(e), e
    else:
        assert res == {'CANCELLED'}, res
    assert S.cached(ob)["result"].params == want


@scenario
def operators_report_internal_errors(ctx):
    """An unexpected exception inside an operator (a bug, forced here by patching the
    installed module) is reported as "internal error, please report" with the traceback on
    stderr, the operator returns CANCELLED, and the scene is unchanged."""
    import contextlib
    import io
    import numpy as np
    bpy = ctx.bpy
    B = ctx.mod("operators.bake")
    S = ctx.mod("operators.session")
    IF = ctx.mod("operators.import_fused")
    OV = ctx.mod("operators.overrides")
    eng = ctx.mod("fusion.engine")
    compat = ctx.mod("operators.compat")
    take_json = _sim(ctx, "internal_error", frames=30, seed=23)
    _top, ob = _fused_import(ctx, [take_json])
    sc = bpy.context.scene

    def state():
        keys = []
        for fc in compat.action_fcurves(ob.animation_data.action, ob):
            co = np.empty(2 * len(fc.keyframe_points))
            fc.keyframe_points.foreach_get("co", co)
            keys.append(co.tobytes())
        return (_counts(bpy), sc.frame_start, sc.frame_end, sc.render.fps,
                [(m.name, m.frame) for m in sc.timeline_markers], len(ob.skeleton_fusion.overrides),
                hash(tuple(keys)))

    def boom(*a, **k):
        raise ZeroDivisionError("forced for the test")

    def run(op, **kw):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            try:
                res = op(**kw)
            except RuntimeError as e:      # background Blender: the ERROR report
                msg = str(e)
            else:
                raise AssertionError(f"no error report, returned {res}")
        assert "Skeleton Fusion internal error, please report" in msg, msg
        assert "ZeroDivisionError: forced for the test" in msg, msg
        assert "Traceback" in err.getvalue() and "boom" in err.getvalue(), err.getvalue()[-2000:]

    before = state()
    # import: fails while writing the scene, after the raw skeletons and the armature exist
    saved = B.store_provenance
    B.store_provenance = boom
    try:
        run(bpy.ops.import_scene.multikinect_fused, filepath=str(take_json))
    finally:
        B.store_provenance = saved
    assert state() == before, "a failed import changed the scene"
    # the raw importer: fails in the middle of building
    saved = compat.write_keys
    calls = {"n": 0}

    def late_boom(*a, **k):
        calls["n"] += 1
        if calls["n"] > 20:
            boom()
        return saved(*a, **k)
    compat.write_keys = late_boom
    try:
        run(bpy.ops.import_scene.multikinect_take, filepath=str(take_json))
    finally:
        compat.write_keys = saved
    assert state() == before, "a failed raw import changed the scene"
    # Re-fuse: the engine fails
    bpy.context.view_layer.objects.active = ob
    saved = eng.refuse
    eng.refuse = boom
    try:
        run(bpy.ops.skeleton_fusion.refuse)
    finally:
        eng.refuse = saved
    assert state() == before, "a failed Re-fuse changed the take"
    # override add / remove, select take
    for name in ("add_rule", "selected_bones"):
        saved = getattr(OV, name)
        setattr(OV, name, boom)
        try:
            run(bpy.ops.skeleton_fusion.override_add, sensor=ob.skeleton_fusion.sensors[0].name)
        finally:
            setattr(OV, name, saved)
    assert state() == before
    # the modal import's worker keeps an unexpected exception for the operator to report
    saved = S.read_and_fuse
    S.read_and_fuse = boom
    try:
        w = IF._Worker([str(take_json)], ctx.mod("fusion.params").FusionParams(), "AUTO")
        w.start()
        w.join(60)
    finally:
        S.read_and_fuse = saved
    assert isinstance(w.exc, ZeroDivisionError) and w.error is None and w.result is None
    assert state() == before
    # ... and the modal step reports it as an internal error (called on a stand-in operator:
    # headless Blender cannot run the modal loop)
    import types

    class _Op:
        def __init__(self, worker):
            self._worker, self.reports, self.cleaned = worker, [], 0

        def report(self, kind, msg):
            self.reports.append((set(kind), msg))

        def cleanup(self):
            self.cleaned += 1
    op = _Op(w)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        res = IF.IMPORT_SCENE_OT_multikinect_fused.modal(op, bpy.context,
                                                        types.SimpleNamespace(type='TIMER'))
    assert res == {'CANCELLED'} and op.cleaned >= 1, (res, op.cleaned)
    assert op.reports and op.reports[-1][0] == {'ERROR'}, op.reports
    assert "internal error, please report: ZeroDivisionError" in op.reports[-1][1], op.reports
    assert "Traceback" in err.getvalue()
    assert state() == before
    # every operator method Blender calls runs under session.guarded
    ops = ctx.mod("operators")
    for cls in ops.classes:
        for name in ("execute", "invoke", "modal"):
            fn = getattr(cls, name, None)
            if fn is not None and fn.__module__.startswith(ctx.mod("operators").__name__):
                assert hasattr(fn, "__wrapped__"), f"{cls.__name__}.{name} is not guarded"


@scenario
def fused_sensor_clocks(ctx):
    """A sensor whose clock runs 0.37 s ahead: the import shows its estimated offset in the
    panel's sensor list; locking another value and Re-fusing reads the take again and uses
    that value as given; unlocking estimates it again."""
    bpy = ctx.bpy
    out = ctx.work / "fused_clock"
    ctx.mod("fusion.sim").simulate(out, "boxing", sensors=2, frames=150, seed=21, depth=False,
                                   color=False, force=True, turn360=True, difficulty="easy")
    ctx.mod("fusion.sim.clock").shift_clocks(str(out), {"cam2": 0.37})
    top, ob = _fused_import(ctx, [out / "take.json"])
    s = ob.skeleton_fusion
    cam2 = s.sensors["cam2"]
    assert s.sensors["cam1"].clock_source == "recorded", s.sensors["cam1"].clock_source
    assert cam2.clock_source == "estimated" and not cam2.lock_time_offset
    assert abs(cam2.time_offset_s + 0.37) < 0.5 / 30, cam2.time_offset_s
    s.sensors_index = 1
    bpy.context.view_layer.objects.active = ob
    cam2.lock_time_offset = True
    cam2.time_offset_s = -0.25
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    res = _entry(ctx, ob)["result"]
    k = res.sync["clocks"]["cam2"]
    assert k["source"] == "user" and abs(k["time_offset_s"] + 0.25) < 1e-6, k
    assert "clocks changed" in s.last_fuse, s.last_fuse
    cam2 = s.sensors["cam2"]
    assert cam2.lock_time_offset and abs(cam2.time_offset_s + 0.25) < 1e-6
    cam2.lock_time_offset = False
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    assert s.sensors["cam2"].clock_source == "estimated"
    assert abs(s.sensors["cam2"].time_offset_s + 0.37) < 0.5 / 30


@scenario
def fused_batch_ntu_folder(ctx):
    """tools/batch.py fuses a folder of one take's NTU files (no take.json), as inspect and
    fuse read it."""
    import io
    import contextlib
    import importlib.util
    import shutil
    src = NTU_DATA.parent / "ntu3" / "S001P007R001A027"
    if not src.is_dir():
        raise Skip(f"real NTU data {src} is absent")
    folder = ctx.work / "ntu3_folder"
    folder.mkdir(parents=True, exist_ok=True)
    for f in src.glob("*.skeleton"):            # a copy in the scratch folder, never the repo
        shutil.copy(f, folder / f.name)
    spec = importlib.util.spec_from_file_location("sf_batch2", ROOT / "tools" / "batch.py")
    batch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(batch)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = batch.main([str(folder), "--out", str(ctx.work / "ntu3_out")])
    text = buf.getvalue()
    assert code == 0 and "OK" in text and "3 sensors" in text, text


@scenario
def fused_robust_default_quality_and_refuse(ctx):
    """The default import gives the robust method's result (every joint in every frame,
    constant bones, far less jitter than the paper's), the Quality panel shows the take's
    figures and the current frame's worst joints, and a Re-fuse keeps the cleanup (the
    engine's own refuse with the same parameters, exactly); switching to Paper works too."""
    import types
    import numpy as np
    bpy = ctx.bpy
    take_json = _sim(ctx, "fused_robust", motion="walk360", frames=60, seed=5)
    top, ob = _fused_import(ctx, [take_json])
    s = ob.skeleton_fusion
    assert s.method == "robust", s.method
    res = _entry(ctx, ob)["result"]
    assert res.params.method == "robust" and res.quality_summary
    assert np.isfinite(res.positions).all()
    bones = ctx.mod("fusion.cleanup.bones")
    assert np.nanmax(bones.length_std_mm(res.positions, res.joint_set.parents)) < 2.0
    # the panel's quality figures, stored on the armature (they survive a reload)
    B = ctx.mod("operators.bake")
    assert B.quality_summary(ob).get("jitter_mps2"), "no quality summary stored"
    bpy.context.scene.frame_set(s.frame_start + 10)
    rows = B.quality_at(ob, bpy.context.scene.frame_current)
    assert rows and len(rows) == 3 and all(r[0] in ob["sf_joint_names"] for r in rows)
    panel = ctx.mod("ui.panel")
    log = []
    panel.SKELETON_FUSION_PT_quality.draw(types.SimpleNamespace(layout=_Layout(log)),
                                          bpy.context)
    assert any("worst joints" in x for x in log) and any("Jitter" in x for x in log), log
    # Re-fuse with other parameters: still the robust method, still cleaned
    s.sigma, s.rho = 1.3, 2.4
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    res1 = _entry(ctx, ob)["result"]
    S = ctx.mod("operators.session")
    eng = ctx.mod("fusion.engine")
    direct = eng.refuse(res, S.params_from_settings(s))
    _close(res1.positions, direct.positions, 1e-12, "Re-fuse vs the engine's refuse (robust)")
    assert np.nanmax(bones.length_std_mm(res1.positions, res1.joint_set.parents)) < 2.0
    _check_fused(ctx, top, ob, s.take_name, 4, first=False)
    # the paper method for comparison: shakier, and the quality panel says why it is empty
    P = ctx.mod("fusion.params")
    paper = eng.refuse(res, P.FusionParams(method="paper"))
    acc = lambda p: np.nanmean(np.abs(np.diff(p, 2, axis=0)))     # noqa: E731
    assert acc(res1.positions) < 0.5 * acc(paper.positions)
    s.method = "paper"
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    assert _entry(ctx, ob)["result"].params.method == "paper"
    assert not B.quality_summary(ob)
