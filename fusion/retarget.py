"""Retargeting: drive another character's armature with a motion, by body *segment*.

Pure numpy (no bpy, no mathutils). operators/retarget.py reads the two armatures into
:class:`RigSpec` values (names, parents, rest matrices, rotation modes and the constraints
that matter), calls :func:`retarget` and writes the channels it returns as keys.

Segments, not names
-------------------
Both armatures are described by a *bone map*: bone name -> segment (:data:`SEGMENTS`).
Our fused armature names its bones after their head joints ("ShoulderLeft" is the upper
arm, "HipLeft" the thigh), so name-matching mappers get it wrong; :func:`detect_map` knows
the Kinect joint sets, Mixamo (``mixamorig:``), Rigify (its FK controls, or DEF bones for a
rig without controls), the Unreal Engine mannequin and CMU/BVH names. ``spine`` and ``neck``
are chains (any number of bones, e.g. Spine/Spine1/Spine2 or spine_01..05); every other
segment is one bone (a chain of twist bones also works: they all take the segment's frame).

Landmarks and segment frames
----------------------------
From the mapped bones' heads and tails we read the same anatomical landmarks on both
skeletons (hip/knee/ankle/toe, shoulder/elbow/wrist/hand end, pelvis = mid-hips, neck base,
head) and build for every segment a frame: primary axis = the segment's direction (e.g.
shoulder -> elbow), secondary = its twist reference, made the same way on both skeletons:
the limb's hinge normal (upper x lower direction, blended with the torso's forward so a
straight limb does not spin), the shoulder or hip line for the torso, the shin for the foot.
Spine and neck chains are matched by arc length: a target bone spanning 30-60 % of its
spine takes the direction of the source's spine between 30 % and 60 %.

Rest-pose differences
---------------------
A target bone's world rotation at frame t is ``F_src(t) @ G_tgt^T @ R_rest``: ``G_tgt`` is the
frame the *target's* rest landmarks give for the segment, so the per-bone offset absorbs any
difference of rest pose (T-pose vs A-pose), bone roll or bone axis, and the same world
limb directions are reproduced. Twist comes from the source's hinge plane, never from a
swing-only shortest arc, so forearms do not candy-wrap. Clavicles use the source's change
from its own rest (their landmarks differ between rigs: sternum vs neck base).

Root, feet, floor
-----------------
Positions map by ``M(p) = o_tgt + k (p - o_src)`` with ``k`` the ratio of leg lengths (thigh
+ shin) and ``o`` the rest pelvis over the floor. The root-location bone (the hips, or
Rigify's torso) is placed so the pelvis lands on ``M(source pelvis)``. With ``foot_ik`` the
thigh and shin are solved by two-bone IK so each ankle lands on ``M(source ankle)``: a
planted source foot stays planted (skate is scaled by exactly ``k``, none is added), at the
price of small thigh/shin direction changes where the leg proportions differ. ``in_place``
removes the horizontal root motion; ``root_motion`` keys a ground-level root bone with the
pelvis' horizontal path (game engines) instead of the hips; ``floor`` shifts the motion so
the low percentile of the feet sits on the target's rest floor.

Rig evaluation
--------------
Channels are solved bone by bone in dependency order against an evaluation of the target
rig that follows Blender's pose maths (``pose = parent_pose @ inv(parent_rest) @ rest @
basis``) and the constraint types rigs such as Rigify use between their controls (Copy
Transforms in world or local space, Copy Rotation/Location in world space, Armature).
Other constraints with influence on a bone the solve depends on are reported as warnings:
the result there may be off, and the operator says so.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field

import numpy as np

from .armature import _frame, _unit, make_continuous, matrix_from_quat, quat_from_matrix
from .errors import TakeError
from .joints import JOINT_SETS

SIDES = ("l", "r")
LIMBS = ("clavicle", "upper_arm", "forearm", "hand", "thigh", "shin", "foot")
SEGMENTS = ("root", "torso", "hips", "spine", "chest", "neck", "head") + tuple(
    f"{s}_{side}" for side in SIDES for s in LIMBS)
CHAINS = ("spine", "neck")
# segments whose world direction the checks compare (tests, docs)
MEASURED = ("upper_arm", "forearm", "thigh", "shin")
TWIST_FALLBACK = 0.15          # weight of the torso's forward in a limb's hinge normal
FLOOR_PERCENTILE = 2.0
MAP_FORMAT = "skeleton-fusion-bone-map"


# ----------------------------------------------------------------------------------------
# bone-map detection

def _side_names(pattern: str, side: str) -> list:
    """Expand {S} (Left/Right), {s} (l/r), {D} (L/R) in a pattern for one side."""
    S = "Left" if side == "l" else "Right"
    return [pattern.replace("{S}", S).replace("{s}", side).replace("{D}", side.upper())]


def _pattern_table(central: dict, limbs: dict) -> dict:
    """segment -> list of candidate bone names (chains: ordered list of candidates)."""
    out = {k: list(v) for k, v in central.items()}
    for side in SIDES:
        for seg, pats in limbs.items():
            out[f"{seg}_{side}"] = [n for p in pats for n in _side_names(p, side)]
    return out


_MIXAMO = _pattern_table(
    {"hips": ["Hips"], "spine": ["Spine", "Spine1", "Spine2", "Spine3"],
     "neck": ["Neck", "Neck1"], "head": ["Head"]},
    {"clavicle": ["{S}Shoulder"], "upper_arm": ["{S}Arm"], "forearm": ["{S}ForeArm"],
     "hand": ["{S}Hand"], "thigh": ["{S}UpLeg"], "shin": ["{S}Leg"], "foot": ["{S}Foot"]})
_CMU = _pattern_table(
    {"hips": ["Hips", "hip", "Pelvis"],
     "spine": ["LowerBack", "Spine", "Spine1", "Spine2", "Spine3", "Chest", "Chest2"],
     "neck": ["Neck", "Neck1", "Neck2"], "head": ["Head"]},
    {"clavicle": ["{S}Shoulder", "{S}Collar", "{S}Clavicle"],
     "upper_arm": ["{S}Arm", "{S}UpArm", "{S}UpperArm"],
     "forearm": ["{S}ForeArm", "{S}LowArm", "{S}Forearm", "{S}LowerArm"],
     "hand": ["{S}Hand", "{S}Wrist"], "thigh": ["{S}UpLeg", "{S}Thigh", "{S}UpperLeg"],
     "shin": ["{S}Leg", "{S}LowLeg", "{S}Shin", "{S}LowerLeg"], "foot": ["{S}Foot", "{S}Ankle"]})
_UE = _pattern_table(
    {"root": ["root"], "hips": ["pelvis"],
     "spine": ["spine_01", "spine_02", "spine_03", "spine_04", "spine_05"],
     "neck": ["neck_01", "neck_02", "neck"], "head": ["head"]},
    {"clavicle": ["clavicle_{s}"], "upper_arm": ["upperarm_{s}"], "forearm": ["lowerarm_{s}"],
     "hand": ["hand_{s}"], "thigh": ["thigh_{s}"], "shin": ["calf_{s}"], "foot": ["foot_{s}"]})
# Rigify's generated rig: animators key its FK controls (IK/FK switched to FK by the action)
_RIGIFY_FK = _pattern_table(
    {"root": ["root"], "torso": ["torso"], "hips": ["hips"], "chest": ["chest"],
     "neck": ["neck"], "head": ["head"]},
    {"clavicle": ["shoulder.{D}"], "upper_arm": ["upper_arm_fk.{D}"],
     "forearm": ["forearm_fk.{D}"], "hand": ["hand_fk.{D}"], "thigh": ["thigh_fk.{D}"],
     "shin": ["shin_fk.{D}"], "foot": ["foot_fk.{D}"]})
# Rigify deform bones (a rig exported without its controls); .001 are twist bones
_RIGIFY_DEF = _pattern_table(
    {"hips": ["DEF-spine"], "spine": ["DEF-spine.001", "DEF-spine.002", "DEF-spine.003"],
     "neck": ["DEF-spine.004", "DEF-spine.005"], "head": ["DEF-spine.006"]},
    {"clavicle": ["DEF-shoulder.{D}"], "upper_arm": ["DEF-upper_arm.{D}", "DEF-upper_arm.{D}.001"],
     "forearm": ["DEF-forearm.{D}", "DEF-forearm.{D}.001"], "hand": ["DEF-hand.{D}"],
     "thigh": ["DEF-thigh.{D}", "DEF-thigh.{D}.001"], "shin": ["DEF-shin.{D}", "DEF-shin.{D}.001"],
     "foot": ["DEF-foot.{D}"]})


def _kinect_table(js) -> dict:
    """The fused armature of a Kinect joint set: bones are named after their head joint."""
    n = js.names
    if js.name == "kinect_v1":
        central = {"hips": ["HipCenter"], "spine": ["Spine"], "neck": ["ShoulderCenter"],
                   "head": ["Head"]}
    elif js.name == "kinect_v2":
        central = {"hips": ["SpineBase"], "spine": ["SpineMid"],
                   "neck": ["SpineShoulder", "Neck"], "head": ["Head"]}
    else:
        central = {"hips": ["PELVIS"], "spine": ["SPINE_NAVEL", "SPINE_CHEST"],
                   "neck": ["NECK"], "head": ["HEAD"]}
    if js.name == "azure_kinect":
        limbs = {"clavicle": ["CLAVICLE_{U}"], "upper_arm": ["SHOULDER_{U}"],
                 "forearm": ["ELBOW_{U}"], "hand": ["WRIST_{U}"], "thigh": ["HIP_{U}"],
                 "shin": ["KNEE_{U}"], "foot": ["ANKLE_{U}"]}
    else:
        limbs = {"upper_arm": ["Shoulder{S}"], "forearm": ["Elbow{S}"], "hand": ["Wrist{S}"],
                 "thigh": ["Hip{S}"], "shin": ["Knee{S}"], "foot": ["Ankle{S}"]}
    out = {k: list(v) for k, v in central.items()}
    for side in SIDES:
        U = "LEFT" if side == "l" else "RIGHT"
        for seg, pats in limbs.items():
            out[f"{seg}_{side}"] = [p.replace("{U}", U).replace("{S}", "Left" if side == "l"
                                                                else "Right") for p in pats]
    assert all(b in n for v in out.values() for b in v), js.name
    return out


RIG_KINDS = ("kinect_v1", "kinect_v2", "azure_kinect", "rigify", "rigify_def", "mixamo",
             "unreal", "cmu")


def _table(kind: str) -> dict:
    if kind in JOINT_SETS:
        return _kinect_table(JOINT_SETS[kind])
    return {"rigify": _RIGIFY_FK, "rigify_def": _RIGIFY_DEF, "mixamo": _MIXAMO,
            "unreal": _UE, "cmu": _CMU}[kind]


def _mixamo_prefix(names) -> "str | None":
    for n in names:
        m = re.match(r"^(mixamorig\d*:)", n)
        if m:
            return m.group(1)
    return None


def _apply_table(table: dict, names: list, prefix: str = "", fold_case: bool = False) -> dict:
    """bone -> segment for every candidate of ``table`` present in ``names``."""
    have = {(n.lower() if fold_case else n): n for n in names}
    out = {}
    for seg, cands in table.items():
        for c in cands:
            key = prefix + c
            key = key.lower() if fold_case else key
            if key in have and have[key] not in out:
                out[have[key]] = seg
                if seg not in CHAINS:
                    break
    return out


def _score(m: dict) -> int:
    core = {"hips", "upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r", "thigh_l",
            "thigh_r", "shin_l", "shin_r"}
    return len(core & set(m.values()))


def detect_map(names, parents=None) -> tuple:
    """(rig kind, {bone name: segment}) from an armature's bone names.

    ``parents`` (parent index per bone, -1 for roots) is used to order chains and to check
    that a chain is a chain; names alone decide the kind. Raises TakeError when no known
    naming scheme covers the arms, legs and hips (the user then maps bones in the panel)."""
    names = list(names)
    cands = []
    for js in JOINT_SETS.values():
        if set(js.names) <= set(names):
            cands.append((js.name, _apply_table(_table(js.name), names)))
    if "torso" in names and "upper_arm_fk.L" in names:
        cands.append(("rigify", _apply_table(_RIGIFY_FK, names)))
    if "DEF-upper_arm.L" in names:
        cands.append(("rigify_def", _apply_table(_RIGIFY_DEF, names)))
    pre = _mixamo_prefix(names)
    if pre is not None:
        cands.append(("mixamo", _apply_table(_MIXAMO, names, prefix=pre)))
    cands.append(("unreal", _apply_table(_UE, names, fold_case=True)))
    cands.append(("cmu", _apply_table(_CMU, names, fold_case=True)))
    best = max(cands, key=lambda c: _score(c[1]))   # first of the best (order = priority)
    if _score(best[1]) < 9:
        missing = sorted({"hips", "upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r",
                          "thigh_l", "thigh_r", "shin_l", "shin_r"} - set(best[1].values()))
        raise TakeError(f"could not recognise the bone names (tried Kinect, Rigify, Mixamo, "
                        f"Unreal, CMU/BVH): no bone found for {', '.join(missing)}; map the "
                        f"bones by hand in the Retarget panel or load a bone-map preset")
    return best[0], best[1]


def validate_map(bone_map: dict, names) -> dict:
    """A clean copy of ``bone_map`` for an armature with bones ``names`` (TakeError if a
    bone is missing or a segment unknown; single segments mapped once)."""
    names = set(names)
    out, seen = {}, {}
    for bone, seg in bone_map.items():
        if not seg:
            continue
        if seg not in SEGMENTS:
            raise TakeError(f"bone map: unknown segment {seg!r} for bone {bone!r} "
                            f"(expected one of: {', '.join(SEGMENTS)})")
        if bone not in names:
            raise TakeError(f"bone map: the armature has no bone {bone!r}")
        if seg in seen and seg not in CHAINS and not _chainable(seg):
            raise TakeError(f"bone map: segment {seg} is mapped twice ({seen[seg]!r} and "
                            f"{bone!r})")
        seen.setdefault(seg, bone)
        out[bone] = seg
    return out


def _chainable(seg: str) -> bool:
    # limb segments may carry twist bones (Rigify DEF .001 bones)
    return seg.rsplit("_", 1)[0] in ("upper_arm", "forearm", "thigh", "shin")


def map_to_json(kind: str, bone_map: dict) -> str:
    return json.dumps({"format": MAP_FORMAT, "version": 1, "rig": kind,
                       "bones": {b: s for b, s in bone_map.items()}}, indent=1)


def map_from_json(text: str, path=None) -> tuple:
    """(rig kind, {bone: segment}) from a preset's text (TakeError naming the file)."""
    try:
        d = json.loads(text)
    except ValueError as e:
        raise TakeError(f"not a JSON bone map: {e}", path) from None
    if not isinstance(d, dict) or d.get("format") != MAP_FORMAT:
        raise TakeError(f"not a bone-map preset (expected \"format\": \"{MAP_FORMAT}\")", path)
    bones = d.get("bones")
    if not isinstance(bones, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                              for k, v in bones.items()):
        raise TakeError("bone map: \"bones\" must map bone names to segment names", path)
    for b, s in bones.items():
        if s and s not in SEGMENTS:
            raise TakeError(f"bone map: unknown segment {s!r} for bone {b!r}", path)
    return str(d.get("rig", "custom")), dict(bones)


