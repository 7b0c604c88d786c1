"""fuse / refuse: the stages in order, from the cached evidence to a FusionResult.

Order (the spec leaves the circularity between faces, registration and normals open):
1. scores R, O, D and S1 (no geometry needed);
2. faces found and gap-filled (no geometry needed) -> the sensors trusted for registration;
3. registration from those frames' joints with S1 > 2;
4. unified normals in the world frame -> F; each sensor's root normal;
5. continuity and fallback (they need the root normal and the sensor positions);
6. S = S1 + F, overrides, selection with tie hysteresis.
"""
from __future__ import annotations

import numpy as np

from ..errors import TakeError
from ..params import FusionParams
from ..result import FusionResult, SOURCE_NONE, SOURCE_BLEND
from ..take import TRACKED, INFERRED
from . import faces as F_
from . import normals as N_
from . import registration as G_
from . import scores as S_
from . import select as L_
from .evidence import Evidence, collect, used_cameras

METHODS = ("paper", "average")
REGISTRATION_MODES = ("take", "frame")
# Parameters whose change needs the images again (refuse raises; call fuse instead).
IMAGE_PARAMS = ("normal_radius_m", "occlusion_window_px", "face_region_scale",
                "face_min_neighbors")
# The normals stage works on blocks of frames so its temporaries stay small on long takes.
_BLOCK = 256


def _check(params: FusionParams) -> FusionParams:
    if not isinstance(params, FusionParams):
        raise TakeError(f"params must be FusionParams, got {type(params).__name__}")
    params.validate()
    if params.method not in METHODS:
        raise TakeError(f"unknown method {params.method!r} (expected one of: {', '.join(METHODS)})")
    if params.registration not in REGISTRATION_MODES:
        raise TakeError(f"registration must be one of {REGISTRATION_MODES}, "
                        f"got {params.registration!r}")
    for name in ("occlusion_tol_m", "normal_radius_m", "min_motion_m", "face_max_dist",
                 "face_region_scale", "tie_eps"):
        if not getattr(params, name) >= 0:
            raise TakeError(f"parameter {name} must be >= 0, got {getattr(params, name)!r}")
    if not params.face_size_factor >= 1:
        raise TakeError(f"face_size_factor must be >= 1, got {params.face_size_factor!r}")
    if not 0 < params.front_max_turn_deg <= 180:
        raise TakeError("front_max_turn_deg must be in (0, 180], got "
                        f"{params.front_max_turn_deg!r}")
    if params.registration_min_joints < 3:
        raise TakeError("registration_min_joints must be at least 3 (a rigid fit needs 3 "
                        f"non-collinear joints), got {params.registration_min_joints}")
    return params


def fuse(take, params: FusionParams = FusionParams(), progress=None, cancel=None) -> FusionResult:
    """Fuse a take: one streaming pass over its frames, then the method on the evidence."""
    params = _check(params)
    # duplicates, the actor in every sensor and the clocks, from the skeletons alone; a
    # duplicate stream is refused: the evidence pass never reads it
    sync = prepare(take, params)
    run = params
    if sync["refused"]:
        run = params.with_(sensors=tuple(
            take.cameras[i].name for i in used_cameras(take, params)
            if take.cameras[i].name not in sync["refused"]))
    # faces are searched for both methods: the average baseline uses the same face-gated
    # registration as the paper method, so the two differ only in how joints are chosen
    ev = collect(take, run, progress=progress, cancel=cancel, faces=True)
    ev.sync = sync
    ev.warnings = list(ev.warnings) + list(sync["warnings"])
    res = compute(ev, params.with_(sensors=run.sensors) if sync["refused"] else params)
    res.sync = sync
    if progress is not None:
        progress(1.0, "done")
    return res


