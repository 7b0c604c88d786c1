"""Blender scenarios: a take never disturbs the scene, edits stay consistent (fusion hash,
undo/redo, live Re-fuse), override spans, lean keys.

Executed by ``scenarios.py`` in its namespace (like fused_scenarios.py, whose ``_sim``,
``_fused_import``, ``_keys`` and ``_heads`` these use). Each scenario starts from and leaves
an empty scene at 30 fps, so the order of scenarios does not matter.
"""


def _clear_scene(ctx, fps=30, frame_range=(1, 250)):
    bpy = ctx.bpy
    sc = bpy.context.scene
    for ob in list(sc.objects):
        bpy.data.objects.remove(ob)
    for c in list(sc.collection.children):
        bpy.data.collections.remove(c)
    sc.timeline_markers.clear()
    sc.render.fps, sc.render.fps_base = fps, 1.0
    sc.frame_start, sc.frame_end = frame_range
    sc.use_preview_range = False
    return sc


def _import_default(ctx, path, **kw):
    """The fused import with its default scene options (scene_rate not forced)."""
    bpy = ctx.bpy
    before = set(c.name for c in bpy.data.collections)
    assert bpy.ops.import_scene.multikinect_fused(filepath=str(path), **kw) == {'FINISHED'}
    new = [c for c in bpy.data.collections if c.name not in before
           and c.name in bpy.context.scene.collection.children]
    assert len(new) == 1, [c.name for c in new]
    return new[0], bpy.data.objects[new[0]["sf_fused"]]


def _world_targets(ctx, ob, positions):
    import numpy as np
    W = np.asarray(ob["sf_world"]).reshape(4, 4)
    return positions @ W[:3, :3].T + W[:3, 3]


@scenario
def scene_keeps_its_rate_and_range(ctx):
    """A 30 fps take into a 24 fps scene with the defaults: the scene stays at 24 fps and
    1-250, the action lasts as long in seconds as the take (within one frame), and the bone
    heads show the take at its real times. A long take late in the scene grows the range at
    the end only. 'Take's' rate sets 30 fps, unless a take placed at 24 fps is in the scene."""
    import numpy as np
    bpy = ctx.bpy
    st = ctx.mod("fusion.scene_time")
    S = ctx.mod("operators.session")
    sc = _clear_scene(ctx, fps=24)
    take_json = _sim(ctx, "scene_24fps", frames=67, seed=21)
    top, ob = _import_default(ctx, take_json)
    assert (sc.render.fps, sc.render.fps_base) == (24, 1.0), sc.render.fps
    assert (sc.frame_start, sc.frame_end) == (1, 250), (sc.frame_start, sc.frame_end)
    res = S.cached(ob)["result"]
    T = res.n_frames
    keys = _keys(ctx, ob)
    kf = keys[(f'pose.bones["{ob["sf_joint_names"][0]}"].location', 0)][0]
    dur_action = (kf.max() - kf.min()) / 24.0
    dur_take = (T - 1) / res.fps
    assert abs(dur_action - dur_take) <= 1 / 24 + 1e-9, (dur_action, dur_take)
    assert np.allclose(np.diff(kf), 1.0), "keys on whole scene frames"
    ratio = res.fps / 24.0
    assert abs(S.frame_ratio(ob) - ratio) < 1e-12
    # heads at scene frames = the fused joints at those real times (linear in between)
    want = _world_targets(ctx, ob, st.resample_linear(res.positions, ratio))
    pick = np.array([0, 7, 20, len(want) - 1])
    heads = _heads(ctx, ob, ob.skeleton_fusion.frame_start + pick)
    ok = np.isfinite(want[pick]).all(-1)
    _close(heads[ok], want[pick][ok], 1e-3, "bone heads vs the take at real times (m)")
    # the panel's frame -> take frame map agrees: scene frame 1 + 20 is take frame 25
    assert S.take_frame_at(ob, ob.skeleton_fusion.frame_start + 20) == 25
    # a long take at frame 240: the range ends later, starts where it did
    long_json = _sim(ctx, "scene_long", frames=120, seed=22)
    _, ob2 = _import_default(ctx, long_json, frame_start=240)
    n = st.scene_frame_count(ob2.skeleton_fusion.n_frames, 30 / 24)
    assert n == ob2.skeleton_fusion.n_frames_scene > 96, n
    assert (sc.frame_start, sc.frame_end) == (1, 240 + n - 1), (sc.frame_start, sc.frame_end)
    # "Take's" rate with a 24 fps take in the scene: the scene keeps 24 fps (with a warning)
    _, ob3 = _import_default(ctx, _sim(ctx, "scene_take_rate", frames=20, seed=23),
                             scene_rate='TAKE')
    assert sc.render.fps == 24 and abs(S.frame_ratio(ob3) - 1.25) < 1e-12
    # ... and in an empty scene it sets the take's rate
    sc = _clear_scene(ctx, fps=24)
    _, ob4 = _import_default(ctx, _sim(ctx, "scene_take_rate", frames=20, seed=23),
                             scene_rate='TAKE')
    assert sc.render.fps == 30 and S.frame_ratio(ob4) == 1.0
    # the raw importer keeps the rate too
    sc = _clear_scene(ctx, fps=24)
    assert bpy.ops.import_scene.multikinect_take(filepath=str(take_json)) == {'FINISHED'}
    assert sc.render.fps == 24 and (sc.frame_start, sc.frame_end) == (1, 250)
    _clear_scene(ctx)


