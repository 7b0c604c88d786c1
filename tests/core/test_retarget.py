"""fusion.retarget: bone-map detection, presets, Euler maths and the retarget solve on
synthetic rigs (an A-pose Mixamo-named rig with odd rolls, a UE-named rig) driven by the
fused armature's bake of simulated motions."""
import numpy as np
import pytest

from fusion import armature as A
from fusion import retarget as R
from fusion.errors import TakeError
from fusion.joints import AZURE_KINECT, KINECT_V1, KINECT_V2
from fusion.sim.motion import builtin

SIDES = {"l": ("Left", 1.0), "r": ("Right", -1.0)}


# --- synthetic characters -----------------------------------------------------------------

def _character(style="mixamo", apose=45.0, scale=1.1, arm_ratio=1.0, seed=0):
    """A humanoid RigSpec named like ``style`` ('mixamo', 'unreal', 'cmu'), arms ``apose``
    degrees below horizontal, bone rolls scrambled (seeded), lengths times ``scale``."""
    rng = np.random.default_rng(seed)
    s = scale
    j = {"hips": (0, 0, 0.98 * s), "spine": (0, 0.01, 1.08 * s), "spine1": (0, 0.0, 1.2 * s),
         "spine2": (0, -0.01, 1.32 * s), "neck": (0, 0.0, 1.48 * s), "head": (0, -0.02, 1.58 * s),
         "head_end": (0, -0.02, 1.78 * s)}
    a = np.radians(apose)
    for side, (_S, x) in SIDES.items():
        sh = np.array([x * 0.18 * s, 0.0, 1.44 * s])
        d = np.array([x * np.cos(a), 0.0, -np.sin(a)])
        j[f"clav_{side}"] = (x * 0.04 * s, -0.02, 1.42 * s)
        j[f"sh_{side}"] = sh
        el = sh + 0.29 * s * arm_ratio * d
        # the elbow slightly bent forward in the rest pose, as many characters are
        wr = el + 0.26 * s * arm_ratio * (d + np.array([0, -0.15, 0]))
        j[f"el_{side}"], j[f"wr_{side}"] = el, wr
        j[f"ha_{side}"] = wr + 0.09 * s * d
        j[f"hip_{side}"] = (x * 0.1 * s, 0.0, 0.94 * s)
        j[f"kn_{side}"] = (x * 0.1 * s, -0.01, 0.52 * s)
        j[f"an_{side}"] = (x * 0.1 * s, 0.02, 0.09 * s)
        j[f"toe_{side}"] = (x * 0.1 * s, -0.12, 0.02 * s)
        j[f"toe_end_{side}"] = (x * 0.1 * s, -0.2, 0.02 * s)
    j = {k: np.asarray(v, float) for k, v in j.items()}
    if style == "mixamo":
        N = {"hips": "mixamorig:Hips", "spine": "mixamorig:Spine", "spine1": "mixamorig:Spine1",
             "spine2": "mixamorig:Spine2", "neck": "mixamorig:Neck", "head": "mixamorig:Head"}
        L = {"clav": "mixamorig:{S}Shoulder", "sh": "mixamorig:{S}Arm",
             "el": "mixamorig:{S}ForeArm", "wr": "mixamorig:{S}Hand", "hip": "mixamorig:{S}UpLeg",
             "kn": "mixamorig:{S}Leg", "an": "mixamorig:{S}Foot", "toe": "mixamorig:{S}ToeBase"}
    elif style == "unreal":
        N = {"hips": "pelvis", "spine": "spine_01", "spine1": "spine_02", "spine2": "spine_03",
             "neck": "neck_01", "head": "head"}
        L = {"clav": "clavicle_{s}", "sh": "upperarm_{s}", "el": "lowerarm_{s}", "wr": "hand_{s}",
             "hip": "thigh_{s}", "kn": "calf_{s}", "an": "foot_{s}", "toe": "ball_{s}"}
    else:
        N = {"hips": "Hips", "spine": "Spine", "spine1": "Spine1", "spine2": "Spine2",
             "neck": "Neck", "head": "Head"}
        L = {"clav": "{S}Shoulder", "sh": "{S}Arm", "el": "{S}ForeArm", "wr": "{S}Hand",
             "hip": "{S}UpLeg", "kn": "{S}Leg", "an": "{S}Foot", "toe": "{S}ToeBase"}
    bones = []   # (name, parent key, head key, tail key)
    chain = [("hips", None, "spine"), ("spine", "hips", "spine1"), ("spine1", "spine", "spine2"),
             ("spine2", "spine1", "neck"), ("neck", "spine2", "head"), ("head", "neck", "head_end")]
    for key, par, tail in chain:
        bones.append((N[key], N[par] if par else None, key, tail))
    for side, (S, _x) in SIDES.items():
        nm = {k: v.replace("{S}", S).replace("{s}", side) for k, v in L.items()}
        bones += [(nm["clav"], N["spine2"], f"clav_{side}", f"sh_{side}"),
                  (nm["sh"], nm["clav"], f"sh_{side}", f"el_{side}"),
                  (nm["el"], nm["sh"], f"el_{side}", f"wr_{side}"),
                  (nm["wr"], nm["el"], f"wr_{side}", f"ha_{side}"),
                  (nm["hip"], N["hips"], f"hip_{side}", f"kn_{side}"),
                  (nm["kn"], nm["hip"], f"kn_{side}", f"an_{side}"),
                  (nm["an"], nm["kn"], f"an_{side}", f"toe_{side}"),
                  (nm["toe"], nm["an"], f"toe_{side}", f"toe_end_{side}")]
    names = [b[0] for b in bones]
    parents = [names.index(b[1]) if b[1] else -1 for b in bones]
    rest = np.stack([R.bone_matrix(j[h], j[t], z_ref=(0.3, -1.0, 0.2),
                                   roll_deg=float(rng.uniform(-170, 170)))
                     for _n, _p, h, t in bones])
    lengths = [np.linalg.norm(j[t] - j[h]) for _n, _p, h, t in bones]
    return R.RigSpec(names, parents, rest, lengths)