def refuse(result: FusionResult, params: FusionParams) -> FusionResult:
    """Recompute from result.evidence with new parameters, without decoding any image.

    sigma, rho, min_motion_m, every tolerance, overrides, the registration mode, the
    method and a subset of the sensors all work from the evidence. A change of a parameter
    in IMAGE_PARAMS raises TakeError (call fuse again)."""
    params = _check(params)
    ev = result.evidence
    if ev is None:
        raise TakeError("this result holds no evidence to re-fuse from; run fuse again")
    for name in IMAGE_PARAMS:
        old = getattr(ev, name, getattr(FusionParams(), name))
        if getattr(params, name) != old:
            raise TakeError(f"changing {name} ({old!r} -> {getattr(params, name)!r}) needs the "
                            "depth/colour images again: run fuse, not refuse")
    sync = getattr(ev, "sync", None)
    if sync is not None and (
            sync.get("mode") != params.clock_sync
            or sync.get("time_offsets") != [list(t) for t in params.time_offsets]
            or sync.get("max_offset_s") != params.clock_max_offset_s):
        raise TakeError("changing the clocks (clock_sync, time offsets) puts the sensors on "
                        "another timeline: run fuse, not refuse")
    if params.method == "paper" and not ev.faces_searched and ev.has_color.any():
        raise TakeError("this result's evidence was gathered without the face search; run "
                        "fuse for the 'paper' method")
    res = compute(ev, params)
    res.sync = getattr(ev, "sync", None)
    return res


def prepare(take, params) -> dict:
    """Duplicates, actors and clocks of ``take`` (see fusion.engine.sync); in place."""
    from .sync import synchronise
    return synchronise(take, params, used=used_cameras(take, params))


def _subset(ev: Evidence, params) -> Evidence:
    if not params.sensors:
        return ev
    idx = []
    for s in params.sensors:
        if s not in ev.sensor_names:
            raise TakeError(f"unknown sensor {s!r} for this result (sensors: "
                            f"{', '.join(ev.sensor_names)}); run fuse to add sensors")
        if ev.sensor_names.index(s) not in idx:
            idx.append(ev.sensor_names.index(s))
    if idx == list(range(len(ev.sensor_names))):
        return ev
    import copy
    sub = copy.copy(ev)
    sub.sensor_names = [ev.sensor_names[i] for i in idx]
    for k in ("positions", "states", "frames", "has_depth", "has_color", "depth_done",
              "color_done", "surface_z", "moments", "faces"):
        setattr(sub, k, getattr(ev, k)[idx])
    if ev.extrinsics is not None:
        sub.extrinsics = ev.extrinsics[idx]
    return sub


def _apply(W, P):
    """W (C,4,4) or (C,T,4,4); P (C,T,J,3) -> world points."""
    # the translation is added in place: one take-long temporary fewer
    if W.ndim == 3:
        out = np.einsum("cab,ctjb->ctja", W[:, :3, :3], P)
        out += W[:, None, None, :3, 3]
    else:
        out = np.einsum("ctab,ctjb->ctja", W[..., :3, :3], P)
        out += W[:, :, None, :3, 3]
    return out


