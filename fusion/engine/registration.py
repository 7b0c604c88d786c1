"""Registration of the sensors from their skeletons (spec section 3).

Kabsch/Umeyama rigid fit (rotation + translation, det +1) between two sensors' joint
positions, made robust by iterative trimming; pairwise over the whole take or per frame;
chained through a graph of sensors to one reference so that every reachable sensor lands in
one world frame that never jumps when the set of faced sensors changes.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .. import rigid
from ..parallel import thread_map


def kabsch(src: np.ndarray, dst: np.ndarray, weights=None):
    """Rigid (R, t) minimising sum w |R src + t - dst|^2, with det R = +1 (``fusion.rigid``).

    src, dst: (N, 3). Returns (R (3,3), t (3,)) or None when the points are degenerate
    (fewer than 3, or collinear).
    """
    src = np.asarray(src, np.float64)
    if rigid.degenerate(src, weights):
        return None
    R, t, _ = rigid.kabsch(src, dst, weights)
    return R, t


def robust_kabsch(src, dst, iterations: int = 3, keep: float = 0.8, k_mad: float = 3.0):
    """Kabsch, then repeatedly drop correspondences whose residual is an outlier (above
    median + k_mad * 1.4826 * MAD, and always the worst (1 - keep) fraction when that
    exceeds 2 cm) and refit.

    Returns (R, t, inlier mask, rms residual in metres over inliers) or None.
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    inl = np.ones(src.shape[0], bool)
    fit = kabsch(src, dst)
    if fit is None:
        return None
    for _ in range(iterations):
        R, t = fit
        res = np.linalg.norm(src @ R.T + t - dst, axis=1)
        med = np.median(res[inl])
        mad = np.median(np.abs(res[inl] - med))
        thr = med + k_mad * 1.4826 * mad
        q = np.quantile(res[inl], keep)
        if q > 0.02:
            thr = min(thr, q)
        new = res <= max(thr, 1e-4)
        if new.sum() < 3 or np.array_equal(new, inl):
            break
        f2 = kabsch(src[new], dst[new])
        if f2 is None:
            break
        inl, fit = new, f2
    R, t = fit
    res = np.linalg.norm(src[inl] @ R.T + t - dst[inl], axis=1)
    return R, t, inl, float(np.sqrt(np.mean(res ** 2)))


