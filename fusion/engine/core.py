"""fuse / refuse / compute: the stages in order, from the cached evidence to a FusionResult.

The spec leaves the circularity between faces, registration and normals open; the order is
1. scores R, O, D and S1 (no geometry needed)                      scores.measure -> Scores
2. faces found and gap-filled (no geometry needed)          gating.face_gating -> Gating
3. registration from every tracked frame (or, 'faced', those near a face), joints with
   S1 > 2                                                        registration.register
4. world positions, unified normals, fronts, views         geometry.geometry -> Geometry
5. the actor's front, continuity and fallback                   gating.follow_front
   ('faced' only: then a second registration from the frames faced by face, gap filling
   or continuity, kept where it is at least as good: ``_register``)
6. the mirror check                                     gating.check_mirrors -> Mirroring
7. F and S = S1 + F                                                  scores.final_terms
8. the fusion method (selection, or the average)           select.FUSION_METHODS -> Fused
   or the robust method's stages                          robust.method.robust -> Fused
The robust method adds a stage 0: mirrored skeletons swapped back in each camera's own
space (``_relabel_cameras``), so registration pairs correctly labelled skeletons.
A re-fuse reuses what the changed parameters cannot affect: stages 0-7 per set of early
parameters (``_early_cached``), the robust method's own stages within (robust.method).
See docs/architecture.md and docs/method.md.
"""
from __future__ import annotations

import numpy as np

from ..errors import Cancelled, TakeError
from ..parallel import run_aside
from ..params import FusionParams, IMAGE_PARAMS, METHODS, REGISTRATION_MODES  # noqa: F401
from ..result import FusionResult
from . import gating as gt
from . import scores as sc
from . import select as sel
from .evidence import Evidence, collect, used_cameras
from .faces import FALLBACK
from .geometry import Geometry, geometry
from .prefetch import EarlyPass
from .registration import Registration, debiased, disagreement, register_poses, usable_joints
from .robust import method as rb


def _check(params: FusionParams) -> FusionParams:
    if not isinstance(params, FusionParams):
        raise TakeError(f"params must be FusionParams, got {type(params).__name__}")
    return params.validate()


def fuse(take, params: FusionParams = FusionParams(), progress=None, cancel=None) -> FusionResult:
    """Fuse a take: one streaming pass over its frames, then the method on the evidence."""
    params = _check(params)
    # faces are searched for the paper and average methods (the average baseline uses the
    # same face-gated registration as the paper method, so the two differ only in how joints
    # are chosen); the robust method needs no faces (its orientation cues are
    # label-independent) and skips the search unless robust_faces asks for it
    faces = params.method != "robust" or params.robust_faces
    # the frames' image work does not depend on the clocks: it starts on a pool of threads
    # while the clock stage runs here, and collect gathers it into the slots (prefetch.py)
    early = EarlyPass(take, params, faces=faces, cancel=cancel)
    try:
        # duplicates, the actor in every sensor and the clocks, from the skeletons alone; a
        # duplicate stream is refused: the evidence pass never reads it
        sync = prepare(take, params)
        if cancel is not None and cancel():
            raise Cancelled()
        early.restrict(take, sync["refused"])
        run = params
        if sync["refused"]:
            run = params.with_(sensors=tuple(
                take.cameras[i].name for i in used_cameras(take, params)
                if take.cameras[i].name not in sync["refused"]))
        ev = collect(take, run, progress=progress, cancel=cancel, faces=faces, early=early)
    finally:
        early.close()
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
    if needs_face_search(params, ev):
        raise TakeError("this result's evidence was gathered without the face search; run "
                        f"fuse for the {params.method!r} method"
                        + (" with robust_faces" if params.method == "robust" else ""))
    res = compute(ev, params)
    res.sync = getattr(ev, "sync", None)
    return res


def prepare(take, params) -> dict:
    """Duplicates, actors and clocks of ``take`` (see fusion.engine.sync); in place."""
    from .sync import synchronise
    return synchronise(take, params, used=used_cameras(take, params))


def needs_face_search(params, ev) -> bool:
    """The evidence lacks a face search that these parameters need (the paper method, or the
    robust one with robust_faces, on a take with colour): re-fuse from the files."""
    wants = params.method == "paper" or (params.method == "robust" and params.robust_faces)
    return bool(wants and not ev.faces_searched and np.asarray(ev.has_color).any())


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
    if getattr(ev, "sample_us", None) is not None:
        sub.sample_us = ev.sample_us[idx]
    return sub