def compute(ev: Evidence, params: FusionParams) -> FusionResult:
    full_ev = ev
    ev = _subset(ev, params)
    js = ev.joint_set
    C, T, J = ev.positions.shape[:3]
    P = ev.positions
    valid = np.isfinite(P).all(axis=-1)
    available = valid.any(axis=2)                                   # (C, T)
    warnings = list(ev.warnings)
    names = list(ev.sensor_names)

    # 1. scores without geometry
    R = S_.score_r(ev.states, valid)
    has_d = ev.has_depth[:, None, None] & ev.depth_done[:, :, None]
    O = np.where(has_d, S_.score_o(P[..., 2], ev.surface_z.astype(np.float64),
                                   params.occlusion_tol_m, valid), np.where(valid, 1.0, np.nan))
    D = S_.score_d(P, params.sigma, params.rho, params.min_motion_m, ev.fps, valid)
    # R, O and D take the values 0, 0.5 and 1 only: float32 holds them (and their sums)
    # exactly, at half the memory of the take-long (C, T, J) arrays
    R, O, D = (a.astype(np.float32) for a in (R, O, D))
    S1 = R + O + D
    if (~ev.has_depth).any():
        warnings.append(f"no depth stream for {', '.join(names[c] for c in np.flatnonzero(~ev.has_depth))}"
                        ": O = 1 and F from the trusted skeletons' torso normal (the actor's "
                        "front) instead of the point cloud")

    # 2. faces found + gap filling
    reasons = np.zeros((C, T), np.int8)
    gate = params.method == "paper" or (ev.faces_searched and ev.has_color.any())
    if gate:
        found = F_.accept_candidates(ev.faces, params.face_max_dist, params.face_size_factor,
                                     params.face_pos_tol)
        found &= ev.has_color[:, None] & available
        found = F_.drop_isolated(found, params.face_gap_frames + 1, params.face_min_support)
        gaps = F_.fill_gaps(found, params.face_gap_frames) & available
        faced0 = found | gaps
        reasons[found] = F_.FACE
        reasons[gaps] = F_.GAP_FILLED
        nocol = ~ev.has_color
        faced0[nocol] = available[nocol]
        reasons[nocol] = np.where(available[nocol], F_.NO_COLOR, F_.NONE)
        if nocol.any():
            warnings.append(f"no colour stream for {', '.join(names[c] for c in np.flatnonzero(nocol))}"
                            ": face gating skipped there, the sensor is a candidate in every "
                            "frame it has a skeleton (reason no_color)")
    else:
        faced0 = available.copy()

    # 3-5. registration, normals, continuity/fallback. Continuity needs the sensors in one
    # frame, and registration needs sensors faced together, so: register from the frames
    # near a face (first pass), apply continuity with that geometry, then register again from
    # the frames faced by face, gap filling or continuity (second pass).
    regargs = (P, S1, valid, ev, params, names, ref_warn := [])
    if gate:
        colour = ev.has_color[:, None]
        first = np.where(colour, F_.near_faced(faced0, params.registration_near_face_frames),
                         faced0)
        reg = _register(first & available, *regargs)
        geo = _geometry(reg, P, valid, has_d, ev, params, js)
        # tracking needs a face to fix the sign; without one (no colour stream, or no face
        # found anywhere) the front is the mean over the candidates' own skeletons
        if params.front_tracking and (found & geo["avail"]).any():
            front, fresh = F_.track_front(geo["torso"], geo["avail"], found & geo["avail"],
                                          geo["view"], params.front_max_turn_deg)
        else:
            front, fresh = F_.voted_front(faced0, geo["avail"], geo["sensor_front"])
        prefer = None
        if params.mirror_check:
            # the fallback passes over sensors whose skeleton looks mirrored against the front
            prefer = ~F_.mirrored_candidates(geo["avail"], geo["torso"], front, keep_all=False)
        faced, front = F_.continuity_and_fallback(
            faced0 & geo["avail"], reasons, front, fresh, geo["view"], geo["avail"],
            params.continuity_min_dot, params.fallback_margin, params.continuity_max_frames,
            prefer=prefer)
        faced &= geo["avail"]
        if ev.extrinsics is None:
            second = faced & (reasons != F_.FALLBACK)
            reg2 = _register(second, *regargs)
            # keep the second pass where it reaches as many sensors and agrees better with the
            # joints of the frames it was fitted on: a pass that chained through a mirrored-twin
            # fit (a back-facing skeleton matches its front-facing twin turned by 180 degrees)
            # leaves large disagreements there
            usable2 = G_.usable_joints(S1, second, params.registration_min_s1) & valid
            if reg2["reach"].sum() > reg["reach"].sum() or (
                    reg2["reach"].sum() == reg["reach"].sum()
                    and _disagreement(P, usable2, reg2) <= _disagreement(P, usable2, reg)):
                reg = reg2
                geo = None                      # free the first pass's arrays first
                geo = _geometry(reg, P, valid, has_d, ev, params, js)
                faced &= geo["avail"]
        if params.method != "paper":
            faced = geo["avail"].copy()
    else:
        reg = _register(faced0, *regargs)
        geo = _geometry(reg, P, valid, has_d, ev, params, js)
        faced, front = geo["avail"].copy(), np.full((T, 3), np.nan)
    W, Wt, reach, residuals, world = (reg["W"], reg["Wt"], reg["reach"], reg["residuals"],
                                      reg["world"])
    Pw, centres, normals, valid = geo["Pw"], geo["centres"], geo["normals"], geo["valid"]
    warnings += ref_warn[:1]
    for c in np.flatnonzero(~reach):
        warnings.append(f"{names[c]}: cannot be registered (never faced together with a "
                        "registered sensor on enough joints): its data is unused")

    unmirrored = np.zeros((C, T), bool)
    if gate and params.method == "paper" and params.mirror_check and ev.has_color.any():
        # only where faces were searched: without colour the front is no better than the
        # skeletons it would judge, and every sensor stays a candidate (spec 1)
        torso = N_.torso_front(Pw, js)
        flip = F_.mirrored_candidates(faced, torso, front) & ev.has_color[:, None]
        faced = faced & ~flip
        if flip.any():
            warnings.append(f"mirror check: {int(flip.sum())} sensor-frames dropped whose "
                            "skeleton was left/right swapped against the actor's front")
        if params.unmirror_last_resort:
            # A frame whose every candidate looks mirrored keeps them (above). Where the
            # front was measured in that very frame it is the reliable part, so those
            # skeletons are used with left and right swapped back (ours): better than a hole
            # and far better than a mirrored pose (the end of a take, when the sensors the
            # actor faces have already stopped, is the usual case).
            every = F_.mirrored_candidates(faced, torso, front, keep_all=False)
            unmirrored = every & fresh[None, :] & ev.has_color[:, None]
        del torso

    # F: point-cloud normals where there is depth, else the actor's front. Per camera, so
    # the (T, J, 3) temporaries of one camera are alive at a time.
    Fs = np.full((C, T, J), np.nan, np.float32)
    for c in range(C):
        n_c = normals[c] if ev.has_depth[c] else np.broadcast_to(front[:, None, :], (T, J, 3))
        Fs[c] = S_.score_f(n_c, Pw[c], centres[c][:, None, :], valid[c])
    geo["normals"] = normals = None
    # the terms are kept in the result: float32 halves their memory on long takes
    f32 = lambda a: np.where(valid, a, np.nan).astype(np.float32)
    terms = S_.combine(f32(R), f32(O), f32(D), Fs)
    if unmirrored.any():
        # the labels move with their data: positions and every term, joint by joint
        mi = np.asarray(js.mirror)
        cs, ts = np.nonzero(unmirrored)
        Pw[cs, ts] = Pw[cs, ts][:, mi]
        valid[cs, ts] = valid[cs, ts][:, mi]
        for k in terms:
            terms[k][cs, ts] = terms[k][cs, ts][:, mi]
        warnings.append(f"{int(unmirrored.sum())} sensor-frames used with left and right "
                        "swapped back: every candidate of the frame was mirrored against the "
                        "actor's front")
    del R, O, D, S1, regargs

    # 6. selection
    force, exclude = L_.override_masks(params.overrides, names, js, T)
    if params.method == "paper":
        cand = faced[:, :, None] & valid
        source = L_.select(terms["S"], cand, params.tie_eps, force, exclude, usable=valid)
        pick = np.where(source >= 0, source, 0)
        positions = np.take_along_axis(Pw, pick[None, :, :, None], axis=0)[0]
        positions[source < 0] = np.nan
    else:
        positions, source = _average(Pw, ev.states, valid & ~exclude, force & valid)

    if params.method == "paper" and ev.has_color.any():
        anyface = (reasons == F_.FACE).any(axis=0)
        have = geo["avail"].any(axis=0)
        fr = anyface.sum() / max(have.sum(), 1)
        if fr < 0.5:
            warnings.append(f"a face was found in only {100 * fr:.0f} % of the frames: the "
                            "gating leans on gap filling, continuity and fallback")
    out = FusionResult(
        joint_set=js, sensor_names=names, positions=positions,
        timestamps_us=np.asarray(ev.timestamps_us), source=source, terms=terms,
        faced=faced, face_reason=reasons, world_from_camera=W, residuals_mm=residuals,
        params=params, warnings=warnings, evidence=full_ev, fps=ev.fps,
        world_from_camera_t=Wt, front=front, unmirrored=unmirrored)
    out.world = world
    return out


