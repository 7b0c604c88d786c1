"""Lean keys: keep only the keyframes the motion needs, within a distance tolerance.

A bake (:class:`fusion.armature.ArmatureBake`) keys every bone on every frame. An animator who
edits the result by hand wants few keys, so this module picks, per bone, the frames whose
rotation keys and whose location keys must stay, such that the armature played back from the
reduced keys moves every bone head and every bone tail less than ``tolerance`` (default
1 mm, in Blender units) away from where the full bake puts it, on every frame.

What "played back" means is modelled on Blender's evaluation of what ``operators/bake.py``
writes: LINEAR keys, so each F-curve is linearly interpolated between kept keys; quaternion
components are interpolated one by one and the result normalised (Blender normalises
``rotation_quaternion`` before building the bone matrix); then forward kinematics
(:func:`fusion.armature.forward_kinematics`). The Blender test measures the same bound on the
real evaluated armature.

Method, in two steps:

1. Per channel (one bone's rotation, or its location), a Ramer-Douglas-Peucker split on the
   channel's own effect: a rotation error of angle theta at bone j moves its whole subtree
   rigidly about j's head, by at most ``2 sin(theta / 2) * R_j`` where ``R_j`` is the
   farthest head or tail of the subtree from j's head; a location error moves the subtree by
   its length. Each channel gets ``share * tolerance`` of the budget.
2. Exact check: play back every channel from its kept keys, run forward kinematics and
   measure every head and tail against the full bake. Where a point is off by more than the
   tolerance on frame t, frame t is keyed on every channel of that point's chain (which makes
   the point exact on t), and the check runs again until nothing is off. So the bound holds
   whatever ``share`` is; ``share`` only trades key count against rounds.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .armature import ArmatureBake, forward_kinematics
from .errors import TakeError

DEFAULT_TOLERANCE_M = 0.001
# Budget of one channel in step 1, as a fraction of the tolerance. Chains have up to ~12
# keyed channels, but their errors rarely add up in the same direction; step 2 repairs the
# frames where they do. Chosen on the tuning take (docs/blender.md, "Lean keys").
DEFAULT_SHARE = 0.5
LONG_SEGMENT = 256


@dataclass
class KeyPlan:
    """Which frames (0-based indices into the bake) keep a key, per bone and channel."""
    rotation: list          # J sorted int arrays: rotation_quaternion keys
    location: list          # J sorted int arrays: location keys (empty: location not keyed)
    tolerance: float        # the bound asked for (Blender units)
    max_error: float        # the largest head/tail distance to the full bake, measured
    n_frames: int
    rounds: int             # exact-check rounds that were needed

    @property
    def n_keys(self) -> int:
        """Keyframes written (one per component: 4 per rotation key, 3 per location key)."""
        return 4 * sum(len(r) for r in self.rotation) + 3 * sum(len(x) for x in self.location)

    def n_keys_full(self, b: ArmatureBake) -> int:
        """Keyframes the full bake writes (every keyed channel on every frame)."""
        return (4 * len(b.rig.names) + 3 * len(b.keyed_locations())) * b.n_frames


def interpolate(frames, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` (T, ...) through the samples at ``frames`` (sorted
    indices including 0 and T - 1): what a LINEAR F-curve with those keys plays back."""
    values = np.asarray(values, dtype=np.float64)
    T = values.shape[0]
    k = np.asarray(frames, dtype=np.int64)
    if len(k) == T:
        return values.copy()
    t = np.arange(T)
    s = np.clip(np.searchsorted(k, t, side="right") - 1, 0, len(k) - 2)
    a, b = k[s], k[s + 1]
    w = ((t - a) / np.maximum(b - a, 1)).reshape((T,) + (1,) * (values.ndim - 1))
    return values[a] + (values[b] - values[a]) * w


def bone_lengths(rig) -> np.ndarray:
    return np.linalg.norm(rig.tails - rig.heads, axis=-1)


def points(rig, quaternions: np.ndarray, locations: np.ndarray) -> np.ndarray:
    """(T, 2J, 3): every bone's head then every bone's tail, in armature space, for pose
    channels as Blender evaluates them (quaternions normalised)."""
    q = quaternions / np.linalg.norm(quaternions, axis=-1, keepdims=True)
    M = forward_kinematics(rig, q, locations)
    heads = M[..., :3, 3]
    tails = heads + M[..., :3, 1] * bone_lengths(rig)[None, :, None]
    return np.concatenate([heads, tails], axis=1)


def playback(b: ArmatureBake, plan: KeyPlan):
    """(quaternions, locations) as the reduced keys play them back."""
    q = np.empty_like(b.quaternions)
    loc = np.array(b.locations, dtype=np.float64, copy=True)
    for j in range(len(b.rig.names)):
        q[:, j] = interpolate(plan.rotation[j], b.quaternions[:, j])
        if len(plan.location[j]):
            loc[:, j] = interpolate(plan.location[j], b.locations[:, j])
    return q, loc


def _subtrees(parents) -> list:
    """Per bone: the bones of its subtree (itself included)."""
    J = len(parents)
    out = [[j] for j in range(J)]
    for j in range(J):
        p = parents[j]
        while p >= 0:
            out[p].append(j)
            p = parents[p]
    return out


def _chains(parents) -> list:
    """Per bone: itself and its ancestors."""
    out = []
    for j in range(len(parents)):
        c, p = [j], parents[j]
        while p >= 0:
            c.append(p)
            p = parents[p]
        out.append(c)
    return out