def _source(motion="walk360", seconds=3.0, js=KINECT_V2, seed=0, noise=0.0):
    mot = builtin(motion, seconds, fps=30.0, seed=seed)
    pos = mot.joints(js)
    if noise:
        pos = pos + np.random.default_rng(seed).normal(scale=noise, size=pos.shape)
    b = A.bake(pos, js)
    rig = b.rig
    spec = R.RigSpec(list(rig.names), list(rig.parents), rig.matrices,
                     np.linalg.norm(rig.tails - rig.heads, axis=-1))
    quats = {j: b.quaternions[:, j] for j in range(len(rig.names))}
    locs = {j: b.locations[:, j] for j in range(len(rig.names)) if j in b.keyed_locations()}
    return spec, quats, locs


def _run(tgt, motion="walk360", js=KINECT_V2, **opts):
    src, q, l = _source(motion, js=js)
    _k, smap = R.detect_map(src.names, src.parents)
    kind, tmap = R.detect_map(tgt.names, tgt.parents)
    res = R.retarget(src, smap, q, l, tgt, tmap, R.RetargetOptions(**opts))
    # the target as Blender would evaluate it with the solved channels
    pose, _w = R.evaluate(tgt, res.quats, res.locs)
    segs = R.chains(tmap, tgt.names, tgt.parents)
    H, Tl = R._heads_tails(tgt, pose, range(len(tgt.names)))
    tl = R.landmarks(H, Tl, segs)
    sl, sl_rest, _ = R.source_landmarks(src, smap, q, l)
    return res, tl, sl, kind


# --- detection ------------------------------------------------------------------------------

def test_detect_kinect_maps_by_segment_not_name():
    for js in (KINECT_V1, KINECT_V2, AZURE_KINECT):
        kind, m = R.detect_map(js.names, js.parents)
        assert kind == js.name
        inv = {v: k for k, v in m.items() if v not in R.CHAINS}
        # the upper arm is the bone whose head is the shoulder joint, the thigh the hip's
        assert inv["upper_arm_l"] in ("ShoulderLeft", "SHOULDER_LEFT")
        assert inv["thigh_l"] in ("HipLeft", "HIP_LEFT")
        assert inv["shin_r"] in ("KneeRight", "KNEE_RIGHT")
        assert inv["foot_l"] in ("AnkleLeft", "ANKLE_LEFT")


@pytest.mark.parametrize("style,kind", [("mixamo", "mixamo"), ("unreal", "unreal"), ("cmu", "cmu")])
def test_detect_character_maps(style, kind):
    rig = _character(style)
    k, m = R.detect_map(rig.names, rig.parents)
    assert k == kind
    segs = R.chains(m, rig.names, rig.parents)
    assert len(segs["spine"]) == 3 and len(segs["neck"]) == 1
    for s in ("upper_arm_l", "forearm_r", "hand_l", "thigh_r", "shin_l", "foot_r", "clavicle_l"):
        assert len(segs[s]) == 1, s
    assert not any("Toe" in b or "ball" in b for b in m)      # toes keep their rest pose