def _disagreement(P, usable, reg) -> float:
    """Median distance (m) between registered sensors' usable joints of the same frames.
    Only those joints are transformed, not the whole take."""
    d = []
    C = P.shape[0]
    reach, W = reg["reach"], reg["W"]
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


def _register(faced, P, S1, valid, ev, params, names, ref_warn):
    """Registration from the joints with S1 > min_s1 in the given faced frames (spec 3)."""
    C = P.shape[0]
    usable = G_.usable_joints(S1, faced, params.registration_min_s1) & valid
    ref = 0
    if ev.extrinsics is not None:
        W = ev.extrinsics.copy()
        world = "the take's extrinsics"
    else:
        counts = usable.sum(axis=(1, 2))
        ref = 0 if counts[0] > 0 or not counts.any() else int(np.argmax(counts > 0))
        if ref != 0:
            ref_warn.append(f"{names[0]} has no joints usable for registration; the world "
                            f"frame is {names[ref]}'s camera space")
        W, _parent = G_.chain(G_.pairwise(P, usable, params.registration_min_joints,
                                          params.registration_iterations), C, ref)
        world = f"{names[ref]}'s camera space"
    reach = np.isfinite(W).all(axis=(1, 2))
    Wt = None
    if params.registration == "frame" and ev.extrinsics is None:
        Wt = G_.per_frame(P, usable, W, params.registration_min_joints, ref,
                          params.registration_frame_max_rms_m)
    res_mm = G_.residuals_mm(P, usable, np.where(reach[:, None, None], W, np.eye(4)),
                             params.registration_min_joints)
    residuals = {f"{names[a]}->{names[b]}": v for (a, b), v in res_mm.items()
                 if reach[a] and reach[b]}
    return dict(W=W, Wt=Wt, reach=reach, residuals=residuals, world=world, ref=ref)