def _snapshot_take(ctx, top, ob):
    """Everything of one imported take that another import must not change."""
    import numpy as np
    bpy = ctx.bpy
    compat = ctx.mod("operators.compat")
    B = ctx.mod("operators.bake")
    sc = bpy.context.scene
    objs = {}
    for o in top.all_objects:
        mats = tuple(np.round(np.array(o.matrix_world), 9).ravel())
        ad = o.animation_data
        act = ad.action.name if ad and ad.action else None
        keys = ()
        if ad and ad.action:
            keys = tuple(tuple(np.round(np.concatenate(compat.read_keys(f)), 6))
                         for f in compat.action_fcurves(ad.action, o))
        objs[o.name] = (mats, act, hash(keys), o.hide_get())
    marks = sorted((m.name, m.frame) for m in sc.timeline_markers
                   if m.name.startswith(B.marker_prefix(ob)))
    return objs, marks, ob["sf_fusion_hash"], ob.skeleton_fusion.sigma


@scenario
def second_take_touches_nothing_of_the_first(ctx):
    """Two takes in one scene: the second import and its Re-fuse leave the first's objects,
    keys, markers (named after each take), settings and range coverage as they were."""
    bpy = ctx.bpy
    B = ctx.mod("operators.bake")
    sc = _clear_scene(ctx)
    top1, ob1 = _import_default(ctx, _sim(ctx, "two_a", frames=60, seed=31))
    before = _snapshot_take(ctx, top1, ob1)
    assert before[1], "the first take has no markers"
    assert all(n.startswith(f"SF:{top1.name}:") for n, _f in before[1]), before[1]
    range1 = (sc.frame_start, sc.frame_end)
    top2, ob2 = _import_default(ctx, _sim(ctx, "two_b", frames=90, seed=32), frame_start=30)
    assert B.marker_prefix(ob2) != B.marker_prefix(ob1)
    assert _snapshot_take(ctx, top1, ob1) == before, "the second import changed the first take"
    assert sc.frame_start <= range1[0] and sc.frame_end >= range1[1]
    bpy.context.view_layer.objects.active = ob2
    ob2.skeleton_fusion.sigma = 1.4
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    assert _snapshot_take(ctx, top1, ob1) == before, "Re-fuse of the second changed the first"
    mine = [m for m in sc.timeline_markers if m.name.startswith(B.marker_prefix(ob2))]
    assert mine, "the second take has no markers"
    # markers off for the second take: only its own go
    ob2.skeleton_fusion.markers = 'NONE'
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    assert not [m for m in sc.timeline_markers if m.name.startswith(B.marker_prefix(ob2))]
    assert _snapshot_take(ctx, top1, ob1) == before
    # one marker per range, not per switch: fewer markers than sensor switches
    A = ctx.mod("fusion.armature")
    S = ctx.mod("operators.session")
    switches = A.source_switches(S.cached(ob1)["result"].source)
    assert len(before[1]) <= len(switches), (len(before[1]), len(switches))
    _clear_scene(ctx)