def test_detect_rigify_fk_and_def_names():
    fk = ["root", "torso", "hips", "chest", "neck", "head", "MCH-torso.parent"] + [
        f"{b}.{s}" for s in "LR" for b in ("shoulder", "upper_arm_fk", "forearm_fk", "hand_fk",
                                           "thigh_fk", "shin_fk", "foot_fk", "DEF-upper_arm")]
    k, m = R.detect_map(fk)
    assert k == "rigify" and m["upper_arm_fk.L"] == "upper_arm_l" and m["torso"] == "torso"
    assert "DEF-upper_arm.L" not in m
    deff = ["DEF-spine", "DEF-spine.001", "DEF-spine.004", "DEF-spine.006"] + [
        f"DEF-{b}.{s}" for s in "LR" for b in ("upper_arm", "forearm", "hand", "thigh", "shin", "foot")]
    k, m = R.detect_map(deff)
    assert k == "rigify_def" and m["DEF-thigh.R"] == "thigh_r"


def test_detect_unknown_names_is_a_clear_error():
    with pytest.raises(TakeError, match="could not recognise the bone names.*upper_arm_l"):
        R.detect_map(["Bone", "Bone.001", "Bone.002"])


def test_map_json_round_trip_and_errors(tmp_path):
    rig = _character("unreal")
    kind, m = R.detect_map(rig.names, rig.parents)
    k2, m2 = R.map_from_json(R.map_to_json(kind, m))
    assert (k2, m2) == (kind, m)
    assert R.validate_map(m2, rig.names) == m
    with pytest.raises(TakeError, match="not a JSON bone map"):
        R.map_from_json("{", path=tmp_path / "x.json")
    with pytest.raises(TakeError, match="unknown segment 'elbow'"):
        R.map_from_json('{"format": "skeleton-fusion-bone-map", "bones": {"a": "elbow"}}')
    with pytest.raises(TakeError, match="has no bone 'nope'"):
        R.validate_map({"nope": "hips"}, rig.names)
    with pytest.raises(TakeError, match="mapped twice"):
        R.validate_map({"pelvis": "hips", "spine_01": "hips"}, rig.names)


# --- maths ---------------------------------------------------------------------------------

@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_round_trip(order):
    rng = np.random.default_rng(1)
    e = rng.uniform(-1.4, 1.4, (200, 3))
    M = R.matrix_from_euler(e, order)
    q = A.quat_from_matrix(M)
    np.testing.assert_allclose(A.matrix_from_quat(q), M, atol=1e-12)
    back = R.euler_from_matrix(M, order)
    np.testing.assert_allclose(R.matrix_from_euler(back, order), M, atol=1e-12)
    # Blender's convention: XYZ = X applied first, i.e. R = Rz @ Ry @ Rx
    x, y, z = (R.matrix_from_euler(np.eye(3)[i] * e[0, i], order) for i in range(3))
    first, second, third = ({"X": x, "Y": y, "Z": z}[c] for c in order)
    np.testing.assert_allclose(M[0], third @ second @ first, atol=1e-12)


def test_evaluate_matches_armature_forward_kinematics():
    src, q, l = _source(seconds=1.0)
    pose, warn = R.evaluate(src, q, l)
    rig = A.bake(builtin("walk360", 1.0, fps=30.0).joints(KINECT_V2), KINECT_V2)
    fk = A.forward_kinematics(rig.rig, rig.quaternions, rig.locations)
    for j in range(len(src.names)):
        np.testing.assert_allclose(pose[j], fk[:, j], atol=1e-9)
    assert warn == []