def chains(bone_map: dict, names, parents) -> dict:
    """segment -> [bone indices] ordered root-to-tip (by depth in the hierarchy)."""
    names = list(names)
    idx = {n: i for i, n in enumerate(names)}
    depth = []
    for i in range(len(names)):
        d, p = 0, parents[i]
        while p >= 0:
            d, p = d + 1, parents[p]
        depth.append(d)
    out = {}
    for bone, seg in bone_map.items():
        out.setdefault(seg, []).append(idx[bone])
    for seg in out:
        out[seg].sort(key=lambda i: (depth[i], i))
    return out


# ----------------------------------------------------------------------------------------
# rigs

@dataclass
class RigSpec:
    """An armature as plain arrays (armature space).

    ``constraints[b]`` lists dicts with keys type, subtarget (bone name, '' for none),
    influence, owner_space, target_space, mix_mode, targets ([(bone, weight)] for
    ARMATURE), use_x/use_y/use_z (COPY_ROTATION/LOCATION). Only the ones with influence
    matter."""
    names: list
    parents: list
    rest: np.ndarray                         # (B, 4, 4) Bone.matrix_local
    lengths: np.ndarray                      # (B,)
    inherit_rotation: list = None
    constraints: list = None
    rotation_modes: list = None

    def __post_init__(self):
        B = len(self.names)
        self.rest = np.asarray(self.rest, dtype=np.float64).reshape(B, 4, 4)
        self.lengths = np.asarray(self.lengths, dtype=np.float64).reshape(B)
        self.parents = [int(p) for p in self.parents]
        if self.inherit_rotation is None:
            self.inherit_rotation = [True] * B
        if self.constraints is None:
            self.constraints = [[] for _ in range(B)]
        if self.rotation_modes is None:
            self.rotation_modes = ["QUATERNION"] * B
        self.index = {n: i for i, n in enumerate(self.names)}

    def heads(self):
        return self.rest[:, :3, 3]

    def tails(self):
        return self.rest[:, :3, 3] + self.rest[:, :3, 1] * self.lengths[:, None]