def compute(ev: Evidence, params: FusionParams) -> FusionResult:
    """The stages in order on the evidence (see the module docstring)."""
    full_ev = ev
    up = _early_cached(full_ev, params)
    ev, names, js, P = up.ev, up.names, up.ev.joint_set, up.ev.positions
    terms, geo, gating, reg, mirror = up.terms, up.geo, up.gating, up.reg, up.mirror
    force, exclude = sel.override_masks(params.overrides, names, js, P.shape[1])
    rob = None
    if params.method == "robust":
        fused, rob = rb.robust(ev, terms, geo, gating, reg, force, exclude, params,
                               up.pre_mirrored, up.stage)
    else:
        fused = sel.FUSION_METHODS[params.method](terms, geo, mirror.faced, ev.states, force,
                                                  exclude, params)
    warnings = list(up.warnings) + (rob.warnings if rob is not None else [])
    res = FusionResult(
        joint_set=js, sensor_names=names, positions=fused.positions,
        timestamps_us=np.asarray(ev.timestamps_us), source=fused.source, terms=terms,
        faced=mirror.faced, face_reason=gating.reasons, world_from_camera=reg.world_from_camera,
        residuals_mm=reg.residuals_mm, params=params, warnings=warnings, evidence=full_ev,
        fps=ev.fps, world_from_camera_t=reg.world_from_camera_t, front=gating.front,
        unmirrored=mirror.unmirrored, world=reg.world, registration_info=reg.info)
    if rob is not None:
        rob.attach(res)
    return res


class _Early:
    """Stages 0-7 of one parameter set (everything before the fusion method)."""

    def __init__(self, stage=None, **kw):
        self.__dict__.update(kw)
        # the robust method's own position-only stages of these inputs (orientation,
        # resampling, the weighted average per weight parameters): see robust.method
        self.stage = {} if stage is None else stage


# how many parameter sets' early stages the evidence keeps: the current one and the one
# before (a Re-fuse after a sigma/rho change, then a cleanup change, reuses both). On a
# 10-minute 4-sensor take one entry is ~0.13 GB: more would hold too much memory.
EARLY_ENTRIES = 2


def _early_key(params) -> str:
    """Every parameter the early stages may read: all but the robust method's late ones
    (robust.pipeline.LATE_PARAMS, read only after its orientation stage) and the overrides
    (applied by the fusion method)."""
    d = params.as_dict()
    skip = set(rb.LATE_PARAMS) | {"overrides"}
    return repr(sorted((k, v) for k, v in d.items() if k not in skip))


def _early_cached(full_ev, params) -> _Early:
    """The early stages, reused from the evidence's cache for the same early parameters
    (the robust method only: the other methods' selection may edit their inputs). The
    evidence is read-only once collected; the cache relies on that."""
    if params.method != "robust":
        return _early(full_ev, params)
    cache = _robust_cache(full_ev).setdefault("early", {})
    key = _early_key(params)
    hit = cache.pop(key, None)
    if hit is None:
        hit = _early(full_ev, params)
    cache[key] = hit                          # most recent last
    while len(cache) > EARLY_ENTRIES:
        cache.pop(next(iter(cache)))
    return hit


def _early(full_ev, params) -> _Early:
    """Stages 0-7 (see the module docstring) on the used sensors' evidence."""
    ev = _subset(full_ev, params)
    pre_mirrored = None
    # stage 0 only for the pairwise chain: the sensor graph ('all') tries both label
    # hypotheses per frame itself, and measured on second_model/walk_ring4 registers worse
    # from relabelled skeletons (82 mm worst pair against 60); the world-frame orientation
    # stage then relabels with the registered sensors' consensus
    if (params.method == "robust" and params.robust_relabel
            and getattr(params, "registration_frames", "faced") != "all"):
        ev, pre_mirrored = _relabel_cameras(ev)
    names = list(ev.sensor_names)
    P, js = ev.positions, ev.joint_set
    # R, O and the validity depend on the evidence alone (and the occlusion tolerance):
    # kept per evidence like the displacements, so a sigma/rho Re-fuse measures D only
    tol = params.occlusion_tol_m
    part = _positions_cached(full_ev, P, ("position_terms", tol), lambda P: sc.position_terms(
        P, ev.states, ev.surface_z, ev.has_depth, ev.depth_done, tol))
    scores = sc.measure(P, ev.states, ev.surface_z, ev.has_depth, ev.depth_done, ev.fps,
                        params, names, _positions_cached(full_ev, P, "displacements",
                                                         sc.displacements), part)
    gating = gt.face_gating(ev.faces, ev.has_color, scores.available, ev.faces_searched,
                            params, names)
    reg, geo, gating = _register(ev, params, scores, gating)
    reg.positions = None                      # in the geometry now; nothing else reads it
    mirror = gt.check_mirrors(gating, geo, ev.has_color, params)

    def finish():
        terms = sc.final_terms(scores, geo.normals, geo.positions, geo.centres, geo.valid,
                               ev.has_depth, gating.front)
        geo.normals = None                    # the largest array: not needed any more
        return terms, gt.swap_back(mirror, geo, terms, js)
    stage = {}
    if params.method == "robust" and not mirror.unmirrored.any():
        # the robust method's orientation (and the resampling it reads) needs the world
        # positions, validity, views and faces only, none of which the final terms or
        # swap_back change here (nothing is swapped back): it runs beside them into the
        # robust stage cache, where the method finds it (robust.method.orient_ahead)
        (terms, swap_warnings), _ = run_aside(
            finish, lambda: rb.orient_ahead(ev, geo, gating, params, stage))
    else:
        terms, swap_warnings = finish()
    warnings = (list(ev.warnings) + scores.warnings + gating.warnings
                + reg.warnings
                + (_unreachable_warnings(reg, names) if reg.info is None else [])
                + mirror.warnings
                + swap_warnings + gt.face_coverage_warnings(gating, geo, ev.has_color, params))
    return _Early(ev=ev, names=names, pre_mirrored=pre_mirrored, terms=terms, geo=geo,
                  gating=gating, reg=reg, mirror=mirror, warnings=warnings, stage=stage)


