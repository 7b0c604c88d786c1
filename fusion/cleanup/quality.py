"""Quality of a fused take without ground truth, per joint and frame and for the take.

- ``disagreement_mm`` (T, J): weighted RMS distance of the contributing sensors from the
  fused joint (before the temporal cleanup): how much the views disagree;
- ``jitter_mps2`` (T, J): |acceleration| of the output in excess of a 2 Hz zero-phase
  low-pass of itself (high-frequency shake, m/s^2);
- ``bone_dev_mm`` (T, J): |length of the bone ending at the joint - its median|;
- ``skate_mm`` (T, J): horizontal travel of a Foot joint since the previous frame while in
  contact (0 elsewhere);
- ``registration_mm`` (C,): each sensor's registration residual, and ``sensor_offset_mm``
  (C, T): the mean distance of its joints from the fused ones in each frame;
- ``filled`` (T, J): the value was filled, not measured.

``summarise`` turns them into JSON-ready take-level figures; ``worst_joints`` lists the
frame's worst joints for the panel.
"""
from __future__ import annotations

import numpy as np

from ..parallel import run_beside, thread_map
from ..rigid import finite3, norm3
from .filters import filtfilt
from .feet import foot_slide_mm

QUALITY_KEYS = ("disagreement_mm", "jitter_mps2", "bone_dev_mm", "skate_mm")


def jitter_mps2(pos, fps: float, smooth_hz: float = 2.0, joints=None) -> np.ndarray:
    """(T, J) the jitter; joints: only these joints' (T, len(joints)) (each joint's figure
    is its own: the same numbers as those columns of the whole)."""
    pos = np.asarray(pos, np.float64)
    if joints is not None:
        pos = np.take(pos, joints, axis=1)      # np.take: fancy indexing's copy, faster
    T = pos.shape[0]
    out = np.zeros(pos.shape[:2])
    if T < 3:
        return out
    ok = finite3(pos)
    whole = bool(ok.all())
    filled = pos if whole else np.where(np.isfinite(pos), pos, 0.0)
    r = filled - filtfilt(filled, min(smooth_hz, 0.45 * fps), fps, order=2)
    # the second difference r[t+1] - 2 r[t] + r[t-1] in place (the same operations in the
    # same order as the expression, without its take-long temporaries)
    acc = np.empty_like(r)
    acc[0] = acc[-1] = 0.0
    mid = acc[1:-1]
    np.multiply(r[1:-1], 2, out=mid)
    np.subtract(r[2:], mid, out=mid)
    mid += r[:-2]
    out = norm3(acc)
    out *= fps
    out *= fps
    return out if whole else np.where(ok, out, np.nan)


def bone_dev_mm(pos, parents, joints=None) -> np.ndarray:
    """(T, J) per joint the bone ending there (0 at the root); joints: only these joints'
    bones (the others' columns left 0)."""
    pos = np.asarray(pos, np.float64)
    out = np.zeros(pos.shape[:2])
    idx = [j for j, p in enumerate(parents) if p >= 0 and (joints is None or j in joints)]
    if not idx:
        return out
    # all the bones in one pass: their lengths (T, bones), each bone's median over the take
    L = norm3(np.take(pos, idx, axis=1) - np.take(pos, [parents[j] for j in idx], axis=1))
    if pos.shape[0] >= 600 and np.isfinite(L).all():
        # no NaN: nanmedian is the median (along contiguous rows, one call for them all)
        med = np.median(np.ascontiguousarray(L.T), axis=1)
    else:
        med = np.array([np.nanmedian(L[:, k]) if np.isfinite(L[:, k]).any() else np.nan
                        for k in range(len(idx))])
    d = L - med
    np.abs(d, out=d)
    d *= 1000
    out[:, idx] = d
    return out