def _orth(R):
    """Rotations from 3x3 blocks that may carry scale (Gram-Schmidt on Y, then X: a bone's
    Y axis is its direction). Cheap: an SVD per frame and bone would cost more than the
    whole rest of the solve."""
    R = np.array(R, dtype=np.float64, copy=True)
    y = _unit(R[..., :, 1])
    x = R[..., :, 0] - np.sum(R[..., :, 0] * y, axis=-1, keepdims=True) * y
    x = _unit(x)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def _slerp(q0, q1, w):
    """Quaternion slerp (..., 4) towards q1 by weight w (scalar), shortest path."""
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    small = s < 1e-6
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * theta) / np.where(small, 1.0, s))
    b = np.where(small, w, np.sin(w * theta) / np.where(small, 1.0, s))
    q = a * q0 + b * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _blend(M0, M1, w):
    """Blender's matrix interpolation for constraint influence: rotation slerp, location
    lerp (scale ignored: the rigs we solve carry none)."""
    if w >= 1.0 - 1e-9:
        return M1.copy()
    if w <= 1e-9:
        return M0
    out = np.broadcast_to(np.eye(4), M0.shape).copy()
    q = _slerp(quat_from_matrix(_orth(M0[..., :3, :3])), quat_from_matrix(_orth(M1[..., :3, :3])), w)
    out[..., :3, :3] = matrix_from_quat(q)
    out[..., :3, 3] = (1 - w) * M0[..., :3, 3] + w * M1[..., :3, 3]
    return out


SUPPORTED = {"COPY_TRANSFORMS", "COPY_ROTATION", "COPY_LOCATION", "ARMATURE", "COPY_SCALE",
             "LIMIT_SCALE", "MAINTAIN_VOLUME"}        # the last three do nothing to unscaled rigs


def _deps(spec: RigSpec, b: int) -> list:
    out = []
    if spec.parents[b] >= 0:
        out.append(spec.parents[b])
    for c in spec.constraints[b]:
        if c.get("influence", 0.0) <= 0:
            continue
        for t in [c.get("subtarget", "")] + [t for t, _w in c.get("targets", ())]:
            if t and t in spec.index:
                out.append(spec.index[t])
    return out