def _positions_cached(ev, P, name, fn):
    """fn(P), kept on the evidence's cache for the evidence's own (read-only) positions
    array: what depends on the positions alone is computed once, not per parameter set.
    Another array (a subset's or relabelled copy) gets fn(P), computed and not kept."""
    if P is not getattr(ev, "positions", None):
        return fn(P)
    c = _robust_cache(ev)
    hit = c.get(name)
    if hit is None or hit[0] is not P:       # the array itself is kept: no reused id()
        hit = c[name] = (P, fn(P))
    return hit[1]


def _robust_cache(ev) -> dict:
    """A dict kept on the evidence for the robust method's position-only results."""
    c = getattr(ev, "_robust_cache", None)
    if c is None:
        c = {}
        try:
            ev._robust_cache = c
        except AttributeError:
            return {}
    return c


def _relabel_cameras(ev: Evidence):
    """The robust method's stage 0: per camera, in its own space (no registration needed),
    the frames whose skeleton is mirrored (a back-facing fit) found from label-independent
    cues (robust.orientation) and swapped back, with every per-joint array. Registration
    then pairs correctly labelled skeletons. Returns (evidence, (C, T) bool)."""
    import copy
    from .robust.orientation import orientation, relabel
    C, T = ev.positions.shape[:2]
    # depends on the positions alone: cached on the evidence, so a re-fuse skips it
    cache = _robust_cache(ev)
    flags = cache.get("camera_mirrored")
    if flags is None or flags.shape != (C, T) or cache.get("camera_names") != ev.sensor_names:
        flags = np.zeros((C, T), bool)
        valid = np.isfinite(ev.positions).all(axis=-1)
        for c in range(C):
            if valid[c].any():
                o = orientation(ev.positions[c:c + 1], valid[c:c + 1], ev.joint_set,
                                fps=ev.fps)
                flags[c] = o["mirrored"][0]
        cache["camera_mirrored"], cache["camera_names"] = flags, list(ev.sensor_names)
    if not flags.any():
        return ev, flags
    out = copy.copy(ev)
    out.positions, out.states, out.surface_z, out.moments = relabel(
        ev.positions, flags, ev.joint_set.mirror, ev.states, ev.surface_z, ev.moments)
    return out, flags