def test_constraint_emulation_copy_transforms_and_rotation():
    # a: free bone; b copies a's world transform; c copies half of a's world rotation
    rest = np.stack([R.bone_matrix((0, 0, 0), (0, 1, 0)), R.bone_matrix((1, 0, 0), (1, 1, 0)),
                     R.bone_matrix((2, 0, 0), (2, 1, 0))])
    cons = [[], [{"type": "COPY_TRANSFORMS", "subtarget": "a", "influence": 1.0}],
            [{"type": "COPY_ROTATION", "subtarget": "a", "influence": 0.5}],]
    spec = R.RigSpec(["a", "b", "c"], [-1, -1, -1], rest, [1, 1, 1], constraints=cons)
    ang = np.pi / 3
    qa = np.array([[np.cos(ang / 2), 0, 0, np.sin(ang / 2)]])
    pose, warn = R.evaluate(spec, {0: qa}, {})
    np.testing.assert_allclose(pose[1], pose[0], atol=1e-12)
    half = A.matrix_from_quat(np.array([np.cos(ang / 4), 0, 0, np.sin(ang / 4)]))
    np.testing.assert_allclose(pose[2][0, :3, :3], half, atol=1e-9)
    spec.constraints[2] = [{"type": "IK", "subtarget": "a", "influence": 1.0, "name": "IK"}]
    _p, warn = R.evaluate(spec, {0: qa}, {})
    assert warn and "IK" in warn[0]


# --- the retarget ----------------------------------------------------------------------------

def _direction_errors(tl, sl):
    return R.angle_errors(R.segment_directions(tl), R.segment_directions(sl))


@pytest.mark.parametrize("style,motion,js", [("mixamo", "walk360", KINECT_V2),
                                             ("unreal", "boxing", KINECT_V2),
                                             ("cmu", "walk360", KINECT_V1),
                                             ("mixamo", "boxing", AZURE_KINECT)])
def test_limb_directions_follow_the_source(style, motion, js):
    tgt = _character(style, apose=45.0 if style != "unreal" else 10.0, scale=1.15,
                     arm_ratio=0.9, seed=3)
    res, tl, sl, _k = _run(tgt, motion, js=js)
    err = _direction_errors(tl, sl)
    for k, e in err.items():
        assert np.median(e) < 5.0 and np.percentile(e, 95) < 10.0, (k, np.median(e), np.percentile(e, 95))
    # arms (not solved by IK) match to numerical precision
    for k in ("upper_arm_l", "forearm_r", "spine"):
        assert np.median(err[k]) < (0.01 if k != "spine" else 5.0), (k, np.median(err[k]))
    assert res.warnings == []


def test_hands_and_feet_follow_and_root_path_is_scaled():
    tgt = _character("mixamo", scale=1.2, seed=4)
    res, tl, sl, _k = _run(tgt, "walk360")
    k = res.scale
    assert 1.1 < k < 1.35
    # hands: direction of wrist -> hand end within a few degrees
    for s in "lr":
        d_t = A._unit(tl.pts[f"hand_{s}"] - tl.pts[f"wrist_{s}"])
        d_s = A._unit(sl.pts[f"hand_{s}"] - sl.pts[f"wrist_{s}"])
        ang = np.degrees(np.arccos(np.clip(np.sum(d_t * d_s, -1), -1, 1)))
        assert np.median(ang) < 5.0

    # the pelvis path is the source's scaled by k
    dp_t = np.diff(tl.pts["pelvis"][:, :2], axis=0)
    dp_s = np.diff(sl.pts["pelvis"][:, :2], axis=0)
    np.testing.assert_allclose(dp_t, k * dp_s, atol=2e-3)


def test_no_new_foot_skate():
    """Where a source foot is planted, the target's ankle is on the scaled source ankle
    horizontally and moves at most k times as much: the retarget adds no skate."""
    tgt = _character("unreal", scale=0.9, arm_ratio=1.1, seed=5)
    res, tl, sl, _ = _run(tgt, "boxing")
    k = res.scale
    for s in "lr":
        planted = res.plant[s] > 0.999
        assert planted.sum() > 10, planted.sum()
        gap = tl.pts[f"ankle_{s}"] - res.ankle_goals[s]
        assert np.abs(gap[planted, :2]).max() < 5e-4          # horizontal: on the goal
        vs = np.linalg.norm(np.diff(sl.pts[f"ankle_{s}"][:, :2], axis=0), axis=-1)
        vt = np.linalg.norm(np.diff(tl.pts[f"ankle_{s}"][:, :2], axis=0), axis=-1)
        both = planted[1:] & planted[:-1]
        assert (vt[both] <= k * vs[both] + 5e-4).all()
    # the legs still follow the source's directions there
    err = _direction_errors(tl, sl)
    for kk in ("thigh_l", "shin_r"):
        assert np.median(err[kk]) < 5.0