def to_matrix(R, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = R
    m[:3, 3] = t
    return m


def usable_joints(s1: np.ndarray, faced: np.ndarray, min_s1: float) -> np.ndarray:
    """(C, T, J) bool: joint usable for registration (S1 > min_s1, sensor faced in t)."""
    with np.errstate(invalid="ignore"):
        return (s1 > min_s1) & faced[:, :, None]


def consensus_kabsch(src, dst, frame_id, iterations: int = 3, inlier_m: float = 0.1,
                     max_hypotheses: int = 200, min_per_frame: int = 6):
    """Frame-level consensus, then robust Kabsch on the agreeing frames.

    Pooled correspondences of many frames can mix right frames with frames where one
    sensor's skeleton is mirrored (back-facing): such a frame fits best with the sensor
    turned by 180 degrees, and if there are many of them a plain (even trimmed) fit lands in
    between or on the wrong side. Each frame with at least ``min_per_frame`` joints proposes
    its own fit; the proposal under which most frames agree (median residual < inlier_m)
    wins, and only those frames are refitted. Returns robust_kabsch's tuple or None.
    """
    frame_id = np.asarray(frame_id)
    frames, inv, counts = np.unique(frame_id, return_inverse=True, return_counts=True)
    cands = np.flatnonzero(counts >= min_per_frame)
    if cands.size < 2:
        return robust_kabsch(src, dst, iterations)
    if cands.size > max_hypotheses:          # evenly spread over the take, deterministic
        cands = cands[np.linspace(0, cands.size - 1, max_hypotheses).astype(int)]
    best, best_n = None, -1
    order = np.argsort(inv, kind="stable")
    bounds = np.searchsorted(inv[order], np.arange(len(frames) + 1))
    for k in cands:
        sel = order[bounds[k]:bounds[k + 1]]
        fit = kabsch(src[sel], dst[sel])
        if fit is None:
            continue
        R, t = fit
        res = np.linalg.norm(src @ R.T + t - dst, axis=1)
        # a frame agrees when its median residual is below inlier_m, i.e. when more than
        # half of its joints are: one bincount instead of a median per frame
        close = np.bincount(inv, weights=(res < inlier_m).astype(float), minlength=len(frames))
        agree = close > counts / 2.0
        n = int(agree.sum())
        if n > best_n:
            best, best_n = agree, n
    if best is None:
        return robust_kabsch(src, dst, iterations)
    keep = best[inv]
    if keep.sum() < 3:
        return robust_kabsch(src, dst, iterations)
    fit = robust_kabsch(src[keep], dst[keep], iterations)
    if fit is None:
        return None
    R, t, inl, rms = fit
    mask = np.zeros(src.shape[0], bool)
    mask[np.flatnonzero(keep)[inl]] = True
    return R, t, mask, rms


def pairwise(positions: np.ndarray, usable: np.ndarray, min_joints: int, iterations: int = 3):
    """Take-level transforms between every pair of sensors.

    positions (C, T, J, 3) camera space; usable (C, T, J). For a pair (a, b) the
    correspondences are the joints usable in both in the same frame, pooled over the take
    (our rigs are static), and only frames with at least ``min_joints`` of them count; the
    fit is ``consensus_kabsch`` (frame-level consensus, then trimmed Kabsch).
    Returns dict (a, b) -> dict(T=4x4 mapping b's space into a's, n=inliers, rms=m, frames=k).
    """
    C, T = positions.shape[:2]
    out = {}
    fidx = np.broadcast_to(np.arange(T)[:, None], usable.shape[1:])
    for a in range(C):
        for b in range(a + 1, C):
            both = usable[a] & usable[b]
            per_frame = both.sum(axis=1)
            both &= (per_frame >= min_joints)[:, None]
            n = int(both.sum())
            if n < max(3, min_joints):
                continue
            fit = consensus_kabsch(positions[b][both], positions[a][both], fidx[both],
                                   iterations)
            if fit is None:
                continue
            R, t, inl, rms = fit
            m = to_matrix(R, t)
            out[(a, b)] = dict(T=m, n=int(inl.sum()), rms=rms,
                               frames=int((per_frame >= min_joints).sum()))
            out[(b, a)] = dict(T=rigid.pose_inverse(m), n=int(inl.sum()), rms=rms,
                               frames=out[(a, b)]["frames"])
    return out


# a link of the sensor graph costs 1 + LINK_SUPPORT / (its inlier joints): two well-supported
# hops (~150 joints each) beat one link fitted on a handful of joints from 2-3 frames
LINK_SUPPORT = 30.0


def chain(pairs: dict, n_sensors: int, reference: int):
    """Chain pairwise transforms to the reference: Dijkstra over the sensor graph where a
    link costs 1 + LINK_SUPPORT / inliers, so paths are short and well supported (a direct
    link fitted on a few joints of two or three frames loses to two solid hops). Returns (world_from_camera (C,4,4) with NaN for unreachable, the
    parent of each sensor on its path (-1 for the reference/unreachable))."""
    W = np.full((n_sensors, 4, 4), np.nan)
    parent = np.full(n_sensors, -1)
    dist = np.full(n_sensors, np.inf)
    dist[reference] = 0.0
    W[reference] = np.eye(4)
    heap = [(0.0, reference)]
    done = np.zeros(n_sensors, bool)
    while heap:
        d, a = heapq.heappop(heap)
        if done[a]:
            continue
        done[a] = True
        for b in range(n_sensors):
            e = pairs.get((a, b))
            if e is None or done[b]:
                continue
            nd = d + 1.0 + LINK_SUPPORT / max(e["n"], 1)
            if nd < dist[b]:
                dist[b] = nd
                parent[b] = a
                W[b] = W[a] @ e["T"]       # b -> a -> world
                heapq.heappush(heap, (nd, b))
    return W, parent


def residuals_mm(positions, usable, W, min_joints: int) -> dict:
    """RMS distance (mm) in the world frame between every two registered sensors' usable
    joints of the frames they share: "a->b" keys by sensor index, only pairs with data.

    Over the inliers, by the trimmed fit's own rule (distance <= median + 3 MAD): the joints a
    fit ignores (a mirrored or glitched frame) would otherwise dominate an RMS and make a good
    registration look bad."""
    C = positions.shape[0]
    out = {}
    for a in range(C):
        for b in range(a + 1, C):
            if not (np.isfinite(W[a]).all() and np.isfinite(W[b]).all()):
                continue
            both = usable[a] & usable[b]
            both &= (both.sum(axis=1) >= min_joints)[:, None]
            if not both.any():
                continue
            pa = positions[a][both] @ W[a][:3, :3].T + W[a][:3, 3]
            pb = positions[b][both] @ W[b][:3, :3].T + W[b][:3, 3]
            d = np.linalg.norm(pa - pb, axis=1)
            med = np.median(d)
            d = d[d <= med + 3.0 * np.median(np.abs(d - med))]
            out[(a, b)] = float(np.sqrt(np.mean(d ** 2)) * 1000.0)
    return out


# 'frame' registration: a per-frame pose further than this from the take-level pose is refused
FRAME_MAX_SHIFT_M = 0.25
FRAME_MAX_TURN_DEG = 10.0


def per_frame(positions, usable, W_take, min_joints: int, reference: int,
              max_rms_m: float = 0.03, mirror=None, smooth_frames: int = 1):
    """The paper's per-frame registration, kept in one fixed world frame.

    For each frame, each sensor usable in it is registered by a Kabsch fit of that frame's
    joints against an already placed sensor of the same frame (the reference if it is faced,
    else the sensor with the most usable joints, at its take-level pose). A sensor without
    such a fit (or whose robust fit leaves an RMS residual above max_rms_m) keeps its last
    pose. So the world frame never jumps when the faced set changes:
    every per-frame pose is one Kabsch fit away from a take-level pose tied to the reference.
    With ``mirror`` (the joint set's left/right counterparts) each frame's fit is also tried
    with the sensor's labels swapped (a back view), and the hypothesis closer to the
    take-level pose is kept: a mirrored frame then still gives a pose instead of a
    mirrored-twin fit that is thrown away. ``smooth_frames`` > 1: each sensor's per-frame
    corrections are replaced by their running median over that many fitted frames
    (_smooth_poses). Returns (C, T, 4, 4).
    """
    C, T = positions.shape[:2]
    Wt = np.repeat(W_take[:, None], T, axis=1)
    last = W_take.copy()
    fitted = np.zeros((C, T), bool)
    for t in range(T):
        anchors = set()
        here = [c for c in range(C) if usable[c, t].sum() >= min_joints
                and np.isfinite(W_take[c]).all()]
        placed = {}
        if reference in here:
            placed[reference] = last[reference] = W_take[reference]
            anchors.add(reference)
        todo = [c for c in here if c not in placed]
        if not placed and todo:
            # anchor: the sensor with the most usable joints, at its take-level pose (which
            # is tied to the reference); carrying per-frame poses instead would let errors
            # accumulate into a drift of the world frame over a 360-degree turn
            a = max(todo, key=lambda c: usable[c, t].sum())
            placed[a] = last[a] = W_take[a]
            anchors.add(a)
            todo.remove(a)
        progress = True
        while todo and progress:
            progress = False
            for c in list(todo):
                best = None
                for a in placed:
                    both = usable[c, t] & usable[a, t]
                    if both.sum() >= min_joints and (best is None or both.sum() > best[1]):
                        best = (a, int(both.sum()), both)
                if best is None:
                    continue
                a, _, both = best
                hyps = [(positions[c, t], both)]
                if mirror is not None:
                    sw = usable[c, t][mirror] & usable[a, t]
                    if sw.sum() >= min_joints:
                        hyps.append((positions[c, t][mirror], sw))
                pick = None
                for pc, m in hyps:
                    fit = robust_kabsch(pc[m], positions[a, t][m], 2)
                    # one frame's fit on few, possibly mislabelled joints can be far off:
                    # such a fit is not used and the sensor keeps its last pose
                    if fit is None or fit[3] > max_rms_m:
                        continue
                    pose = placed[a] @ to_matrix(fit[0], fit[1])
                    # a back-facing (mirrored) skeleton fits its front-facing twin turned by
                    # 180 degrees with a small residual: per-frame poses far from the
                    # take-level one are such fits, not a moving sensor
                    shift = np.linalg.norm(pose[:3, 3] - W_take[c][:3, 3])
                    turn = rotation_angle_deg(pose[:3, :3] @ W_take[c][:3, :3].T)
                    if shift > FRAME_MAX_SHIFT_M or turn > FRAME_MAX_TURN_DEG:
                        continue
                    score = shift + turn / FRAME_MAX_TURN_DEG * FRAME_MAX_SHIFT_M
                    if pick is None or score < pick[0]:
                        pick = (score, pose)
                if pick is None:
                    continue
                pose = pick[1]
                placed[c] = last[c] = pose
                todo.remove(c)
                progress = True
        for c in range(C):
            Wt[c, t] = last[c]
            fitted[c, t] = c in placed and c not in anchors
    if smooth_frames > 1:
        Wt = _smooth_poses(Wt, W_take, fitted, smooth_frames)
    return Wt


def _rotvec(R):
    """Rotation vectors of rotation matrices (N, 3, 3) (small angles are what we need)."""
    ang = np.radians(rotation_angle_deg(R))
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    s = np.where(ang > 1e-9, ang / np.maximum(2 * np.sin(ang), 1e-12), 0.5)
    return w * s[:, None]


def _rotmat(v):
    """Rotation matrices of rotation vectors (N, 3) (Rodrigues)."""
    a = np.linalg.norm(v, axis=-1)
    k = v / np.maximum(a, 1e-12)[:, None]
    K = np.zeros((len(v), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(a)[:, None, None], np.cos(a)[:, None, None]
    return np.eye(3)[None] + s * K + (1 - c) * (K @ K)


def _smooth_poses(Wt, W_take, fitted, n):
    """Per sensor, the per-frame corrections to the take-level pose (rotation vector and
    translation) replaced by their running median over the ``n`` nearest fitted frames:
    one frame's fit on a dozen noisy joints scatters by centimetres, the median of a few
    follows a real change of pose and drops the scatter. Frames without a fit keep the
    last smoothed pose."""
    C, T = fitted.shape
    out = Wt.copy()
    for c in range(C):
        idx = np.flatnonzero(fitted[c])
        if idx.size == 0 or not np.isfinite(W_take[c]).all():
            continue
        inv = rigid.pose_inverse(W_take[c])
        D = inv[None] @ Wt[c, idx]                          # corrections, camera side
        rv, tr = _rotvec(D[:, :3, :3]), D[:, :3, 3]
        h = n // 2
        rs = np.empty_like(rv)
        ts = np.empty_like(tr)
        for i in range(idx.size):
            lo, hi = max(0, i - h), min(idx.size, i + h + 1)
            rs[i] = np.median(rv[lo:hi], axis=0)
            ts[i] = np.median(tr[lo:hi], axis=0)
        M = np.repeat(np.eye(4)[None], idx.size, axis=0)
        M[:, :3, :3] = _rotmat(rs)
        M[:, :3, 3] = ts
        sm = W_take[c][None] @ M
        k = np.searchsorted(idx, np.arange(T), side="right") - 1    # last fitted frame
        have = k >= 0
        out[c, have] = sm[k[have]]
        out[c, ~have] = W_take[c]
    return out


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle of rotation matrices (..., 3, 3) in degrees."""
    tr = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(tr))


# ----------------------------------------------------------------------------------------
# the registration stage

# per-sensor registration states; "refused" (a fit found and rejected) is for registrations
# that can tell it apart from "unreachable" (no fit at all)
STATES = ("reference", "registered", "refused", "unreachable")


@dataclass
class Registration:
    """Where each sensor is in the world frame, and how well that is known."""
    world_from_camera: np.ndarray            # (C, 4, 4), NaN rows: not registered
    world_from_camera_t: Optional[np.ndarray]  # (C, T, 4, 4) per-frame poses, or None
    reach: np.ndarray                        # (C,) bool: registered
    residuals_mm: dict                       # "a->b" sensor names -> RMS residual, mm
    world: str                               # what the world frame is, for the report
    reference: int                           # the sensor whose camera space is the world
    state: list                              # (C,) one of STATES per sensor
    time_offset_us: np.ndarray               # (C,) int64 clock offsets (0: the take's clock)
    warnings: list = field(default_factory=list)
    # the sensor graph's per-sensor figures (state, reason, residual_mm, inlier_frames,
    # bias_m, parent, loops) for the report and the panel; None for the 'faced' method
    info: Optional[dict] = None
    # the skeletons with each sensor's depth bias removed (what the later stages use), or
    # None when no bias was estimated: debiased(positions, bias_m)
    positions: Optional[np.ndarray] = None
    bias_m: Optional[np.ndarray] = None      # (C,) each sensor's depth bias (0: none)


def debiased(positions, bias, norms=None) -> Optional[np.ndarray]:
    """The skeletons (C, T, J, 3) with each sensor's depth bias (C,) removed along its
    rays (pairwise.unbias), the sensors side by side; None when no bias is set. norms:
    pairwise.ray_norms(positions) if known (it depends on the positions alone: a caller
    with the same positions keeps it), or a call returning it.

    Each sensor is written once into the new array (unbias's own operations, into it):
    a take-long copy first would be a pass over the whole take for nothing."""
    bias = np.asarray(bias, np.float64)
    if not bias.any():
        return None
    from .pairwise import unbias
    if callable(norms):
        norms = norms()
    corrected = np.empty_like(positions)

    def one(c):
        unbias(positions[c], float(bias[c]), None if norms is None else norms[c],
               out=corrected[c])
    thread_map(one, range(len(bias)))
    return corrected


def register(faced, positions, S1, valid, extrinsics, params, sensor_names,
             mirror=None, norms=None, finite=None) -> Registration:
    """Registration from the joints with S1 > registration_min_s1 in the given faced (C, T)
    frames (spec 3); the take's extrinsics when it has them. ``registration_frames='all'``:
    the sensor graph (fusion.engine.graph: label hypotheses, depth bias, gates, loops);
    'faced': the earlier pairwise chain. ``mirror``: the joint set's left/right counterpart
    of each joint (without it no label hypothesis is tried). ``norms``: as debiased's;
    ``finite``: finite3(positions) if the caller knows it (the same booleans)."""
    reg, residuals = register_poses(faced, positions, S1, valid, extrinsics, params,
                                    sensor_names, mirror, norms, finite)
    reg.residuals_mm = residuals()
    return reg


def register_poses(faced, positions, S1, valid, extrinsics, params, sensor_names,
                   mirror=None, norms=None, finite=None):
    """register's poses, and its residuals to come: (Registration with residuals_mm None,
    a call returning its residuals_mm). The residuals read the (debiased) positions and
    the poses only, and nothing else of the registration reads them: a caller may measure
    them beside the next stage (core._register)."""
    P = positions
    C = P.shape[0]
    usable = usable_joints(S1, faced, params.registration_min_s1) & valid
    ref = 0
    warnings = []
    info = None
    bias = np.zeros(C)
    graph = params.registration_frames == "all"
    mirror = None if mirror is None else np.asarray(mirror, int)
    if extrinsics is not None:
        W = extrinsics.copy()
        world = "the take's extrinsics"
    elif graph:
        g = _graph(P, usable, params, sensor_names, mirror, finite)
        W, ref, bias, warnings = g.world_from_camera, g.reference, g.bias_m, list(g.warnings)
        world = f"{sensor_names[ref]}'s camera space"
        info = dict(state=list(g.state), reason=list(g.reason),
                    residual_mm=g.residual_mm.tolist(), inlier_frames=g.inlier_frames.tolist(),
                    bias_m=g.bias_m.tolist(), parent=g.parent.tolist(),
                    loops=[dict(a=sensor_names[a], b=sensor_names[b], rotation_deg=r,
                                translation_mm=t, ok=bool(ok)) for a, b, r, t, ok in g.loops])
    else:
        counts = usable.sum(axis=(1, 2))
        ref = 0 if counts[0] > 0 or not counts.any() else int(np.argmax(counts > 0))
        if ref != 0:
            warnings.append(f"{sensor_names[0]} has no joints usable for registration; the "
                            f"world frame is {sensor_names[ref]}'s camera space")
        W, _parent = chain(pairwise(P, usable, params.registration_min_joints,
                                    params.registration_iterations), C, ref)
        world = f"{sensor_names[ref]}'s camera space"
    reach = np.isfinite(W).all(axis=(1, 2))
    corrected = debiased(P, bias, norms)
    if corrected is not None:
        P = corrected
        finite = _debiased_finite(finite, bias, norms)
    Wt = None
    if params.registration == "frame" and extrinsics is None:
        Wt = per_frame(P, usable, W, params.registration_min_joints, ref,
                       params.registration_frame_max_rms_m,
                       mirror=mirror if params.registration_label_swap else None,
                       smooth_frames=params.registration_frame_smooth)
    Wsafe = np.where(reach[:, None, None], W, np.eye(4))
    swap = mirror if params.registration_label_swap else None

    def residuals() -> dict:
        if graph and extrinsics is None:
            from . import graph as gr
            res_mm = gr.pair_residuals(P, usable, Wsafe, swap, params.registration_min_joints,
                                       finite)
        else:
            res_mm = residuals_mm(P, usable, Wsafe, params.registration_min_joints)
        return {f"{sensor_names[a]}->{sensor_names[b]}": v for (a, b), v in res_mm.items()
                if reach[a] and reach[b]}
    state = (list(info["state"]) if info is not None else
             ["reference" if c == ref and extrinsics is None else
              "registered" if reach[c] else "unreachable" for c in range(C)])
    return Registration(world_from_camera=W, world_from_camera_t=Wt, reach=reach,
                        residuals_mm=None, world=world, reference=ref, state=state,
                        time_offset_us=np.zeros(C, np.int64), warnings=warnings, info=info,
                        positions=corrected, bias_m=bias), residuals


def _debiased_finite(finite, bias, norms):
    """finite3 of debiased(P, bias) from finite3(P) and ray_norms(P), or None where either
    is unknown. A finite point moved along its ray stays finite unless its ray has no
    length (ray_norms NaN there: the point is made NaN), so a biased sensor's finite joints
    are those whose ray norm is not NaN (the same booleans as finite3 of the result)."""
    if finite is None or norms is None:
        return None
    if callable(norms):
        norms = norms()
    out = finite.copy()
    for c in np.flatnonzero(bias):
        out[c] &= ~np.isnan(norms[c, ..., 0])
    return out


def _graph(P, usable, params, sensor_names, mirror, finite=None):
    """The sensor graph (fusion.engine.graph) with the parameters' gates."""
    from . import graph as gr
    gates = gr.GraphGates(
        max_residual_mm=params.registration_max_residual_mm,
        min_inlier_frames=params.registration_min_inlier_frames,
        min_inlier_fraction=params.registration_min_inlier_fraction,
        loop_max_deg=params.registration_loop_max_deg,
        loop_max_mm=params.registration_loop_max_mm)
    return gr.register_graph(P, usable, mirror, sensor_names, 0, gates=gates,
                             allow_swap=params.registration_label_swap and mirror is not None,
                             bias=params.registration_bias,
                             bias_prior_m=params.registration_bias_prior_m,
                             bias_ridge=params.registration_bias_ridge,
                             min_joints=params.registration_min_joints, finite=finite)


def disagreement(positions, usable, reg: Registration) -> float:
    """Median distance (m) between registered sensors' usable joints of the same frames.
    Only those joints are transformed, not the whole take."""
    d = []
    P = positions
    C = P.shape[0]
    reach, W = reg.reach, reg.world_from_camera
    for a in range(C):
        for b in range(a + 1, C):
            if not (reach[a] and reach[b]):
                continue
            both = usable[a] & usable[b]
            if both.any():
                pa = P[a][both] @ W[a, :3, :3].T + W[a, :3, 3]
                pb = P[b][both] @ W[b, :3, :3].T + W[b, :3, 3]
                d.append(np.linalg.norm(pa - pb, axis=-1))
    return float(np.median(np.concatenate(d))) if d else np.inf