def eval_order(spec: RigSpec, needed) -> list:
    """Bones ``needed`` and everything they depend on (parents, constraint targets),
    dependencies first."""
    order, state = [], {}

    def visit(b):
        stack = [(b, False)]
        while stack:
            x, done = stack.pop()
            if done:
                if state.get(x) != 2:
                    state[x] = 2
                    order.append(x)
                continue
            if state.get(x):
                if state[x] == 1:
                    continue          # a cycle (Blender would report it): ignore the edge
                continue
            state[x] = 1
            stack.append((x, True))
            for d in _deps(spec, x):
                if not state.get(d):
                    stack.append((d, False))
    for b in needed:
        visit(b)
    return order


class _Evaluator:
    """Pose matrices (T, 4, 4) of a rig's bones, bone by bone (see the module docstring)."""

    def __init__(self, spec: RigSpec, T: int):
        self.spec, self.T = spec, T
        self.inv_rest = np.linalg.inv(spec.rest)
        self.pose = {}
        self.basis = {}
        self.warnings = []

    def base(self, b):
        s = self.spec
        p = s.parents[b]
        if p < 0:
            return np.broadcast_to(s.rest[b], (self.T, 4, 4)).copy()
        M = self.pose[p] @ (self.inv_rest[p] @ s.rest[b])
        if not s.inherit_rotation[b]:
            M[..., :3, :3] = s.rest[b, :3, :3]
        M[..., :3, :3] = _orth(M[..., :3, :3])
        return M

    def finish(self, b, base, basis):
        """Apply ``basis`` (T,4,4 or None = rest) and the bone's constraints."""
        s = self.spec
        self.basis[b] = basis
        P = base if basis is None else base @ basis
        for c in s.constraints[b]:
            w = float(c.get("influence", 0.0))
            if w <= 0:
                continue
            typ = c["type"]
            tgt = s.index.get(c.get("subtarget", ""))
            if typ == "COPY_TRANSFORMS" and tgt is not None \
                    and c.get("mix_mode", "REPLACE") == "REPLACE":
                if c.get("owner_space") == "LOCAL" and c.get("target_space") == "LOCAL":
                    tb = self.basis.get(tgt)
                    own = basis if basis is not None else np.broadcast_to(np.eye(4), P.shape)
                    tb = np.broadcast_to(np.eye(4), P.shape) if tb is None else tb
                    P = base @ _blend(own, tb, w)
                elif c.get("owner_space", "WORLD") == "WORLD" and c.get("target_space", "WORLD") == "WORLD":
                    P = _blend(P, self.pose[tgt], w)
                else:
                    self._warn(b, c)
            elif typ == "COPY_ROTATION" and tgt is not None and c.get("owner_space", "WORLD") == "WORLD" \
                    and c.get("target_space", "WORLD") == "WORLD" and c.get("mix_mode", "REPLACE") == "REPLACE" \
                    and all(c.get(k, True) for k in ("use_x", "use_y", "use_z")):
                M = P.copy()
                M[..., :3, :3] = self.pose[tgt][..., :3, :3]
                P = _blend(P, M, w)
            elif typ == "COPY_LOCATION" and tgt is not None and c.get("owner_space", "WORLD") == "WORLD" \
                    and all(c.get(k, True) for k in ("use_x", "use_y", "use_z")):
                M = P.copy()
                M[..., :3, 3] = self.pose[tgt][..., :3, 3]
                P = _blend(P, M, w)
            elif typ == "ARMATURE":
                acc = np.zeros_like(P)
                tot = 0.0
                for name, wt in c.get("targets", ()):
                    t = s.index.get(name)
                    if t is None or wt <= 0:
                        continue
                    acc += wt * (self.pose[t] @ self.inv_rest[t]) @ P
                    tot += wt
                if tot > 0:
                    P = _blend(P, acc / tot if tot > 1 else acc + (1 - tot) * P, w)
            elif typ in SUPPORTED:
                pass
            else:
                self._warn(b, c)
        self.pose[b] = P
        return P

    def _warn(self, b, c):
        self.warnings.append(f"bone {self.spec.names[b]}: constraint {c.get('name', c['type'])} "
                             f"({c['type']}) is not reproduced by the retarget solve; the "
                             f"bones that follow it may be off")


def evaluate(spec: RigSpec, quats: dict, locs: dict, needed=None, T=None):
    """Armature-space pose matrices {bone index: (T, 4, 4)} for channels ``quats`` /
    ``locs`` ({bone index: (T, 4) / (T, 3)}, absent = rest), with the constraints above."""
    if T is None:
        T = next(iter(quats.values())).shape[0] if quats else 1
    ev = _Evaluator(spec, T)
    needed = range(len(spec.names)) if needed is None else needed
    for b in eval_order(spec, needed):
        base = ev.base(b)
        basis = None
        if b in quats or b in locs:
            basis = np.tile(np.eye(4), (T, 1, 1))
            if b in quats:
                basis[:, :3, :3] = matrix_from_quat(quats[b])
            if b in locs:
                basis[:, :3, 3] = locs[b]
        ev.finish(b, base, basis)
    return ev.pose, ev.warnings


# ----------------------------------------------------------------------------------------
# landmarks and segment frames

def _point_on(poly, u):
    """Point at arc fraction ``u`` of polylines ``poly`` (T, K, 3)."""
    seg = np.linalg.norm(np.diff(poly, axis=1), axis=-1)          # (T, K-1)
    cum = np.concatenate([np.zeros((poly.shape[0], 1)), np.cumsum(seg, axis=1)], axis=1)
    total = np.maximum(cum[:, -1:], 1e-12)
    s = cum / total
    k = np.clip(np.sum(s[:, 1:-1] < u, axis=1), 0, poly.shape[1] - 2)
    rows = np.arange(poly.shape[0])
    s0, s1 = s[rows, k], s[rows, k + 1]
    a = np.where(s1 - s0 > 1e-12, (u - s0) / np.maximum(s1 - s0, 1e-12), 0.0)
    out = poly[rows, k] + a[:, None] * (poly[rows, k + 1] - poly[rows, k])
    return out


def _arc_fractions(points):
    """(K,) arc-length fractions of a polyline (K, 3)."""
    d = np.linalg.norm(np.diff(points, axis=0), axis=-1)
    c = np.concatenate([[0.0], np.cumsum(d)])
    return c / max(c[-1], 1e-12)


@dataclass
class Landmarks:
    pts: dict            # name -> (T, 3)
    spine: np.ndarray    # (T, K, 3) pelvis, spine bone heads..., neck base
    neck: np.ndarray     # (T, K, 3) neck base, neck bone heads..., head