@scenario
def undo_redo_refuse_stay_consistent(ctx):
    """Undo a Re-fuse, redo it, Re-fuse again: each time the panel's parameters, the cached
    fusion the panel's terms come from (by the armature's fusion hash) and the baked keys
    describe the same fusion."""
    import numpy as np
    bpy = ctx.bpy
    S = ctx.mod("operators.session")
    _clear_scene(ctx)
    top, ob = _import_default(ctx, _sim(ctx, "undo_refuse", frames=50, seed=41))
    name = ob.name
    bpy.ops.ed.undo_push(message="import")
    sigma0 = ob.skeleton_fusion.sigma
    h0 = ob["sf_fusion_hash"]

    def consistent(what):
        o = bpy.data.objects[name]
        s = o.skeleton_fusion
        entry = S.cached(o)
        assert entry is not None, f"{what}: the baked fusion is not in the cache"
        res = entry["result"]
        assert S.params_from_settings(s) == res.params, f"{what}: panel != cached fusion"
        assert abs(res.params.sigma - s.sigma) < 1e-6
        # the keys are the bake of that cached fusion
        A = ctx.mod("fusion.armature")
        pos, _src = S.scene_rate_arrays(res, S.frame_ratio(o))
        b = A.bake(pos, res.joint_set, lengths=np.asarray(o["sf_lengths"]),
                   world=np.asarray(o["sf_world"]).reshape(4, 4))
        km = _key_matrix(ctx, o)
        _close(km[..., :4], b.quaternions, 1e-5, f"{what}: keys vs the cached fusion")
        return o
    consistent("after import")
    ob.skeleton_fusion.sigma = 1.05
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    bpy.ops.ed.undo_push(message="Re-fuse")
    h1 = bpy.data.objects[name]["sf_fusion_hash"]
    assert h1 != h0
    consistent("after Re-fuse")
    bpy.ops.ed.undo()
    ob = consistent("after undo")
    assert ob["sf_fusion_hash"] == h0 and abs(ob.skeleton_fusion.sigma - sigma0) < 1e-6
    bpy.ops.ed.redo()
    ob = consistent("after redo")
    assert ob["sf_fusion_hash"] == h1 and abs(ob.skeleton_fusion.sigma - 1.05) < 1e-6
    bpy.context.view_layer.objects.active = ob
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    ob = consistent("after Re-fuse again")
    assert ob["sf_fusion_hash"] == h1
    assert "cached" in ob.skeleton_fusion.last_fuse, ob.skeleton_fusion.last_fuse
    _clear_scene(ctx)


@scenario
def live_refuse_on_parameter_change(ctx):
    """Live Re-fuse: a sigma change re-fuses once the edits pause (the timer's work, run here
    by ``live.flush``: headless Blender has no event loop); an image parameter waits for the
    button; with Live Re-fuse off nothing is scheduled."""
    bpy = ctx.bpy
    S = ctx.mod("operators.session")
    live = ctx.mod("operators.live")
    _clear_scene(ctx)
    top, ob = _import_default(ctx, _sim(ctx, "live", frames=40, seed=42))
    s = ob.skeleton_fusion
    s.sigma = 1.3
    assert live.pending() == [], "scheduled with Live Re-fuse off"
    s.live_refuse = True
    h0 = ob["sf_fusion_hash"]
    for v in (1.31, 1.32, 1.33):                   # a slider drag: one Re-fuse at the end
        s.sigma = v
    assert live.pending() == [ob.name] and bpy.app.timers.is_registered(live._tick)
    assert live.flush() == {ob.name: "refused"}
    assert ob["sf_fusion_hash"] != h0 and abs(S.cached(ob)["result"].params.sigma - 1.33) < 1e-6
    assert live.pending() == []
    from_images = [p for p in ctx.mod("fusion.params").SPEC if p.needs_images and
                   p.type is float][0]
    setattr(s, from_images.name, getattr(s, from_images.name) * 1.5 + 0.01)
    res = live.flush()
    assert res == {ob.name: "waits"} and "Re-fuse button" in s.last_fuse, (res, s.last_fuse)
    s.live_refuse = False
    live.unregister()
    _clear_scene(ctx)