def quality(pos, js, fps: float, *, disagreement_m=None, contact=None, up=None,
            sensor_positions=None, registration_mm=None, filled=None, ahead=None,
            disagreement_mm=None) -> dict:
    """The per-joint-and-frame figures (see the module docstring). pos (T, J, 3) final;
    disagreement_m (T, J) from the weighted fusion; contact (T, 2); up (3,);
    sensor_positions (C, T, J, 3) the relabelled world positions each sensor gave; ahead:
    ``quality_ahead`` of an earlier motion whose ``kept`` joints are these final ones
    (the same numbers, less work left here)."""
    pos = np.asarray(pos, np.float64)
    T, J = pos.shape[:2]
    q = {}
    if disagreement_mm is not None:
        # already in mm (``disagreement_in_mm`` of disagreement_m, computed earlier)
        q["disagreement_mm"] = disagreement_mm
    else:
        q["disagreement_mm"] = (np.zeros((T, J)) if disagreement_m is None
                                else disagreement_in_mm(disagreement_m))
    if ahead is not None:
        # the figures of the joints the foot lock left alone were computed beside it
        # (``quality_ahead``): only the moved joints' are computed here
        moved = [j for j in range(J) if j not in ahead.kept]
        jit, off, bd = ahead.jitter, ahead.offset_d, ahead.bone_dev
        def offsets(c0, c1):
            # sensors c0..c1 (each sensor's offsets are its own)
            o = off[c0:c1]
            if moved:
                o[..., moved] = _distances_mm(np.asarray(sensor_positions)[c0:c1], pos,
                                              moved)
            return _mean_over_joints(o)

        def jitter_bones():
            if moved:
                jit[:, moved] = jitter_mps2(pos, fps, joints=moved)
                redo = [j for j in range(J) if j in moved or js.parents[j] in moved]
                bd[:, redo] = bone_dev_mm(pos, js.parents, joints=redo)[:, redo]
        if off is None:
            jitter_bones()
        else:
            # the sensors' offsets in two halves beside the moved joints' jitter and
            # bones: three jobs of about the same size for the pool's two threads
            h = (off.shape[0] + 1) // 2
            r = run_beside(lambda: offsets(0, h), lambda: offsets(h, off.shape[0]),
                           jitter_bones)
            off = np.concatenate([r[0], r[1]])
    else:
        # the jitter (a filter of the whole motion) beside the sensors' offsets: independent
        # take-long numpy work, side by side on the thread pool (the same numbers)
        jit, off = run_beside(
            lambda: jitter_mps2(pos, fps),
            lambda: None if sensor_positions is None else _sensor_offset_mm(sensor_positions,
                                                                            pos))
        bd = bone_dev_mm(pos, js.parents)
    q["jitter_mps2"] = jit
    q["bone_dev_mm"] = bd
    sk = np.zeros((T, J))
    if contact is not None and up is not None:
        s = foot_slide_mm(pos, js, contact, up)
        sk[:, js.named("foot_l")] = s[:, 0]
        sk[:, js.named("foot_r")] = s[:, 1]
    q["skate_mm"] = sk
    q["filled"] = (np.zeros((T, J), bool) if filled is None else np.asarray(filled, bool))
    if off is not None:
        q["sensor_offset_mm"] = off
    if registration_mm is not None:
        q["registration_mm"] = np.asarray(registration_mm, np.float64)
    return q


def disagreement_in_mm(disagreement_m) -> np.ndarray:
    """(T, J) float64 mm: quality's disagreement_mm of the average's disagreement (m)."""
    return np.asarray(disagreement_m, np.float64) * 1000


class Ahead:
    """The quality figures of the joints ``kept`` (see ``quality_ahead``)."""

    def __init__(self, kept, jitter, offset_d, bone_dev):
        self.kept, self.jitter, self.offset_d, self.bone_dev = kept, jitter, offset_d, bone_dev


def quality_ahead(pos, js, fps: float, kept, *, sensor_positions=None) -> Ahead:
    """The take-long part of ``quality`` for the joints ``kept`` (a list), from a motion
    pos (T, J, 3) whose kept joints a later stage leaves as they are (the foot lock moves
    the legs only): it runs beside that stage, and ``quality(..., ahead=)`` adds the moved
    joints'. Per joint each figure is its own, so the numbers are those of ``quality`` on
    the final motion."""
    pos = np.asarray(pos, np.float64)
    T, J = pos.shape[:2]
    kept = [j for j in range(J) if j in set(kept)]
    jit = np.zeros((T, J))
    jit[:, kept] = jitter_mps2(pos, fps, joints=kept)
    off = None
    if sensor_positions is not None:
        # every joint's distances (the moved ones are overwritten later)
        off = _distances_mm(sensor_positions, pos)
    bones = [j for j in kept if js.parents[j] < 0 or js.parents[j] in kept]
    return Ahead(kept, jit, off, bone_dev_mm(pos, js.parents, joints=bones))


def _sensor_offset_mm(sensor_positions, pos) -> np.ndarray:
    """(C, T) the mean distance (mm) of each sensor's joints from the fused ones."""
    return _mean_over_joints(_distances_mm(sensor_positions, pos))


# frames per stretch of the sensors' distances: the (C, frames, J, 3) differences of a
# stretch stay in cache (the whole take's are ~90 MB of temporaries on a 10-minute take)
DIST_FRAMES = 256


def _distances_mm(sensor_positions, pos, joints=None) -> np.ndarray:
    """(C, T, J) |sensor_positions - pos| * 1000 (mm) per sensor, frame and joint; joints:
    only these joints' (C, T, len(joints)). The numbers of the one expression over the
    whole take, a stretch of frames at a time."""
    sp = np.asarray(sensor_positions)
    pos = np.asarray(pos)
    if joints is not None:
        sp, pos = np.take(sp, joints, axis=2), np.take(pos, joints, axis=1)
    C, T, J = sp.shape[:3]
    out = np.empty((C, T, J), np.result_type(sp, pos, 1000.0))
    for a in range(0, T, DIST_FRAMES):
        b = min(a + DIST_FRAMES, T)
        d = norm3(sp[:, a:b] - pos[None, a:b])
        d *= 1000
        out[:, a:b] = d
    return out