def landmarks(heads, tails, segs: dict) -> Landmarks:
    """Anatomical landmarks from mapped bones' heads/tails (T, B, 3); ``segs`` from
    :func:`chains`. Raises TakeError when the legs or arms are not mapped."""
    def need(seg):
        if seg not in segs:
            raise TakeError(f"bone map has no bone for segment {seg}")
        return segs[seg]
    p = {}
    for side in SIDES:
        p[f"hip_{side}"] = heads[:, need(f"thigh_{side}")[0]]
        p[f"knee_{side}"] = heads[:, need(f"shin_{side}")[0]]
        if f"foot_{side}" in segs:
            p[f"ankle_{side}"] = heads[:, segs[f"foot_{side}"][0]]
            p[f"toe_{side}"] = tails[:, segs[f"foot_{side}"][-1]]
        else:
            p[f"ankle_{side}"] = tails[:, segs[f"shin_{side}"][-1]]
            p[f"toe_{side}"] = p[f"ankle_{side}"] + 0.1 * _unit(p[f"ankle_{side}"] - p[f"knee_{side}"])
        p[f"shoulder_{side}"] = heads[:, need(f"upper_arm_{side}")[0]]
        p[f"elbow_{side}"] = heads[:, need(f"forearm_{side}")[0]]
        if f"hand_{side}" in segs:
            p[f"wrist_{side}"] = heads[:, segs[f"hand_{side}"][0]]
            p[f"hand_{side}"] = tails[:, segs[f"hand_{side}"][-1]]
        else:
            p[f"wrist_{side}"] = tails[:, segs[f"forearm_{side}"][-1]]
            p[f"hand_{side}"] = p[f"wrist_{side}"] + 0.05 * _unit(p[f"wrist_{side}"] - p[f"elbow_{side}"])
        if f"clavicle_{side}" in segs:
            p[f"clavicle_{side}"] = heads[:, segs[f"clavicle_{side}"][0]]
    p["pelvis"] = 0.5 * (p["hip_l"] + p["hip_r"])
    shoulders = 0.5 * (p["shoulder_l"] + p["shoulder_r"])
    if "neck" in segs:
        p["neck_base"] = heads[:, segs["neck"][0]]
    else:
        p["neck_base"] = shoulders
    if "head" in segs:
        p["head"] = heads[:, segs["head"][0]]
        p["head_end"] = tails[:, segs["head"][-1]]
    elif "neck" in segs:
        p["head"] = tails[:, segs["neck"][-1]]
    else:
        p["head"] = p["neck_base"] + 0.15 * _unit(p["neck_base"] - p["pelvis"])
    for side in SIDES:
        p.setdefault(f"clavicle_{side}", p["neck_base"])
    spine_pts = [p["pelvis"]] + [heads[:, b] for b in segs.get("spine", [])] + [p["neck_base"]]
    neck_pts = [p["neck_base"]] + [heads[:, b] for b in segs.get("neck", [])[1:]] + [p["head"]]
    return Landmarks(p, np.stack(spine_pts, axis=1), np.stack(neck_pts, axis=1))


def _hinge(a, b, c, fwd):
    """Hinge normal of the limb a-b-c blended with the anatomical fallback cross(y, fwd)."""
    y = _unit(b - a)
    n = np.cross(y, _unit(c - b)) + TWIST_FALLBACK * np.cross(y, fwd)
    return n


def segment_frames(L: Landmarks, spans: dict) -> dict:
    """segment key -> (T, 3, 3) frames. ``spans``: chain bone key -> (chain, u0, u1)."""
    p = L.pts
    up = _unit(p["neck_base"] - p["pelvis"])
    left_hip = p["hip_l"] - p["hip_r"]
    left_sh = p["shoulder_l"] - p["shoulder_r"]
    fwd_hips = _unit(np.cross(_unit(left_hip), up))
    fwd_chest = _unit(np.cross(_unit(left_sh), up))
    F = {}
    low = _point_on(L.spine, 0.3) - p["pelvis"]
    F["hips"] = _frame(_unit(low), left_hip)
    F["torso"] = F["hips"]
    F["chest"] = _frame(_unit(p["neck_base"] - _point_on(L.spine, 0.5)), left_sh)
    F["head"] = _frame(_unit(p["head"] - p["neck_base"]), left_sh)
    for key, (chain, u0, u1) in spans.items():
        poly = L.spine if chain == "spine" else L.neck
        y = _unit(_point_on(poly, u1) - _point_on(poly, u0))
        um = 0.5 * (u0 + u1)
        s = (1 - um) * left_hip + um * left_sh if chain == "spine" else left_sh
        F[key] = _frame(y, s)
    for side in SIDES:
        sh, el, wr, ha = (p[f"{k}_{side}"] for k in ("shoulder", "elbow", "wrist", "hand"))
        n = _hinge(sh, el, wr, fwd_chest)
        F[f"upper_arm_{side}"] = _frame(_unit(el - sh), n)
        F[f"forearm_{side}"] = _frame(_unit(wr - el), n)
        F[f"hand_{side}"] = _frame(_unit(ha - wr), n)
        F[f"clavicle_{side}"] = _frame(_unit(sh - p[f"clavicle_{side}"]), up)
        hi, kn, an, to = (p[f"{k}_{side}"] for k in ("hip", "knee", "ankle", "toe"))
        n = _hinge(hi, kn, an, -fwd_hips)
        F[f"thigh_{side}"] = _frame(_unit(kn - hi), n)
        F[f"shin_{side}"] = _frame(_unit(an - kn), n)
        F[f"foot_{side}"] = _frame(_unit(to - an), kn - an)
        F[f"leg_normal_{side}"] = n
    return F


def chain_spans(L_rest: Landmarks, segs: dict) -> dict:
    """Target chain bone index -> (chain, u0, u1) from the rest landmarks."""
    out = {}
    for chain in CHAINS:
        bones = segs.get(chain, [])
        if not bones:
            continue
        poly = L_rest.spine[0] if chain == "spine" else L_rest.neck[0]
        u = _arc_fractions(poly)
        # spine: points = pelvis, bone heads..., neck base; bone i spans points i+1..i+2
        # neck: points = neck base (= head of bone 0), heads of bones 1.., head; bone i spans i..i+1
        off = 1 if chain == "spine" else 0
        for i, b in enumerate(bones):
            u0 = u[i + off]
            u1 = u[i + off + 1] if i + off + 1 < len(u) else 1.0
            if u1 - u0 < 1e-3:
                u0, u1 = max(0.0, u0 - 0.05), min(1.0, u1 + 0.05)
            out[b] = (chain, float(u0), float(u1))
    return out


# ----------------------------------------------------------------------------------------
# rotations for export: quaternion -> Euler in Blender's orders

_AXES = {"X": 0, "Y": 1, "Z": 2}