def _register(ev: Evidence, params, scores: sc.Scores, gating: gt.Gating):
    """Registration and the gating that needs geometry: (Registration, Geometry, Gating).

    Continuity needs the sensors in one frame, and registration needs sensors faced
    together, so: register from the frames near a face (first pass), follow the front and
    apply continuity with that geometry, then register again from the frames faced by face,
    gap filling or continuity (second pass). Without gating, one pass on every frame."""
    P, names = ev.positions, list(ev.sensor_names)

    def reg_from(faced, pending=None) -> Registration:
        return _register_cached(ev, faced, P, scores, params, names, pending)

    def geo_of(reg) -> Geometry:
        # the skeletons with each sensor's depth bias removed, where it was estimated
        Pb = P if reg.positions is None else reg.positions
        return geometry(reg, Pb, scores.valid, scores.has_depth, ev.moments, ev.has_depth,
                        params, ev.joint_set)

    def reg_geo(faced):
        """The one pass's registration and geometry: the registration's pair residuals
        (which the geometry does not read) measured beside the geometry."""
        pending = []
        reg = reg_from(faced, pending)
        if not pending:
            return reg, geo_of(reg)
        _, geo = run_aside(pending[0], lambda: geo_of(reg))
        return reg, geo

    if not gating.gated:
        reg, geo = reg_geo(gating.faced)
        gating.faced = geo.available.copy()
        return reg, geo, gating
    if params.registration_frames == "all":
        # registration needs no faces (both label hypotheses per frame and pair): one pass
        # on every frame the sensors track, then the front and continuity with it
        reg, geo = reg_geo(scores.available)
        gating = gt.follow_front(gating, geo, params)
        gating.faced &= geo.available
        if params.method != "paper":
            gating.faced = geo.available.copy()
        return reg, geo, gating
    reg = reg_from(gt.registration_frames(gating, ev.has_color, scores.available, params))
    geo = geo_of(reg)
    gating = gt.follow_front(gating, geo, params)
    if ev.extrinsics is None:
        second = gating.faced & (gating.reasons != FALLBACK)
        reg2 = reg_from(second)
        # keep the second pass where it reaches as many sensors and agrees better with the
        # joints of the frames it was fitted on: a pass that chained through a mirrored-twin
        # fit (a back-facing skeleton matches its front-facing twin turned by 180 degrees)
        # leaves large disagreements there
        usable2 = usable_joints(scores.S1, second, params.registration_min_s1) & scores.valid
        # the world-frame note once, from whichever pass gave one first
        warnings = (reg.warnings + reg2.warnings)[:1]
        if reg2.reach.sum() > reg.reach.sum() or (
                reg2.reach.sum() == reg.reach.sum()
                and disagreement(P, usable2, reg2) <= disagreement(P, usable2, reg)):
            reg = reg2
            geo = None                          # free the first pass's arrays first
            geo = geo_of(reg)
            gating.faced &= geo.available
        reg.warnings = warnings
    if params.method != "paper":
        gating.faced = geo.available.copy()
    return reg, geo, gating


def _register_cached(ev, faced, P, scores, params, names, pending=None) -> Registration:
    """registration.register, reused from the evidence's cache when its inputs are the same
    (the usable joints, the positions, the extrinsics and every registration parameter):
    a Re-fuse that changes only how the joints are fused (weights, filter, bones, feet)
    does not register again. Registration is most of a re-fuse's time on long takes.

    pending: a list, or None. Given, a registration computed here comes back without its
    pair residuals and the call that measures them (sets them and keeps the registration
    in the cache) is appended to it: the caller runs it (before reading residuals_mm)."""
    import copy
    import hashlib
    # (registering from R and O alone, D taken as 1, would make the registration independent
    # of sigma/rho; measured on second_model it costs the sensor graph 8-10 mm of
    # translation, so every method registers from S1 as the spec says)
    S1 = scores.S1
    usable = usable_joints(S1, faced, params.registration_min_s1) & scores.valid
    def digest(a):
        h = hashlib.blake2b(digest_size=16)
        h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
        return h.digest()
    h = hashlib.blake2b(digest_size=16)
    h.update(digest(usable))
    # the positions' digest once per evidence (hashing a 10-minute take's takes ~0.1 s)
    h.update(_positions_cached(ev, P, "positions_digest", digest))
    h.update(digest(ev.extrinsics))
    h.update(repr(sorted((k, v) for k, v in params.as_dict().items()
                         if k.startswith("registration"))).encode())
    h.update(repr(list(names)).encode())
    from .pairwise import MAX_FRAMES            # the pair fits' sample size is an input too
    h.update(repr(MAX_FRAMES).encode())
    key = h.hexdigest()
    # the rays' lengths the depth biases are removed along: the positions' alone
    from .pairwise import ray_norms
    norms = lambda: _positions_cached(ev, P, "ray_norms", ray_norms)
    cache = _robust_cache(ev).setdefault("registration", {})
    hit = cache.get(key)
    if hit is None:
        out, residuals = register_poses(faced, P, S1, scores.valid, ev.extrinsics, params,
                                        names, mirror=ev.joint_set.mirror, norms=norms,
                                        finite=scores.valid)  # finite3(P): position_terms'
        out.warnings = list(out.warnings)

        def keep():
            out.residuals_mm = residuals()
            if len(cache) >= 4:
                cache.clear()
            # kept without the debiased skeletons (take-long, read by the geometry only):
            # rebuilt from the biases on a hit, the same numbers (and only once complete)
            hit = copy.copy(out)
            hit.positions = None
            hit.warnings = list(out.warnings)
            cache[key] = hit
        if pending is None:
            keep()
        else:
            pending.append(keep)
        return out
    else:
        out = copy.copy(hit)
        if hit.bias_m is not None:
            out.positions = debiased(P, hit.bias_m, norms)
    out.warnings = list(hit.warnings)
    return out


def _unreachable_warnings(reg: Registration, names) -> list:
    return [f"{names[c]}: cannot be registered (never faced together with a registered "
            "sensor on enough joints): its data is unused" for c in np.flatnonzero(~reg.reach)]