def _segment_error(v: np.ndarray, kind: str, lever: float, a, b, t) -> np.ndarray:
    """Error at frames ``t`` of the straight segments ``a -> b`` (arrays of equal length)
    through a channel's samples ``v`` (T, 4) quaternions or (T, 3) locations."""
    w = ((t - a) / (b - a))[:, None]
    vi = v[a] + (v[b] - v[a]) * w
    if kind == "location":
        return np.linalg.norm(vi - v[t], axis=-1)
    vi /= np.linalg.norm(vi, axis=-1, keepdims=True)
    d = np.minimum(np.abs(np.sum(vi * v[t], axis=-1)), 1.0)
    return 2.0 * np.sqrt(np.maximum(0.0, 1.0 - d * d)) * lever    # 2 sin(theta / 2) * lever


def _rdp(v: np.ndarray, kind: str, lever: float, tol: float) -> np.ndarray:
    """Frames kept by a Ramer-Douglas-Peucker split of one channel: every segment is split at
    its worst frame until no frame is off by more than ``tol``. All segments of one level
    of the split are handled in one vectorised step (a noisy channel keeps most frames, and
    one numpy call per segment would cost seconds on a long take)."""
    T = v.shape[0]
    keep = np.zeros(T, dtype=bool)
    keep[0] = keep[T - 1] = True
    a, b = np.array([0]), np.array([T - 1])
    while len(a):
        n = b - a - 1
        a, b, n = a[n > 0], b[n > 0], n[n > 0]
        if not len(a):
            break
        starts = np.cumsum(n) - n
        seg = np.repeat(np.arange(len(a)), n)
        t = np.repeat(a, n) + 1 + (np.arange(int(n.sum())) - np.repeat(starts, n))
        e = _segment_error(v, kind, lever, np.repeat(a, n), np.repeat(b, n), t)
        worst = np.maximum.reduceat(e, starts)
        # the first frame of each segment that reaches its worst error
        first = np.full(len(a), len(e))
        hit = np.flatnonzero(e >= worst[seg])
        np.minimum.at(first, seg[hit], hit)
        split = worst > tol
        # a long segment that must split splits in the middle: smooth periodic motion
        # otherwise splits near an end again and again, a hundred levels deep on a long take
        # (any split point keeps the bound; this costs at most one key per LONG_SEGMENT frames)
        m = np.where(n > LONG_SEGMENT, (a + b) // 2, t[np.minimum(first, len(t) - 1)])[split]
        keep[m] = True
        a, b = np.concatenate([a[split], m]), np.concatenate([m, b[split]])
    return np.flatnonzero(keep)


def reduce_keys(b: ArmatureBake, tolerance: float = DEFAULT_TOLERANCE_M,
                share: float = DEFAULT_SHARE, max_rounds: int = 200) -> KeyPlan:
    """The fewest-keys plan this method finds that keeps every bone head and tail within
    ``tolerance`` of the full bake ``b`` on every frame (see the module docstring)."""
    tolerance = float(tolerance)
    if not np.isfinite(tolerance) or tolerance <= 0:
        raise TakeError(f"key reduction tolerance must be > 0, got {tolerance}")
    if not 0 < share <= 1:
        raise TakeError(f"key reduction share must be in (0, 1], got {share}")
    rig = b.rig
    T, J = b.n_frames, len(rig.names)
    q_full = np.asarray(b.quaternions, dtype=np.float64)
    l_full = np.asarray(b.locations, dtype=np.float64)
    keyed_loc = set(b.keyed_locations())
    if T <= 2:
        every = np.arange(T)
        return KeyPlan([every.copy() for _ in range(J)],
                       [every.copy() if j in keyed_loc else np.zeros(0, np.int64)
                        for j in range(J)], tolerance, 0.0, T, 0)
    full = points(rig, q_full, l_full)                     # (T, 2J, 3)
    heads, tails = full[:, :J], full[:, J:]
    subtree = _subtrees(rig.parents)
    tau = share * tolerance
    rot, loc = [], []
    for j in range(J):
        sub = subtree[j]
        reach = np.concatenate([heads[:, sub], tails[:, sub]], axis=1) - heads[:, j:j + 1]
        lever = float(np.linalg.norm(reach, axis=-1).max())
        rot.append(_rdp(q_full[:, j], "rotation", lever, tau))
        loc.append(_rdp(l_full[:, j], "location", 0.0, tau) if j in keyed_loc
                   else np.zeros(0, np.int64))
    chains = _chains(rig.parents)
    rot_mask = np.zeros((J, T), bool)
    loc_mask = np.zeros((J, T), bool)
    for j in range(J):
        rot_mask[j, rot[j]] = True
        if len(loc[j]):
            loc_mask[j, loc[j]] = True
    rounds = 0
    while True:
        plan = KeyPlan([np.flatnonzero(m) for m in rot_mask],
                       [np.flatnonzero(loc_mask[j]) if j in keyed_loc else np.zeros(0, np.int64)
                        for j in range(J)], tolerance, 0.0, T, rounds)
        err = np.linalg.norm(points(rig, *playback(b, plan)) - full, axis=-1)   # (T, 2J)
        plan.max_error = float(err.max())
        bad_t, bad_p = np.nonzero(err > tolerance)
        if not len(bad_t):
            return plan
        rounds += 1
        if rounds > max_rounds:     # never seen; keying every frame is always exact
            rot_mask[:] = True
            loc_mask[sorted(keyed_loc)] = True
            continue
        for t, p in zip(bad_t.tolist(), bad_p.tolist()):
            for c in chains[p % J]:         # the point's bone (head or tail) and ancestors
                rot_mask[c, t] = True
                if c in keyed_loc:
                    loc_mask[c, t] = True