@scenario
def override_spans_and_warnings(ctx):
    """Rules from the timeline's preview range and from selected keys, for the selected
    bones; their spans (what the timeline/dope sheet draw handler draws); a rule outside the
    take is warned about in the report and the panel."""
    import numpy as np
    bpy = ctx.bpy
    O = ctx.mod("operators.overrides")
    S = ctx.mod("operators.session")
    spans = ctx.mod("ui.spans")
    compat = ctx.mod("operators.compat")
    sc = _clear_scene(ctx)
    top, ob = _import_default(ctx, _sim(ctx, "spans", frames=67, seed=43))
    s = ob.skeleton_fusion
    sensor = s.sensors[1].name
    sc.use_preview_range = True
    sc.frame_preview_start, sc.frame_preview_end = 12, 25
    names = list(ob["sf_joint_names"])
    O.select_bones(ob, names[4:7])
    assert bpy.ops.skeleton_fusion.override_add(range='PREVIEW', sensor=sensor,
                                                mode='force') == {'FINISHED'}
    r = s.overrides[-1]
    assert (r.first, r.last, r.scope) == (12, 25, 'LIST') and r.joint == ", ".join(names[4:7])
    # selected keys of one bone's curves -> the rule's span
    curves = [f for f in compat.action_fcurves(ob.animation_data.action, ob)
              if f'"{names[2]}"' in f.data_path]
    for fc in curves:
        n = len(fc.keyframe_points)
        co = np.empty(2 * n, np.float32)
        fc.keyframe_points.foreach_get("co", co)
        fc.keyframe_points.foreach_set("select_control_point", (co[0::2] >= 30) & (co[0::2] <= 41))
    O.select_bones(ob, [names[2]])
    assert bpy.ops.skeleton_fusion.override_add(range='KEYS', sensor=sensor,
                                                mode='exclude') == {'FINISHED'}
    r = s.overrides[-1]
    assert (r.first, r.last, r.scope, r.joint) == (30, 41, 'JOINT', names[2])
    bones = ", ".join(names[4:7])
    assert O.rule_spans(ob) == [(12, 25, "force", f"force {sensor}: {bones}", False),
                                (30, 41, "exclude", f"exclude {sensor}: {names[2]}", False)]
    assert spans._handles, "no draw handler on the timeline / dope sheet"
    # a rule at frames 5000-5010 of a 67-frame take: a warning, and the panel says so
    sc.frame_preview_start, sc.frame_preview_end = 5000, 5010
    assert bpy.ops.skeleton_fusion.override_add(range='PREVIEW', sensor=sensor,
                                                mode='force') == {'FINISHED'}
    assert "does nothing" in O.outside_take(ob, 5000, 5010)
    assert S.rules_outside_take(s) == [3], S.rules_outside_take(s)
    assert O.rule_spans(ob)[-1][-1] is True
    sc.use_preview_range = False
    try:
        bpy.ops.skeleton_fusion.override_add(range='PREVIEW', sensor=sensor, mode='force')
    except RuntimeError as e:
        assert "preview range" in str(e), e
    else:
        raise AssertionError("a rule from a preview range that is not set")
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    _clear_scene(ctx)


def _heads_tails(ctx, ob, frames):
    import numpy as np
    bpy = ctx.bpy
    names = list(ob["sf_joint_names"])
    out = np.zeros((len(frames), 2 * len(names), 3))
    for i, f in enumerate(frames):
        bpy.context.scene.frame_set(int(f))
        for j, n in enumerate(names):
            pb = ob.pose.bones[n]
            out[i, j] = tuple(ob.matrix_world @ pb.head)
            out[i, len(names) + j] = tuple(ob.matrix_world @ pb.tail)
    return out


@scenario
def lean_keys_within_1mm(ctx):
    """Lean Keys: far fewer keys, and on every frame every bone head and tail, as Blender
    evaluates the armature, within 1 mm of the same take baked on every frame."""
    import numpy as np
    bpy = ctx.bpy
    _clear_scene(ctx)
    take_json = _sim(ctx, "lean", frames=90, seed=44)
    top_f, full = _import_default(ctx, take_json)
    top_l, lean = _import_default(ctx, take_json, lean_keys=True)
    n_full = sum(len(v[0]) for v in _keys(ctx, full).values())
    n_lean = sum(len(v[0]) for v in _keys(ctx, lean).values())
    assert n_lean < n_full, (n_lean, n_full)
    assert "within" in lean.skeleton_fusion.keys_text, lean.skeleton_fusion.keys_text
    T = lean.skeleton_fusion.n_frames_scene
    frames = lean.skeleton_fusion.frame_start + np.arange(T)
    a = _heads_tails(ctx, full, frames)
    b = _heads_tails(ctx, lean, frames)
    err = np.linalg.norm(a - b, axis=-1).max()
    assert err <= 1e-3 + 2e-5, f"lean keys move a bone {err * 1000:.3f} mm"
    print(f"lean keys: {n_lean} of {n_full} keys, max {err * 1000:.3f} mm")
    # toggling it off re-bakes every frame (from the cache)
    bpy.context.view_layer.objects.active = lean
    lean.skeleton_fusion.lean_keys = False
    assert bpy.ops.skeleton_fusion.refuse() == {'FINISHED'}
    assert sum(len(v[0]) for v in _keys(ctx, lean).values()) == n_full
    _clear_scene(ctx)