def _mean_over_joints(d) -> np.ndarray:
    """(C, T) the mean over the joints (the last axis) of the finite distances d."""
    # the mean over the joints (nanmedian is slow on take-long arrays)
    ok = np.isfinite(d)
    n = ok.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(ok, d, 0).sum(-1) / n, np.nan)


def _nanmedian(a, axis):
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN slices give NaN
        return np.nanmedian(a, axis=axis)


def _f(x):
    x = float(x)
    return round(x, 3) if np.isfinite(x) else None


def _stats(a) -> dict:
    """mean, p95, max of the finite values of a (the summary of one figure)."""
    a = np.asarray(a, np.float64)
    # all finite (the usual case): the array itself, no boolean gather (the same values in
    # the same order)
    fin = a.ravel() if np.isfinite(a).all() else a[np.isfinite(a)]
    return dict(mean=_f(fin.mean()) if fin.size else None,
                p95=_f(np.percentile(fin, 95)) if fin.size else None,
                max=_f(fin.max()) if fin.size else None)


def _per_joint_median(dis, js) -> dict:
    pj = _nanmedian(dis, 0) if dis.size else []
    return {js.names[j]: _f(pj[j]) for j in range(len(pj))}


def summarise_disagreement(disagreement_mm, js) -> dict:
    """The figures of ``summarise`` that read only ``disagreement_mm`` (T, J): it is known
    from the weighted average on, so they can be computed beside the later stages and
    handed to ``summarise(..., ahead=)`` (the same numbers)."""
    dis = np.asarray(disagreement_mm, np.float64)
    return {"disagreement_mm": _stats(dis),
            "disagreement_per_joint_mm": _per_joint_median(dis, js)}


def summarise(q: dict, js, sensor_names=None, contact=None, ahead=None) -> dict:
    """Take-level figures of ``quality``'s output, JSON-ready; ahead: the
    ``summarise_disagreement`` of q's disagreement, computed earlier (else here)."""
    out = {}
    keys = QUALITY_KEYS if ahead is None else tuple(k for k in QUALITY_KEYS if k not in ahead)
    # the figures side by side (each a take-long partition)
    got = dict(zip(keys, thread_map(lambda k: _stats(q[k]), keys)))
    out.update((k, got[k] if k in got else ahead[k]) for k in QUALITY_KEYS)
    bd = np.asarray(q["bone_dev_mm"])
    # per bone standard deviation of the length (mm), the figure the targets quote
    # RMS deviation from the median length: the bone's length spread
    out["bone_std_mm"] = {js.names[j]: _f(np.sqrt(np.nanmean(bd[:, j] ** 2)))
                          if np.isfinite(bd[:, j]).any() else None
                          for j in range(len(js)) if js.parents[j] >= 0}
    if contact is not None:
        c = np.asarray(contact, bool)
        sk = np.asarray(q["skate_mm"])
        feet = [js.named("foot_l"), js.named("foot_r")]
        inside = np.concatenate([sk[c[:, s], f] for s, f in enumerate(feet)])
        out["contact_fraction"] = _f(c.mean()) if c.size else None
        out["skate_in_contact_mm_per_frame"] = _f(inside.mean()) if inside.size else 0.0
    out["filled_fraction"] = _f(np.asarray(q["filled"]).mean()) if np.size(q["filled"]) else 0.0
    out["disagreement_per_joint_mm"] = (
        ahead["disagreement_per_joint_mm"] if ahead is not None
        else _per_joint_median(np.asarray(q["disagreement_mm"], np.float64), js))
    if "registration_mm" in q and sensor_names is not None:
        out["registration_mm"] = {n: _f(v) for n, v in zip(sensor_names, q["registration_mm"])}
    if "sensor_offset_mm" in q and sensor_names is not None:
        so = np.asarray(q["sensor_offset_mm"], np.float64)
        out["sensor_offset_mm"] = {n: _f(_nanmedian(so[c], None))
                                   for c, n in enumerate(sensor_names)}
    return out


def worst_joints(q: dict, js, frame: int, n: int = 3) -> list:
    """[(joint name, disagreement mm, jitter m/s^2, bone deviation mm, filled)] of the frame's
    n joints with the largest disagreement (then jitter), for the panel."""
    T = np.asarray(q["disagreement_mm"]).shape[0]
    if not 0 <= frame < T:
        return []
    d = np.nan_to_num(np.asarray(q["disagreement_mm"])[frame], nan=0.0)
    jt = np.nan_to_num(np.asarray(q["jitter_mps2"])[frame], nan=0.0)
    bd = np.nan_to_num(np.asarray(q["bone_dev_mm"])[frame], nan=0.0)
    fl = np.asarray(q["filled"])[frame]
    order = np.lexsort((-jt, -d))[:n]
    return [(js.names[j], float(d[j]), float(jt[j]), float(bd[j]), bool(fl[j])) for j in order]
