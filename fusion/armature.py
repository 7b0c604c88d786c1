"""From fused joint positions to an armature: rest pose, bone rolls, per-frame rotations.

Pure numpy (no bpy, no mathutils): the Blender layer (operators/bake.py) only copies the
arrays computed here into edit bones and F-curves, so everything can be tested headless.

Conventions
-----------
* World conversion. Kinect world space is y-up (metres); Blender is z-up. We use the proper
  rotation (x, y, z)_kinect -> (-x, z, y)_blender (det +1, no mirroring; the same as the raw
  importer, operators/import_raw.py), times ``scale``: a sensor looks along Blender +Y, so an
  actor facing the reference sensor faces -Y as Blender characters do. Then we
  shift z so the floor estimated from the feet lies at z = 0 (see :func:`estimate_floor`).
  ``up_axis="Z"`` takes data that is already z-up unchanged.
* Rig. One bone per joint, named after the joint, with its *head at the joint* (the BVH
  convention: Blender's BVH exporter writes bone heads as joints). The tail points at the
  joint's primary child (the central child for torso joints, else the first child in SDK
  order); leaf bones get a short tail continuing their parent's direction. Bones are not
  connected, so heads may carry a location residual (below).
* Rest pose: a T-pose built from the take's MEDIAN bone lengths, actor facing -Y with its
  left on +X (Blender's front view convention), feet on z = 0. Rolls: a bone's local Z axis
  is world +Z projected off the bone for lateral / forward bones and world -Y (forward) for
  vertical bones; left and right bones are mirror images as Blender's Symmetrize makes them.
* Rotations: per bone and frame, the world rotation that takes the bone's rest frame to a
  frame built from the observed primary direction (head -> primary child) and a secondary
  axis that fixes the twist: the left-minus-right children line for branching torso joints
  (hips line at the root, shoulder line at the chest), the shoulder line for the other
  central bones, and the limb plane (normal of this bone and the next) for arms and legs,
  blended with the torso's transported rest normal so a straight limb does not spin.
  Quaternions (w, x, y, z) are made sign-continuous over time (q and -q are the same
  rotation; we flip so consecutive quaternions have a dot product >= 0).
* Faithfulness. Real bone lengths vary frame to frame (tracking noise), while a rig has one
  rest length. ``residuals=True`` (default) keys a small per-bone location (in Blender's pose
  bone space) so every head lands exactly on the fused joint; ``residuals=False`` keys only
  the root location, so heads follow forward kinematics at the median lengths (exact in
  direction, off by the length deviation).
* Gaps (NaN: no sensor saw the joint) are filled for baking by linear interpolation over
  time per joint and coordinate, holding the nearest value before the first / after the last
  observation; a joint never observed is placed at its parent plus the rest offset.
  ``ArmatureBake.filled`` marks the filled samples.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from .errors import TakeError
from .joints import JointSet

# Kinect world (y up) -> Blender world (z up): a proper rotation, documented above.
KINECT_TO_BLENDER = np.array([[-1.0, 0.0, 0.0],
                              [0.0, 0.0, 1.0],
                              [0.0, 1.0, 0.0]])
UP_AXES = ("Y", "Z")
FORWARD = np.array([0.0, -1.0, 0.0])     # the rest pose faces -Y
DEFAULT_BONE_M = 0.10                    # length for a bone never seen with both ends
FLOOR_PERCENTILE = 2.0                   # low percentile of foot heights = the floor
_EPS = 1e-9
_TWIST_FALLBACK = 0.15                   # weight of the transported rest normal for limbs


# ----------------------------------------------------------------------------------------
# small vectorised helpers

def _norm(v):
    return np.linalg.norm(v, axis=-1, keepdims=True)


def _unit(v, fallback=None):
    """Unit vectors; where |v| is ~0 use ``fallback`` (broadcast), else leave zeros."""
    n = _norm(v)
    ok = n > _EPS
    out = np.where(ok, v / np.where(ok, n, 1.0), 0.0)
    if fallback is not None:
        out = np.where(ok, out, np.broadcast_to(fallback, out.shape))
    return out


def _frame(y, s):
    """Right-handed frames (..., 3, 3) with columns (a, y, a x y), a = s orthogonalised."""
    a = s - np.sum(s * y, axis=-1, keepdims=True) * y
    a = _unit(a)
    # s parallel to y: pick any perpendicular (cannot happen with the blended secondaries
    # except on degenerate input; keeps the maths finite)
    bad = (_norm(a) < 0.5)[..., 0]
    if bad.any():
        alt = np.cross(y[bad], np.array([0.0, 0.0, 1.0]))
        alt2 = np.cross(y[bad], np.array([1.0, 0.0, 0.0]))
        alt = np.where(_norm(alt) > 1e-3, alt, alt2)
        a[bad] = _unit(alt)
    b = np.cross(a, y)
    return np.stack([a, y, b], axis=-1)


def _apply(R, v):
    """R (..., 3, 3) @ v (..., 3)."""
    return np.einsum("...ij,...j->...i", R, v)


def quat_from_matrix(R):
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) as (w, x, y, z)."""
    R = np.asarray(R, dtype=np.float64)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    # Shepperd: use the largest of 4w^2, 4x^2, 4y^2, 4z^2 for numerical stability
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    with np.errstate(invalid="ignore", divide="ignore"):
        s0 = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2
        q0 = np.stack([0.25 * s0, (m21 - m12) / s0, (m02 - m20) / s0, (m10 - m01) / s0], -1)
        s1 = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-300)) * 2
        q1 = np.stack([(m21 - m12) / s1, 0.25 * s1, (m01 + m10) / s1, (m02 + m20) / s1], -1)
        s2 = np.sqrt(np.maximum(1.0 + m11 - m00 - m22, 1e-300)) * 2
        q2 = np.stack([(m02 - m20) / s2, (m01 + m10) / s2, 0.25 * s2, (m12 + m21) / s2], -1)
        s3 = np.sqrt(np.maximum(1.0 + m22 - m00 - m11, 1e-300)) * 2
        q3 = np.stack([(m10 - m01) / s3, (m02 + m20) / s3, (m12 + m21) / s3, 0.25 * s3], -1)
    for i, qi in enumerate((q0, q1, q2, q3)):
        sel = k == i
        q[sel] = qi[sel]
    q /= _norm(q)
    return q