def _geometry(reg, P, valid, has_d, ev, params, js):
    """World positions, sensor centres, unified normals, each sensor's front and view."""
    C, T, J = P.shape[:3]
    W, Wt, reach = reg["W"], reg["Wt"], reg["reach"]
    Wsafe = np.where(reach[:, None, None], W, np.eye(4))
    Wuse = Wsafe if Wt is None else np.where(reach[:, None, None, None], Wt, np.eye(4))
    Pw = _apply(Wuse, P)
    Pw[~reach] = np.nan
    valid = valid & reach[:, None, None]
    centres = (Wuse[:, :3, 3][:, None, :].repeat(T, axis=1) if Wt is None
               else Wuse[:, :, :3, 3])                                # (C, T, 3)
    root, top = js.axis[0], js.axis[-1]
    normals = np.full((C, T, J, 3), np.nan, np.float32)   # unit vectors: float32 is plenty
    if ev.has_depth.any():
        contrib = valid & has_d
        for a in range(0, T, _BLOCK):
            b = min(T, a + _BLOCK)
            Rm = Wuse[:, :3, :3] if Wt is None else Wuse[:, a:b, :3, :3]
            n, s, M = N_.transform_moments(ev.moments[:, a:b], Rm)
            nrm, cen, _ = N_.unified_normals(n, s, M, Pw[:, a:b], params.normal_radius_m,
                                             params.normal_min_points, contrib[:, a:b])
            normals[:, a:b] = N_.orient_away_from_axis(
                nrm, cen, Pw[:, a:b, root][:, :, None], Pw[:, a:b, top][:, :, None])
    # each sensor's idea of the actor's front: its root normal, signed by its torso normal
    # (and the torso normal itself where the root has no usable neighbourhood or the plane
    # fit is more than 60 degrees off the torso's)
    torso = N_.torso_front(Pw, js)                                   # (C, T, 3)
    rn = normals[:, :, root]
    with np.errstate(invalid="ignore"):
        dot = np.sum(rn * torso, axis=-1)
        rn = np.where((dot < 0)[..., None], -rn, rn)
        good = np.isfinite(rn).all(axis=-1) & (np.abs(dot) >= 0.5)
    sensor_front = np.where(good[..., None], rn, torso)
    with np.errstate(invalid="ignore", divide="ignore"):
        view = centres - Pw[:, :, root]
        view = view / np.linalg.norm(view, axis=-1, keepdims=True)
    avail = valid.any(axis=2)
    return dict(Pw=Pw, centres=centres, normals=normals, sensor_front=sensor_front,
                torso=torso, view=view, valid=valid, avail=avail)


def _average(Pw, states, valid, force):
    """Baseline: per joint the mean of every registered sensor's position where TRACKED
    (INFERRED ones only where no sensor tracks it). A force override uses that sensor only."""
    tracked = valid & (states == TRACKED)
    inferred = valid & (states == INFERRED)
    use = np.where(tracked.any(axis=0)[None], tracked, inferred)
    use = np.where(force.any(axis=0)[None], force, use)
    n = use.sum(axis=0)
    with np.errstate(invalid="ignore"):
        pos = np.where(use[..., None], Pw, 0.0).sum(axis=0) / n[..., None]
    pos[n == 0] = np.nan
    source = np.where(n == 0, SOURCE_NONE, np.where(n == 1, np.argmax(use, axis=0), SOURCE_BLEND))
    return pos, source