def euler_from_matrix(R, order: str = "XYZ"):
    """(..., 3, 3) rotations -> (..., 3) Euler angles (x, y, z) in Blender's ``order``
    (XYZ means X applied first: R = Rz @ Ry @ Rx). Angles are unwrapped along axis 0."""
    R = np.asarray(R, dtype=np.float64)
    i, j, k = (_AXES[c] for c in order)
    # permutation sending axes (i, j, k) to (0, 1, 2); odd permutations flip the signs
    P = np.zeros((3, 3))
    P[0, i] = P[1, j] = P[2, k] = 1.0
    parity = np.linalg.det(P)
    Rp = P @ R @ P.T
    a2 = np.arcsin(np.clip(-Rp[..., 2, 0], -1.0, 1.0))
    a1 = np.arctan2(Rp[..., 2, 1], Rp[..., 2, 2])
    a3 = np.arctan2(Rp[..., 1, 0], Rp[..., 0, 0])
    # an odd permutation is a reflection: it conjugates each axis rotation to minus its angle
    ang = np.stack([a1, a2, a3], axis=-1) * (-1.0 if parity < 0 else 1.0)
    out = np.empty_like(ang)
    out[..., i], out[..., j], out[..., k] = ang[..., 0], ang[..., 1], ang[..., 2]
    if out.ndim >= 2 and out.shape[0] > 1:
        out = np.unwrap(out, axis=0)
    return out


def matrix_from_euler(e, order: str = "XYZ"):
    """(..., 3) Euler angles (x, y, z) -> (..., 3, 3), ``order`` as in Blender."""
    e = np.asarray(e, dtype=np.float64)
    R = np.broadcast_to(np.eye(3), e.shape[:-1] + (3, 3)).copy()
    for ax in order:
        a = e[..., _AXES[ax]]
        c, s = np.cos(a), np.sin(a)
        M = np.zeros(e.shape[:-1] + (3, 3))
        i = _AXES[ax]
        j, k = (i + 1) % 3, (i + 2) % 3
        M[..., i, i] = 1.0
        M[..., j, j] = c
        M[..., k, k] = c
        M[..., j, k] = -s
        M[..., k, j] = s
        R = M @ R
    return R


def bone_matrix(head, tail, z_ref=(0.0, 0.0, 1.0), roll_deg: float = 0.0):
    """4x4 rest matrix of a bone from head to tail: local Z = ``z_ref`` made orthogonal to
    the bone, then rolled by ``roll_deg`` about the bone (for building test rigs)."""
    head, tail = np.asarray(head, float), np.asarray(tail, float)
    y = _unit(tail - head)
    z = np.asarray(z_ref, float) - np.dot(z_ref, y) * y
    if np.linalg.norm(z) < 1e-6:
        z = np.cross(y, [1.0, 0.0, 0.0])
    z = z / np.linalg.norm(z)
    x = np.cross(y, z)
    r = np.radians(roll_deg)
    x, z = np.cos(r) * x - np.sin(r) * z, np.sin(r) * x + np.cos(r) * z
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = x, y, z, head
    return M


def axis_angle_from_quat(q):
    q = np.asarray(q, dtype=np.float64)
    w = np.clip(q[..., 0], -1.0, 1.0)
    ang = 2 * np.arccos(w)
    s = np.sqrt(np.maximum(1 - w * w, 0.0))
    ax = np.where(s[..., None] > 1e-8, q[..., 1:] / np.maximum(s[..., None], 1e-8), [0.0, 1.0, 0.0])
    return np.concatenate([ang[..., None], ax], axis=-1)


# ----------------------------------------------------------------------------------------
# the retarget

@dataclass
class RetargetOptions:
    in_place: bool = False
    root_motion: bool = False        # horizontal root path on a ground 'root' bone
    floor: bool = True
    foot_ik: bool = True             # planted ankles on the scaled source ankles: no new skate
    fps: float = 30.0                # frame rate (for the foot-plant speed thresholds)
    up: tuple = (0.0, 0.0, 1.0)      # world up in the target's armature space


@dataclass
class RetargetResult:
    quats: dict                      # target bone index -> (T, 4) local rotations
    locs: dict                       # bone index -> (T, 3) pose locations
    scale: float                     # leg-length ratio k
    warnings: list = field(default_factory=list)
    mapped: dict = field(default_factory=dict)       # bone index -> segment
    pose: dict = field(default_factory=dict)         # bone index -> (T, 4, 4) (solved)
    ankle_goals: dict = field(default_factory=dict)  # side -> (T, 3)
    floor_shift: float = 0.0
    plant: dict = field(default_factory=dict)        # side -> (T,) foot-plant weight


def _heads_tails(spec: RigSpec, pose: dict, bones):
    T = next(iter(pose.values())).shape[0]
    B = len(spec.names)
    H = np.zeros((T, B, 3))
    Tl = np.zeros((T, B, 3))
    for b in bones:
        M = pose[b]
        H[:, b] = M[:, :3, 3]
        Tl[:, b] = M[:, :3, 3] + M[:, :3, 1] * spec.lengths[b]
    return H, Tl


def source_landmarks(spec: RigSpec, bone_map: dict, quats: dict, locs: dict,
                     to_target: np.ndarray = None):
    """(posed landmarks, rest landmarks, segments) of a source rig from its channels;
    positions mapped by ``to_target`` (4x4: source armature -> target armature space)."""
    segs = chains(bone_map, spec.names, spec.parents)
    bones = sorted({b for v in segs.values() for b in v})
    pose, _w = evaluate(spec, quats, locs, needed=bones)
    H, Tl = _heads_tails(spec, pose, bones)
    Hr, Tr = spec.heads()[None], spec.tails()[None]
    if to_target is not None:
        A = np.asarray(to_target, dtype=np.float64)
        H, Tl, Hr, Tr = (x @ A[:3, :3].T + A[:3, 3] for x in (H, Tl, Hr, Tr))
    return landmarks(H, Tl, segs), landmarks(Hr, Tr, segs), segs


PLANT_SPEED = (0.15, 0.5)    # m/s for a 0.9 m leg: the plant threshold stays in here