def matrix_from_quat(q):
    """Quaternions (..., 4) (w, x, y, z) -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / _norm(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def make_continuous(q):
    """Flip signs along axis 0 (time) so that dot(q[t], q[t-1]) >= 0 everywhere."""
    q = np.array(q, dtype=np.float64, copy=True)
    if q.shape[0] < 2:
        return q
    d = np.sum(q[1:] * q[:-1], axis=-1)
    flip = np.where(d < 0, -1.0, 1.0)
    sign = np.concatenate([np.ones((1,) + flip.shape[1:]), np.cumprod(flip, axis=0)], axis=0)
    return q * sign[..., None]


# ----------------------------------------------------------------------------------------
# world conversion, floor, gaps

def world_rotation(up_axis: str = "Y", scale: float = 1.0) -> np.ndarray:
    """3x3 linear map from the take's world to Blender's (rotation times scale)."""
    if up_axis not in UP_AXES:
        raise TakeError(f"up axis must be one of {UP_AXES}, got {up_axis!r}")
    if not (np.isfinite(scale) and scale > 0):
        raise TakeError(f"scale must be a positive number, got {scale!r}")
    R = KINECT_TO_BLENDER if up_axis == "Y" else np.eye(3)
    return R * float(scale)


def foot_joints(joint_set: JointSet) -> tuple:
    """Indices of the joints nearest the floor (feet, then ankles as a fallback)."""
    out = []
    for role in ("foot_l", "foot_r", "ankle_l", "ankle_r"):
        out.append(joint_set.named(role))
    return tuple(out)


def estimate_floor(z: np.ndarray, joint_set: JointSet, percentile: float = FLOOR_PERCENTILE):
    """Floor height from the feet: a low percentile of the foot joints' heights.

    ``z`` (T, J) heights in the up direction, NaN where missing. A percentile rather than the
    minimum so a few glitched frames (a foot jumping below the floor) do not sink the actor.
    Falls back to the ankles, then to every joint, when the feet were never seen.
    """
    js = foot_joints(joint_set)
    for cols in (js[:2], js[2:], tuple(range(z.shape[1]))):
        v = z[:, list(cols)]
        v = v[np.isfinite(v)]
        if v.size:
            return float(np.percentile(v, percentile))
    raise TakeError("no joint has a position in any frame: nothing to bake")


def fill_gaps(positions: np.ndarray):
    """Linear interpolation over time of NaN samples, per joint and coordinate.

    Returns (filled (T, J, 3), was_missing (T, J) bool). Before the first / after the last
    observation the nearest observed value is held; joints never observed stay NaN (the
    caller places them from the rig).
    """
    p = np.array(positions, dtype=np.float64, copy=True)
    T = p.shape[0]
    missing = ~np.isfinite(p).all(axis=-1)
    t = np.arange(T, dtype=np.float64)
    for j in np.nonzero(missing.any(axis=0))[0]:
        ok = ~missing[:, j]
        if not ok.any():
            p[:, j] = np.nan
            continue
        for k in range(3):
            p[:, j, k] = np.interp(t, t[ok], p[ok, j, k])
    return p, missing


# ----------------------------------------------------------------------------------------
# the rig

def _side(name: str) -> int:
    n = name.lower()
    if "left" in n:
        return 1
    if "right" in n:
        return -1
    return 0


def _rest_direction(name: str, parent_name: str) -> np.ndarray:
    """Direction from the parent joint to this joint in the T-pose (Blender axes)."""
    s = _side(name)
    n = name.lower().replace("_", "")
    p = parent_name.lower().replace("_", "") if parent_name else ""
    if "thumb" in n:
        d = (0.5 * s, -1.0, 0.0)
    elif "clavicle" in n:
        d = (s, 0.0, 0.0)
    elif "shoulder" in n and s:
        d = (s, 0.0, 0.0) if "clavicle" in p else (s, 0.0, -0.25)
    elif any(k in n for k in ("elbow", "wrist", "hand")):
        d = (s, 0.0, 0.0)                      # hand, handtip: T-pose, arms straight out
    elif "hip" in n and s:
        d = (s, 0.0, -0.7)
    elif "knee" in n or "ankle" in n:
        d = (0.0, 0.0, -1.0)
    elif "foot" in n:
        d = (0.0, -1.0, -0.4)
    elif "nose" in n:
        d = (0.0, -1.0, -0.2)
    elif "eye" in n:
        d = (0.4 * s, -1.0, 0.2)
    elif "ear" in n:
        d = (s, 0.0, 0.0)
    else:                                       # spine, neck, head, shoulder centre
        d = (0.0, 0.0, 1.0)
    d = np.asarray(d, dtype=np.float64)
    return d / np.linalg.norm(d)


def _topo_order(parents) -> list:
    order, seen = [], set()
    kids = {}
    for i, p in enumerate(parents):
        kids.setdefault(p, []).append(i)
    stack = list(reversed(kids.get(-1, [])))
    while stack:
        j = stack.pop()
        if j in seen:
            continue
        seen.add(j)
        order.append(j)
        stack.extend(reversed(kids.get(j, [])))
    if len(order) != len(parents):
        raise TakeError("joint hierarchy is not a tree rooted at one joint")
    return order


def median_bone_lengths(positions: np.ndarray, joint_set: JointSet) -> np.ndarray:
    """(J,) median distance joint-parent over frames with both ends seen (root: 0)."""
    L = np.zeros(len(joint_set))
    for j, p in enumerate(joint_set.parents):
        if p < 0:
            continue
        d = np.linalg.norm(positions[:, j] - positions[:, p], axis=-1)
        d = d[np.isfinite(d)]
        L[j] = float(np.median(d)) if d.size else np.nan
    return L


@dataclass
class Rig:
    """The rest pose: per bone head, tail and armature-space matrix (columns X, Y, Z)."""
    names: tuple
    parents: tuple
    order: list              # parents before children
    primary: list            # primary child per bone, -1 for leaves
    lengths: np.ndarray      # (J,) median joint-to-parent lengths used
    heads: np.ndarray        # (J, 3)
    tails: np.ndarray        # (J, 3)
    matrices: np.ndarray     # (J, 4, 4) rest matrix in armature space (Bone.matrix_local)

    @property
    def rotations(self):
        return self.matrices[:, :3, :3]

    def local_rest(self) -> np.ndarray:
        """(J, 4, 4): inverse(parent rest) @ rest, identity-parent for the root."""
        out = np.empty_like(self.matrices)
        inv = np.linalg.inv(self.matrices)
        for j, p in enumerate(self.parents):
            out[j] = self.matrices[j] if p < 0 else inv[p] @ self.matrices[j]
        return out


def _primary_child(js: JointSet, j: int) -> int:
    kids = js.children[j]
    if not kids:
        return -1
    if _side(js.names[j]) == 0:
        central = [k for k in kids if _side(js.names[k]) == 0]
        if central:
            return central[0]
    return kids[0]


def build_rig(joint_set: JointSet, lengths: np.ndarray) -> Rig:
    """T-pose rest with the given joint-to-parent lengths, feet on z = 0."""
    names, parents = joint_set.names, joint_set.parents
    J = len(names)
    order = _topo_order(parents)
    L = np.where(np.isfinite(lengths) & (lengths > 1e-4), lengths, DEFAULT_BONE_M)
    heads = np.zeros((J, 3))
    for j in order:
        p = parents[j]
        if p >= 0:
            heads[j] = heads[p] + L[j] * _rest_direction(names[j], names[p])
    feet = list(foot_joints(joint_set)[:2])
    heads[:, 2] -= heads[feet, 2].min()
    primary = [_primary_child(joint_set, j) for j in range(J)]
    tails = np.zeros((J, 3))
    for j in range(J):
        c = primary[j]
        if c >= 0:
            tails[j] = heads[c]
        else:
            p = parents[j]
            d = _rest_direction(names[j], names[p] if p >= 0 else "")
            tails[j] = heads[j] + d * float(np.clip(0.5 * L[j], 0.03, 0.2))
    mats = np.tile(np.eye(4), (J, 1, 1))
    for j in range(J):
        y = tails[j] - heads[j]
        y = y / np.linalg.norm(y)
        ref = FORWARD if abs(y[2]) > 0.7 else np.array([0.0, 0.0, 1.0])
        z = ref - ref.dot(y) * y
        z /= np.linalg.norm(z)
        x = np.cross(y, z)
        mats[j, :3, 0], mats[j, :3, 1], mats[j, :3, 2] = x, y, z
        mats[j, :3, 3] = heads[j]
    return Rig(tuple(names), tuple(parents), order, primary, L, heads, tails, mats)


# ----------------------------------------------------------------------------------------
# secondary (twist) axes

def _kind(js: JointSet, rig: Rig, j: int):
    """How bone j's twist is fixed: ('leaf',), ('pair', lefts, rights), ('central',),
    ('branch', others) (the other children's mean offset), ('limb', a, b, c) meaning the normal of (b - a) x (c - b)."""
    c = rig.primary[j]
    if c < 0:
        return ("leaf",)
    kids = js.children[j]
    lefts = [k for k in kids if _side(js.names[k]) > 0]
    rights = [k for k in kids if _side(js.names[k]) < 0]
    if lefts and rights:
        return ("pair", lefts, rights)
    others = [k for k in kids if k != c]
    if others:     # e.g. a wrist with hand and thumb: the thumb fixes the twist rigidly
        return ("branch", others)
    if _side(js.names[j]) == 0:
        return ("central",)
    g = rig.primary[c]
    if g >= 0:
        return ("limb", j, c, g)
    p = js.parents[j]
    return ("limb", p, j, c)


def _central_ancestor(js: JointSet, j: int) -> int:
    p = js.parents[j]
    while p >= 0 and _side(js.names[p]) != 0:
        p = js.parents[p]
    return p


def _limb_rest_normal(js: JointSet, rig: Rig, kind, j: int) -> np.ndarray:
    a, b, c = kind[1:]
    n = np.cross(_unit(rig.heads[b] - rig.heads[a]), _unit(rig.heads[c] - rig.heads[b]))
    if np.linalg.norm(n) > 0.1:
        return n / np.linalg.norm(n)
    # straight in the T-pose: elbows flex towards the front, knees towards the back
    y = _unit(rig.tails[j] - rig.heads[j])
    is_leg = any(k in js.names[j].lower() for k in ("hip", "knee", "ankle", "foot"))
    n = np.cross(y, -FORWARD if is_leg else FORWARD)
    return n / np.linalg.norm(n)


# ----------------------------------------------------------------------------------------
# the bake

@dataclass
class ArmatureBake:
    joint_set: JointSet
    rig: Rig
    quaternions: np.ndarray      # (T, J, 4) (w, x, y, z) pose-bone rotation_quaternion
    locations: np.ndarray        # (T, J, 3) pose-bone location (bone rest space)
    targets: np.ndarray          # (T, J, 3) Blender-world joint positions (gaps filled)
    filled: np.ndarray           # (T, J) True where the target was interpolated
    world: np.ndarray            # (4, 4) take world -> Blender world (rotation, scale, floor)
    floor: float                 # floor height removed (Blender units, before the shift)
    residuals: bool

    @property
    def n_frames(self) -> int:
        return int(self.quaternions.shape[0])

    def keyed_locations(self) -> list:
        """Bones whose location is keyed: the root, plus every bone with residuals on."""
        return [j for j, p in enumerate(self.rig.parents) if p < 0 or self.residuals]

    def content_hash(self) -> str:
        """A short hash of the baked channels (to recognise the add-on's own action)."""
        h = hashlib.sha1()
        h.update(np.round(self.quaternions, 6).astype(np.float32).tobytes())
        h.update(np.round(self.locations, 6).astype(np.float32).tobytes())
        return h.hexdigest()[:16]


def to_blender_world(positions: np.ndarray, world: np.ndarray) -> np.ndarray:
    return np.asarray(positions, dtype=np.float64) @ world[:3, :3].T + world[:3, 3]


def world_matrix(positions: np.ndarray, joint_set: JointSet, up_axis: str = "Y",
                 scale: float = 1.0, floor: bool = True):
    """(4x4 take-world -> Blender-world, floor height) for these fused positions."""
    M = np.eye(4)
    M[:3, :3] = world_rotation(up_axis, scale)
    z = to_blender_world(positions, M)[..., 2]
    f = estimate_floor(z, joint_set) if floor else 0.0
    M[2, 3] = -f
    return M, f


def camera_matrix(world_from_camera: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Blender object matrix of a sensor camera: Kinect camera space is +z forward, +y up,
    +x left; a Blender camera looks down its local -Z with +Y up and +X right, so the
    local axes map by diag(-1, 1, -1) (a rotation). Scale is removed from the rotation."""
    C = np.diag([-1.0, 1.0, -1.0, 1.0])
    M = world @ np.asarray(world_from_camera, dtype=np.float64) @ C
    R = M[:3, :3]
    u, _, vt = np.linalg.svd(R)
    M[:3, :3] = u @ vt
    return M


def bake(positions: np.ndarray, joint_set: JointSet, up_axis: str = "Y", scale: float = 1.0,
         floor: bool = True, residuals: bool = True, lengths=None, world=None) -> ArmatureBake:
    """Fused positions (T, J, 3) in the take's world (NaN where missing) -> the armature's
    rest pose and per-frame pose-bone channels. See the module docstring for conventions.

    A re-bake onto an existing armature passes its ``lengths`` (the rig's rest) and ``world``
    (the 4x4 conversion with its floor shift) so neither the rest pose nor the floor moves;
    ``up_axis``, ``scale`` and ``floor`` are then ignored."""
    pos = np.asarray(positions, dtype=np.float64)
    J = len(joint_set)
    if pos.ndim != 3 or pos.shape[1:] != (J, 3):
        raise TakeError(f"positions have shape {pos.shape}, expected (frames, {J}, 3)")
    if pos.shape[0] == 0:
        raise TakeError("the fused take has no frames: nothing to bake")
    pos = np.where(np.isfinite(pos), pos, np.nan)
    if world is None:
        W, f = world_matrix(pos, joint_set, up_axis, scale, floor)
    else:
        W = np.asarray(world, dtype=np.float64).reshape(4, 4)
        f = -float(W[2, 3])
    P = to_blender_world(pos, W)
    if not np.isfinite(P).any():
        raise TakeError("no joint has a position in any frame: nothing to bake")
    if lengths is None:
        lengths = median_bone_lengths(P, joint_set)
    elif np.shape(lengths) != (J,):
        raise TakeError(f"rig has {np.size(lengths)} bone lengths, expected {J}")
    rig = build_rig(joint_set, np.asarray(lengths, dtype=np.float64))
    P, missing = fill_gaps(P)
    names, parents = joint_set.names, joint_set.parents
    for j in rig.order:        # never observed: hang from the parent at the rest offset
        if np.isnan(P[0, j, 0]):
            p = parents[j]
            if p < 0:
                raise TakeError(f"the root joint {names[j]} is never observed: cannot bake")
            P[:, j] = P[:, p] + (rig.heads[j] - rig.heads[p])
    T = P.shape[0]
    Rrest = rig.rotations
    Wrot = np.zeros((T, J, 3, 3))      # bone world rotations
    D = np.zeros((T, J, 3, 3))         # world delta rest -> pose per bone
    sh_l, sh_r = joint_set.named("shoulder_l"), joint_set.named("shoulder_r")
    for j in rig.order:
        p = parents[j]
        kind = _kind(joint_set, rig, j)
        if kind[0] == "leaf":
            D[:, j] = D[:, p] if p >= 0 else np.eye(3)
        else:
            c = rig.primary[j]
            y_rest = _unit(rig.heads[c] - rig.heads[j])
            fb = _apply(D[:, p], y_rest) if p >= 0 else y_rest
            y = _unit(P[:, c] - P[:, j], fb)
            if kind[0] == "pair":
                lefts, rights = kind[1], kind[2]
                s = P[:, lefts].mean(axis=1) - P[:, rights].mean(axis=1)
                s_rest = rig.heads[lefts].mean(axis=0) - rig.heads[rights].mean(axis=0)
            elif kind[0] == "branch":
                s = P[:, kind[1]].mean(axis=1) - P[:, j]
                s_rest = rig.heads[kind[1]].mean(axis=0) - rig.heads[j]
            elif kind[0] == "central":
                s = P[:, sh_l] - P[:, sh_r]
                s_rest = rig.heads[sh_l] - rig.heads[sh_r]
            else:
                a, b, cc = kind[1:]
                s_rest = _limb_rest_normal(joint_set, rig, kind, j)
                anc = _central_ancestor(joint_set, j)
                Dref = D[:, anc] if anc >= 0 else np.broadcast_to(np.eye(3), (T, 3, 3))
                s = (np.cross(_unit(P[:, b] - P[:, a]), _unit(P[:, cc] - P[:, b]))
                     + _TWIST_FALLBACK * _apply(Dref, s_rest))
                s_rest = s_rest * (1.0 + _TWIST_FALLBACK)
            if p >= 0:     # a degenerate secondary: carry the parent's twist
                s = np.where(_norm(s) > 1e-6, s, _apply(D[:, p], s_rest))
            Fo = _frame(y, s)
            Fr = _frame(y_rest[None], s_rest[None])[0]
            D[:, j] = Fo @ Fr.T
        Wrot[:, j] = D[:, j] @ Rrest[j]
    # pose-bone channels: P_j = P_parent @ M_j @ Translation(loc) @ Rotation(q)
    M = rig.local_rest()
    quats = np.zeros((T, J, 4))
    locs = np.zeros((T, J, 3))
    for j in rig.order:
        p = parents[j]
        if p < 0:
            Rb = np.broadcast_to(Rrest[j], (T, 3, 3))
            base = np.broadcast_to(rig.heads[j], (T, 3))
        else:
            Rb = Wrot[:, p] @ M[j, :3, :3]
            base = P[:, p] + _apply(Wrot[:, p], M[j, :3, 3])
        Rl = np.swapaxes(Rb, -1, -2) @ Wrot[:, j]
        quats[:, j] = quat_from_matrix(Rl)
        if p < 0 or residuals:
            locs[:, j] = _apply(np.swapaxes(Rb, -1, -2), P[:, j] - base)
    quats = make_continuous(quats)
    return ArmatureBake(joint_set, rig, quats, locs, P, missing, W, f, bool(residuals))


def forward_kinematics(rig: Rig, quaternions: np.ndarray, locations: np.ndarray):
    """Pose-bone channels -> armature-space bone matrices (T, J, 4, 4), computed the way
    Blender does: pose = parent_pose @ inverse(parent_rest) @ rest @ T(loc) @ R(q)."""
    T, J = quaternions.shape[:2]
    L = np.tile(np.eye(4), (T, J, 1, 1))
    L[..., :3, :3] = matrix_from_quat(quaternions)
    L[..., :3, 3] = locations
    M = rig.local_rest()
    out = np.zeros((T, J, 4, 4))
    for j in rig.order:
        p = rig.parents[j]
        out[:, j] = (M[j] @ L[:, j]) if p < 0 else (out[:, p] @ M[j] @ L[:, j])
    return out


def bone_heads(b: ArmatureBake) -> np.ndarray:
    """(T, J, 3) Blender-world heads of the posed bones (the joints)."""
    return forward_kinematics(b.rig, b.quaternions, b.locations)[..., :3, 3]


# the timeline markers' source switches live with the selection; the operators read them here
from .engine.select import source_switches  # noqa: E402,F401
