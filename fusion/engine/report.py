"""The provenance / registration report of a fusion (what ``fuse --report`` writes)."""
from __future__ import annotations

import numpy as np

from .faces import REASONS
from .select import switches


def _num(x):
    x = float(x)
    return round(x, 6) if np.isfinite(x) else None


def build_report(result) -> dict:
    """A JSON-ready dict: per sensor coverage, faced fraction and reasons, registration
    (world frame, residuals per pair, poses), switches per joint, warnings and params."""
    js = result.joint_set
    T = result.n_frames
    C = len(result.sensor_names)
    sensors = {}
    for c, name in enumerate(result.sensor_names):
        have = np.isfinite(result.terms["R"][c]).any(axis=1) if T else np.zeros(0, bool)
        reasons = {r: int((result.face_reason[c] == k).sum()) for k, r in enumerate(REASONS)}
        W = result.world_from_camera[c]
        sensors[name] = dict(
            frames_with_skeleton=int(have.sum()),
            coverage=_num(have.mean()) if T else 0.0,
            faced_fraction=_num(result.faced[c].mean()) if T else 0.0,
            face_reasons=reasons,
            joints_used=int((result.source == c).sum()),
            # frames whose skeleton was used with left/right swapped back (mirrored fit)
            unmirrored_frames=(int(result.unmirrored[c].sum())
                               if result.unmirrored is not None else 0),
            registered=bool(np.isfinite(W).all()),
            world_from_camera=[[_num(v) for v in row] for row in W],
        )
    _registration_states(result, sensors)
    # the robust method: the weight factor each sensor's back-facing (mirrored) views had,
    # measured or fixed, and why (robust.backviews)
    mw = (getattr(result, "quality_summary", None) or {}).get("mirrored_weights")
    if mw:
        for name, s in mw["sensors"].items():
            if name in sensors:
                sensors[name]["mirrored_weight"] = s["weight"]
                sensors[name]["mirrored_weight_status"] = s["status"]
    sw = switches(result.source) if T else np.zeros(len(js), int)
    used = np.isfinite(result.positions).all(axis=-1)
    rep = dict(
        method=result.params.method,
        frames=T, fps=result.fps, joint_set=js.name,
        world_frame=result.world,
        coverage=_num(used.mean()) if T else 0.0,
        sensors=sensors,
        registration=dict(mode=result.params.registration,
                          frames=getattr(result.params, "registration_frames", "faced"),
                          loops=(getattr(result, "registration_info", None) or {}).get("loops", []),
                          residuals_mm={k: _num(v) for k, v in result.residuals_mm.items()}),
        switches_per_joint={js.names[j]: int(sw[j]) for j in range(len(js))},
        # frames where the actor's front (gating, mirror check, fallback) was known
        front_known_fraction=(_num(np.isfinite(result.front).all(axis=1).mean())
                              if getattr(result, "front", None) is not None and T else 0.0),
        warnings=list(result.warnings),
        params=result.params.as_dict(),
    )
    from ..result import SOURCE_BLEND, SOURCE_FILLED, SOURCE_NONE
    src = result.source
    rep["provenance"] = dict(
        single_sensor=int((src >= 0).sum()), blend=int((src == SOURCE_BLEND).sum()),
        filled=int((src == SOURCE_FILLED).sum()), none=int((src == SOURCE_NONE).sum()))
    if getattr(result, "quality_summary", None) is not None:
        # the robust method's figures without ground truth (fusion.cleanup.quality)
        rep["quality"] = result.quality_summary
    sync = getattr(result, "sync", None)
    if sync:
        add_sync(rep, sync)
    if result.world_from_camera_t is not None and T:
        from .registration import rotation_angle_deg
        Wt, W = result.world_from_camera_t, result.world_from_camera
        ok = np.isfinite(W).all(axis=(1, 2))
        dt = np.linalg.norm(Wt[ok, :, :3, 3] - W[ok, None, :3, 3], axis=-1) * 1000
        rel = np.einsum("ctba,cbd->ctad", Wt[ok, :, :3, :3], W[ok, :3, :3])
        rep["registration"]["per_frame_vs_take"] = dict(
            max_translation_mm=_num(dt.max()) if dt.size else None,
            max_rotation_deg=_num(rotation_angle_deg(rel).max()) if dt.size else None)
    return rep


def _registration_states(result, sensors: dict) -> None:
    """Per sensor its registration state (reference, registered, refused, unreachable), why,
    the residual and inlier frames of the link that placed it, its depth bias and a
    time_offset_s key (null until the clock stage fills it)."""
    info = getattr(result, "registration_info", None) or {}
    names = list(result.sensor_names)
    for c, name in enumerate(names):
        s = sensors[name]
        st = info.get("state")
        s["state"] = st[c] if st else ("registered" if s["registered"] else "unreachable")
        s["reason"] = (info.get("reason") or [""] * len(names))[c]
        s["residual_mm"] = _num((info.get("residual_mm") or [np.nan] * len(names))[c])
        s["inlier_frames"] = int((info.get("inlier_frames") or [0] * len(names))[c])
        s["bias_m"] = _num((info.get("bias_m") or [0.0] * len(names))[c])
        # the clock stage's estimate replaces this when it ran (add_sync)
        s["time_offset_s"] = None


def add_sync(rep: dict, sync: dict) -> None:
    """Per sensor its clock (time_offset_s, drift_ppm, clock_source) and actor; refused
    duplicates listed as sensors that are not registered; a ``clocks`` section."""
    sensors = rep["sensors"]
    for name, k in sync.get("clocks", {}).items():
        if name in sensors:
            sensors[name]["time_offset_s"] = _num(k["time_offset_s"])
            sensors[name]["clock_drift_ppm"] = _num(k["drift_ppm"])
            sensors[name]["clock_source"] = k["source"]
    for name, a in sync.get("actors", {}).items():
        if name in sensors:
            sensors[name]["actor_body_ids"] = list(a["body_ids"])
    for name, why in sync.get("refused", {}).items():
        if name not in sensors:
            sensors[name] = dict(registered=False, state="refused", reason=why,
                                 world_from_camera=[[None] * 4 for _ in range(4)])
    rep["clocks"] = dict(mode=sync.get("mode"), sensors=sync.get("clocks", {}),
                         duplicates=list(sync.get("duplicates", [])))