def plant_weight(ankle, leg_length, fps):
    """(T,) 1 where an ankle is planted, 0 where it moves, smooth in between.

    Speeds are made relative to the leg length (as for a 0.9 m leg). Planted means slower
    than ``lo`` = 1.5 x the take's 10th-percentile ankle speed, kept within 0.15-0.5 m/s:
    tracking jitter moves a "still" Kinect ankle by a few mm per frame, so the threshold
    follows the take's own floor of speeds, but a foot that never stops is never planted;
    the weight falls to 0 at 2 lo."""
    T = ankle.shape[0]
    if T < 3:
        return np.ones(T)
    v = np.linalg.norm(np.gradient(ankle, axis=0), axis=-1) * float(fps) * (0.9 / leg_length)
    v = np.convolve(np.pad(v, 1, mode="edge"), np.ones(3) / 3.0, mode="valid")
    lo = float(np.clip(1.5 * np.percentile(v, 10), *PLANT_SPEED))
    w = np.clip((2.0 * lo - v) / lo, 0.0, 1.0)
    k = np.ones(5) / 5.0                 # a short box filter: jitter does not flicker
    return np.clip(np.convolve(np.pad(w, 2, mode="edge"), k, mode="valid"), 0.0, 1.0)


def _leg_length(p, side):
    return (np.linalg.norm(p[f"knee_{side}"] - p[f"hip_{side}"], axis=-1)
            + np.linalg.norm(p[f"ankle_{side}"] - p[f"knee_{side}"], axis=-1))


def _apply3(R, v):
    return np.einsum("...ij,...j->...i", R, v)