def test_in_place_floor_and_root_motion_options():
    tgt = _character("unreal", seed=6)
    # UE rigs have a root bone on the ground above the pelvis: add one
    names = ["root"] + tgt.names
    parents = [-1] + [p + 1 if p >= 0 else 0 for p in tgt.parents]
    rest = np.concatenate([R.bone_matrix((0, 0, 0), (0, -0.3, 0))[None], tgt.rest])
    ue = R.RigSpec(names, parents, rest, np.concatenate([[0.3], tgt.lengths]))
    res, tl, sl, kind = _run(ue, "walk360", root_motion=True)
    assert kind == "unreal"
    root = ue.index["root"]
    assert root in res.locs and root not in res.quats
    head = res.pose[root][:, :3, 3]
    np.testing.assert_allclose(head[:, 2], 0.0, atol=1e-9)          # on the ground
    np.testing.assert_allclose(head[:, :2] - head[:1, :2],          # carries the pelvis path
                               tl.pts["pelvis"][:, :2] - tl.pts["pelvis"][:1, :2], atol=1e-9)
    res2, tl2, _sl, _ = _run(ue, "walk360", in_place=True)
    drift = np.ptp(tl2.pts["pelvis"][:, :2], axis=0)
    assert (drift < 1e-6).all(), drift
    # floor: the low percentile of the feet sits on the rest floor
    lows = np.min(np.stack([tl.pts[f"{n}_{s}"][:, 2] for n in ("ankle", "toe") for s in "lr"]), 0)
    rest_floor = min(ue.heads()[ue.index[b], 2] for b in ("foot_l", "foot_r"))
    assert abs(np.percentile(lows, 2) - min(rest_floor, np.min(ue.tails()[[ue.index["foot_l"]], 2]))) < 0.03


def test_bad_inputs():
    tgt = _character("mixamo")
    src, q, l = _source(seconds=0.5)
    _k, smap = R.detect_map(src.names, src.parents)
    _k, tmap = R.detect_map(tgt.names, tgt.parents)
    bad = {b: s for b, s in tmap.items() if not s.startswith("thigh")}
    with pytest.raises(TakeError, match="no bone for segment thigh_l"):
        R.retarget(src, smap, q, l, tgt, bad)
    with pytest.raises(TakeError, match="no bone mapped to 'root'"):
        R.retarget(src, smap, q, l, tgt, tmap, R.RetargetOptions(root_motion=True))


# --- BVH axes ----------------------------------------------------------------------------------

BVH = """HIERARCHY
ROOT Hips
{
\tOFFSET 0.0 0.0 1.0
\tCHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
\tJOINT Spine
\t{
\t\tOFFSET 0.0 0.1 0.3
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0.0 0.0 0.2
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.033333
0.1 0.2 1.0 10.0 20.0 30.0 5.0 -40.0 60.0
0.3 -0.2 1.1 -10.0 80.0 170.0 -5.0 40.0 -60.0
"""


def test_bvh_y_up_is_a_rigid_change_of_axes():
    from fusion import bvh_axes
    up = bvh_axes.z_up_to_y_up(BVH)
    assert "OFFSET 0.000000 1.000000 " in up        # the root offset: Z up -> Y up
    back = bvh_axes.y_up_to_z_up(up)
    a = np.array([[float(x) for x in ln.split()] for ln in BVH.splitlines()[-2:]])
    b = np.array([[float(x) for x in ln.split()] for ln in back.splitlines()[-2:]])
    # same rotations (angles may differ by an equivalent Euler triple)
    for r in range(2):
        np.testing.assert_allclose(b[r, :3], a[r, :3], atol=1e-6)
        # root channels are listed X, Y, Z: R = Rx Ry Rz, Blender order "ZYX"
        Ma = R.matrix_from_euler(np.radians(a[r, 3:6]), "ZYX")
        Mb = R.matrix_from_euler(np.radians(b[r, 3:6]), "ZYX")
        np.testing.assert_allclose(Ma, Mb, atol=1e-6)
    # the world position of the end site is rotated by the axis change
    from fusion.bvh import read_bvh
    import tempfile, os
    with tempfile.TemporaryDirectory() as d:
        pz, py = os.path.join(d, "z.bvh"), os.path.join(d, "y.bvh")
        open(pz, "w").write(BVH)
        open(py, "w").write(up)
        Pz = read_bvh(pz).positions(scale=1.0)
        Py = read_bvh(py).positions(scale=1.0)
    np.testing.assert_allclose(Py, Pz @ bvh_axes.Z_TO_Y.T, atol=1e-5)
    with pytest.raises(TakeError, match="channels"):
        bvh_axes.z_up_to_y_up(BVH.replace("5.0 -40.0 60.0", "5.0"))