def _swing(a, b):
    """(T, 3, 3) shortest rotations taking unit vectors a to b (Rodrigues)."""
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    K = np.zeros(a.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    f = (1.0 / np.maximum(1.0 + c, 1e-9))[..., None, None]
    return np.eye(3) + K + K @ K * f


def _two_bone(hip, goal, L1, L2, bend):
    """Knee and ankle of the leg hip -> goal with lengths L1, L2, the knee on the side of
    ``bend`` (a direction, made perpendicular to the hip-goal line)."""
    v = goal - hip
    d = np.linalg.norm(v, axis=-1, keepdims=True)
    u = v / np.maximum(d, 1e-9)
    d = np.clip(d, abs(L1 - L2) + 1e-6, L1 + L2 - 1e-6)
    b = _unit(bend - np.sum(bend * u, axis=-1, keepdims=True) * u)
    ca = (L1 * L1 + d * d - L2 * L2) / (2 * L1 * d)
    sa = np.sqrt(np.maximum(1 - ca * ca, 0.0))
    knee = hip + L1 * (ca * u + sa * b)
    ankle = hip + d * u
    return knee, ankle


def _vertical(v, up):
    """Component of ``v`` along ``up``, keeping the last axis (..., 1)."""
    return np.sum(v * up, axis=-1, keepdims=True)


@dataclass
class _Positions:
    """Where the target's pelvis and planted ankles go (module docstring, Root, feet)."""
    k: float
    pelvis_rest: np.ndarray      # (3,) the target's rest pelvis
    pelvis: np.ndarray           # (T, 3) goal of the pelvis
    ankles: dict                 # side -> (T, 3) goal of each ankle
    plant: dict                  # side -> (T,) foot-plant weight
    floor_shift: float


def _positions(S, S_rest, R_rest, o, up) -> _Positions:
    """M(p) = o_tgt + k (p - o_src) plus the in-place and floor shifts, applied to the
    source's pelvis and ankles."""
    ls = np.mean([_leg_length(S_rest.pts, s)[0] for s in SIDES])
    lt = np.mean([_leg_length(R_rest.pts, s)[0] for s in SIDES])
    if not (ls > 1e-6 and lt > 1e-6):
        raise TakeError("cannot retarget: a leg of the source or the target has no length")
    k = float(lt / ls)

    def floor_of(P):
        return min(float(np.min(_vertical(P.pts[f"{n}_{s}"][:1], up)))
                   for n in ("ankle", "toe") for s in SIDES)
    fs, ft = floor_of(S_rest), floor_of(R_rest)
    ps0, pt0 = S_rest.pts["pelvis"][0], R_rest.pts["pelvis"][0]
    o_s = ps0 - _vertical(ps0, up) * up + fs * up
    o_t = pt0 - _vertical(pt0, up) * up + ft * up

    def M(P):
        return o_t + k * (P - o_s)
    shift = np.zeros_like(S.pts["pelvis"])
    if o.in_place:
        d = M(S.pts["pelvis"]) - pt0
        shift -= d - _vertical(d, up) * up
    floor_shift = 0.0
    if o.floor:
        lows = np.min(np.stack([_vertical(M(S.pts[f"{n}_{s}"]) + shift, up)[:, 0]
                                for n in ("ankle", "toe") for s in SIDES]), axis=0)
        # the target's own rest gap between the floor and its lowest foot landmark is kept
        floor_shift = float(np.percentile(lows, FLOOR_PERCENTILE) - ft)
        shift -= floor_shift * up
    return _Positions(k, pt0, M(S.pts["pelvis"]) + shift,
                      {s: M(S.pts[f"ankle_{s}"]) + shift for s in SIDES},
                      {s: plant_weight(S.pts[f"ankle_{s}"], ls, o.fps) for s in SIDES},
                      floor_shift)


def _leg_frames(Fs, hip, lengths, ankle_goal, plant, side, up):
    """(thigh frame, shin frame) (T, 3, 3): the source's leg directions from the target's
    hip, swung about the hip so the ankle lands horizontally on ``ankle_goal`` where the
    foot is planted (``plant`` weight). Horizontal only: the height gap is no skate. A swing,
    not a two-bone IK bend: the knee keeps the source's bend (bending would turn the jitter
    of tracked leg lengths into knee angles)."""
    L1, L2 = lengths
    n = Fs[f"leg_normal_{side}"]
    d1, d2 = Fs[f"thigh_{side}"][:, :, 1], Fs[f"shin_{side}"][:, :, 1]
    fk_ankle = hip + L1 * d1 + L2 * d2
    gap = ankle_goal - fk_ankle
    goal = fk_ankle + plant[:, None] * (gap - _vertical(gap, up) * up)
    Rs = _swing(_unit(fk_ankle - hip), _unit(goal - hip))
    n = _apply3(Rs, n)
    return _frame(_apply3(Rs, d1), n), _frame(_apply3(Rs, d2), n)


class _Solve:
    """The per-bone state of one retarget: frames of both skeletons, the target's rest
    frames, positions, and which bone carries which channel."""

    def __init__(self, S, S_rest, R_rest, tgt, tsegs, spans, pos, o, up):
        keys = {("chain", b): v for b, v in spans.items()}
        self.Fs = segment_frames(S, keys)
        self.Fs_rest = segment_frames(S_rest, keys)
        self.G = segment_frames(R_rest, keys)
        self.tgt, self.pos, self.up, self.spans = tgt, pos, up, spans
        self.mapped = {b: seg for seg, bones in tsegs.items() for b in bones}
        self.loc_bone = next((tsegs[g][0] for g in ("torso", "hips") if g in tsegs), None)
        if self.loc_bone is None:
            raise TakeError("bone map has no hips (or Rigify torso) bone to carry the root motion")
        self.root_bone = tsegs["root"][0] if "root" in tsegs and o.root_motion else None
        if o.root_motion and self.root_bone is None:
            raise TakeError("root motion on a root bone: the target has no bone mapped to "
                            "'root' (a bone on the ground above the hips, e.g. 'root')")
        self.ik = o.foot_ik and all(len(tsegs.get(f"{g}_{s}", [])) == 1
                                    for g in ("thigh", "shin") for s in SIDES)
        P = R_rest.pts
        self.leg_lengths = {s: (np.linalg.norm(P[f"knee_{s}"][0] - P[f"hip_{s}"][0]),
                                np.linalg.norm(P[f"ankle_{s}"][0] - P[f"knee_{s}"][0]))
                            for s in SIDES}
        self.legs = {}

    def rotation(self, b, base):
        """(T, 3, 3) world rotation of mapped bone ``b`` (None: keep the rest pose)."""
        seg, R0 = self.mapped[b], self.tgt.rest[b, :3, :3]
        if seg == "root":
            return None
        if self.ik and seg.split("_")[0] in ("thigh", "shin"):
            side = seg[-1]
            if seg.startswith("thigh"):
                self.legs[f"thigh_{side}"], self.legs[f"shin_{side}"] = _leg_frames(
                    self.Fs, base[:, :3, 3], self.leg_lengths[side],
                    self.pos.ankles[side], self.pos.plant[side], side, self.up)
            return self.legs[seg] @ np.swapaxes(self.G[seg], -1, -2)[0] @ R0
        key = ("chain", b) if b in self.spans else seg
        if key not in self.Fs:
            return None                       # the source has no such segment: rest pose
        if seg.startswith("clavicle"):
            return self.Fs[key] @ np.swapaxes(self.Fs_rest[key], -1, -2) @ R0
        return self.Fs[key] @ np.swapaxes(self.G[key], -1, -2)[0] @ R0

    def head(self, b):
        """(T, 3) where the location-keyed bone ``b``'s head goes, or None."""
        pos, up = self.pos, self.up
        if b == self.root_bone:
            hp = pos.pelvis - pos.pelvis_rest
            return self.tgt.rest[b, :3, 3] + (hp - _vertical(hp, up) * up)
        if b == self.loc_bone:
            Dh = self.Fs["hips"] @ np.swapaxes(self.G["hips"], -1, -2)[0]
            return pos.pelvis + np.einsum("tij,j->ti", Dh, self.tgt.rest[b, :3, 3] - pos.pelvis_rest)
        return None


_NO_OVERRIDE = ("COPY_SCALE", "LIMIT_SCALE", "MAINTAIN_VOLUME")


def retarget(src: RigSpec, src_map: dict, src_quats: dict, src_locs: dict,
             tgt: RigSpec, tgt_map: dict, options: RetargetOptions = None,
             src_to_tgt: np.ndarray = None) -> RetargetResult:
    """Solve the target's channels so it performs the source's motion (module docstring).

    ``src_quats`` / ``src_locs``: the source's pose channels per frame ({bone index: (T,4) /
    (T,3)}); ``src_to_tgt``: 4x4 from the source's armature space to the target's."""
    o = options or RetargetOptions()
    up = _unit(np.asarray(o.up, dtype=np.float64))
    S, S_rest, _ssegs = source_landmarks(src, src_map, src_quats, src_locs, src_to_tgt)
    T = S.spine.shape[0]
    tsegs = chains(tgt_map, tgt.names, tgt.parents)
    R_rest = landmarks(tgt.heads()[None], tgt.tails()[None], tsegs)
    pos = _positions(S, S_rest, R_rest, o, up)
    sv = _Solve(S, S_rest, R_rest, tgt, tsegs, chain_spans(R_rest, tsegs), pos, o, up)
    warnings = []
    ev = _Evaluator(tgt, T)
    quats, locs = {}, {}
    for b in eval_order(tgt, list(sv.mapped)):
        base = ev.base(b)
        if b not in sv.mapped:
            ev.finish(b, base, None)
            continue
        if any(c.get("influence", 0) > 0 and c["type"] not in _NO_OVERRIDE
               for c in tgt.constraints[b]):
            warnings.append(f"bone {tgt.names[b]} is mapped but has constraints that override "
                            f"its keys")
        Rb = base[:, :3, :3]
        basis = np.tile(np.eye(4), (T, 1, 1))
        Rw = sv.rotation(b, base)
        if Rw is not None:
            quats[b] = make_continuous(quat_from_matrix(np.swapaxes(Rb, -1, -2) @ Rw))
            basis[:, :3, :3] = matrix_from_quat(quats[b])
        elif sv.mapped[b] != "root":
            quats[b] = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
        head = sv.head(b)
        if head is not None:
            locs[b] = np.einsum("tji,tj->ti", Rb, head - base[:, :3, 3])
            basis[:, :3, 3] = locs[b]
        ev.finish(b, base, basis)
    warnings.extend(ev.warnings)
    for b in quats:
        if not np.isfinite(quats[b]).all():
            raise TakeError(f"retarget produced non-finite rotations for {tgt.names[b]}")
    return RetargetResult(quats, locs, pos.k, list(dict.fromkeys(warnings)), sv.mapped, ev.pose,
                          pos.ankles, pos.floor_shift, pos.plant if sv.ik else {})


# ----------------------------------------------------------------------------------------
# checks shared by tests and the benchmark

def segment_directions(L: Landmarks) -> dict:
    """Unit world directions (T, 3) of the limbs the checks compare, plus spine and neck."""
    p = L.pts
    out = {"spine": _unit(p["neck_base"] - p["pelvis"]), "neck": _unit(p["head"] - p["neck_base"])}
    for s in SIDES:
        out[f"upper_arm_{s}"] = _unit(p[f"elbow_{s}"] - p[f"shoulder_{s}"])
        out[f"forearm_{s}"] = _unit(p[f"wrist_{s}"] - p[f"elbow_{s}"])
        out[f"thigh_{s}"] = _unit(p[f"knee_{s}"] - p[f"hip_{s}"])
        out[f"shin_{s}"] = _unit(p[f"ankle_{s}"] - p[f"knee_{s}"])
    return out


def angle_errors(A: dict, B: dict) -> dict:
    """Per key: (T,) angles in degrees between unit directions of A and B."""
    out = {}
    for k in A:
        if k in B:
            d = np.clip(np.sum(A[k] * B[k], axis=-1), -1.0, 1.0)
            out[k] = np.degrees(np.arccos(d))
    return out
