"""The robust method end to end, from registered sensor skeletons to the cleaned motion.

    run(Pw, valid, states, terms, js, fps, params, view=None, found=None,
        registration_mm=None) -> dict

Stages, each switchable by a parameter (see fusion/params.py) and each a module with plain
arrays in and out:

1. orientation + relabel (``robust_relabel``): mirrored skeletons swapped back;
2. weights + cross-fade + robust average (``robust_crossfade_frames``, ...);
3. gaps (``gap_interp_frames``): every joint in every frame, filled values marked;
4. filter (``filter``: butterworth / one_euro / none; per-group cutoffs);
5. bone lengths (``bone_lengths``);
6. foot contacts (``foot_lock``);
7. quality figures (always).
"""
from __future__ import annotations

import numpy as np

from ...result import SOURCE_FILLED
from ...cleanup import bones as B_
from ...cleanup import feet as FT_
from ...cleanup import filters as FL_
from ...cleanup import gaps as G_
from ...cleanup import quality as Q_
from .orientation import orientation, relabel
from .weighted import crossfade, robust_average, sensor_weights

FILTERS = ("butterworth", "one_euro", "none")


def group_cutoffs(js, params) -> np.ndarray:
    """(J,) cutoff in Hz per joint from the per-group parameters."""
    fc = np.full(len(js), float(params.filter_torso_hz))
    for g, idx in js.groups.items():
        if g.endswith("_arm"):
            fc[list(idx)] = params.filter_arms_hz
        elif g.endswith("_leg"):
            fc[list(idx)] = params.filter_legs_hz
        elif g == "head":
            fc[list(idx)] = params.filter_head_hz
    return fc


def smooth(pos, js, fps, params):
    """The temporal filter of the parameters on NaN-free positions (T, J, 3)."""
    kind = params.filter
    if kind == "none" or pos.shape[0] < 3:
        return pos.copy()
    if kind == "one_euro":
        return FL_.one_euro(pos, fps, params.one_euro_min_cutoff, params.one_euro_beta)
    fc = group_cutoffs(js, params)
    fc = np.where(fc < 0.5 * fps, fc, 0.0)           # at or above Nyquist: unfiltered
    return FL_.filtfilt(pos, fc[:, None], fps, order=params.filter_order)


def _orient(Pw, valid, js, fps, view, found, cache, warnings):
    """The world-frame orientation stage, reused from the cache for the same positions."""
    key = None
    if cache is not None:
        import hashlib
        h = hashlib.blake2b(digest_size=16)
        for a in (Pw, valid, found):
            h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
        key = h.hexdigest()
    if key is not None and cache.get("orientation_key") == key:
        ori = cache["orientation"]
    else:
        ori = orientation(Pw, valid, js, view=view, found=found, fps=fps)
        if key is not None:
            cache["orientation_key"], cache["orientation"] = key, ori
    weak = [s for s in ori["segments"] if s["confidence"] < 0.2]
    if weak:
        warnings.append(f"orientation: the actor's facing is uncertain in {len(weak)} of "
                        f"{len(ori['segments'])} stretches of the take (few cues: "
                        "feet, knees, walking direction, faces); mirrored views there may "
                        "be mislabelled")
    return ori


def _cleanup(pos, measured, js, fps, params, up, warnings, confidence=None):
    """Filter, bone lengths, foot contacts on a NaN-free motion (skipped, with a warning,
    where holes are left because gap filling is off); confidence (T, J) how surely the
    sensors saw each joint-frame (weights the foot anchors). Returns (pos, contact, floor,
    lengths)."""
    T = pos.shape[0]
    contact = np.zeros((T, 2), bool)
    if not np.isfinite(pos).all():
        if params.filter != "none" or params.bone_lengths or params.foot_lock:
            warnings.append("temporal cleanup skipped: the fused motion has holes "
                            "(gap_fill is off)")
        return pos, contact, 0.0, B_.bone_lengths(pos, js.parents)
    pos = smooth(pos, js, fps, params)
    # lengths from the measured joint-frames only (a filled value carries no evidence)
    lengths = B_.bone_lengths(pos, js.parents, weights=measured.astype(float))
    if params.bone_lengths:
        pos = B_.fit_lengths(pos, js.parents, lengths)
    floor = FT_.floor_height(pos, js, up)
    if params.foot_lock:
        contact, floor = FT_.detect_contacts(pos, js, fps, up, speed_mps=params.foot_speed_mps,
                                             height_m=params.foot_height_m)
        # the contacts reported are the ones held: a gliding stretch was not one
        pos, contact = FT_.lock_feet(pos, js, contact, up, floor,
                                     lengths if params.bone_lengths else None,
                                     params.foot_blend_frames, params.foot_lock_radius_m,
                                     confidence=confidence, fps=fps,
                                     glide_mps=params.foot_glide_mps, return_held=True)
    return pos, contact, floor, lengths


def run(Pw, valid, states, terms, js, fps, params, *, view=None, found=None,
        registration_mm=None, pre_mirrored=None, cache=None, force=None,
        exclude=None) -> dict:
    """Pw (C, T, J, 3) registered world positions as labelled; valid (C, T, J); states
    (C, T, J); terms dict of (C, T, J) "R", "O", "D", "F" (NaN: no data); view (C, T, 3);
    found (C, T) faces found; registration_mm (C,) per-sensor registration residual;
    pre_mirrored (C, T) the sensor-frames already swapped back in camera space (before
    registration, see core._relabel_cameras): this stage then only catches what that missed,
    with the registered sensors' consensus, and the weights treat both alike; cache: a dict
    kept with the evidence, where the orientation of the same world positions is reused (a
    re-fuse that changes only the weights or the cleanup does not redo it); force, exclude
    (C, T, J) bool the user's overrides (select.override_masks). They name the actor's
    joints, so they apply after the relabelling: "force cam2 for ElbowLeft" is the actor's
    left elbow, whichever label cam2 gave it.

    Returns dict: positions (T, J, 3) (no NaN unless no sensor ever saw anything), source
    (T, J) int (SOURCE_FILLED where filled), filled (T, J), mirrored (C, T), front (T, 3),
    up (3,), contact (T, 2), floor, lengths (J,), quality (dict of arrays), orientation,
    warnings, share (C, T, J) each sensor's share of the weight."""
    C, T, J = valid.shape
    warnings = []
    mirrored = np.zeros((C, T), bool)
    ori = None
    if params.robust_relabel and C and T:
        ori = _orient(Pw, valid, js, fps, view, found, cache, warnings)
        mirrored = ori["mirrored"]
    if mirrored.any():
        mi = js.mirror
        Pw, valid, states = relabel(Pw, mirrored, mi, valid, states)
        terms = {k: relabel(np.asarray(terms[k]), mirrored, mi) for k in ("R", "O", "D", "F")}
    if pre_mirrored is not None:
        # swapped in camera space and again here: back to as recorded, i.e. not mirrored
        mirrored = mirrored ^ pre_mirrored
    if exclude is not None:
        valid = valid & ~exclude
    if force is not None:
        valid = np.where(force.any(axis=0)[None], force & valid, valid)
    w = sensor_weights(terms["R"], terms["O"], terms["D"], terms["F"], mirrored=mirrored,
                       registration_mm=registration_mm,
                       inferred_weight=params.robust_inferred_weight,
                       mirrored_weight=params.robust_mirrored_weight)
    w = crossfade(np.where(valid, w, 0.0), params.robust_crossfade_frames)
    # a cross-faded weight can reach 0 at a lone frame; keep the data there
    w = np.where(valid & (w <= 0), 1e-6, w)
    pos, source, dis, share = robust_average(Pw, w, scale_m=params.robust_scale_m,
                                             reject_m=params.robust_reject_m)
    filled = np.zeros((T, J), bool)
    if params.gap_fill and params.gap_guesses:
        tracked = (np.nan_to_num(np.asarray(terms["R"], np.float64), nan=0.0) >= 0.75) & valid
        drop = G_.short_guesses(np.isfinite(pos).all(axis=-1), tracked.any(axis=0),
                                params.gap_interp_frames)
        if force is not None:
            drop &= ~force.any(axis=0)      # the user chose that sensor there, guess or not
        pos[drop] = np.nan
    measured = np.isfinite(pos).all(axis=-1)
    if params.gap_fill:
        pos, filled, never = G_.fill_gaps(pos, js.parents, params.gap_interp_frames)
        if never.any():
            warnings.append("no sensor ever saw " + ", ".join(js.names[j] for j in
                            np.flatnonzero(never)) + ": placed at a token offset from the "
                            "parent joint (marked filled)")
    source = np.where(filled, SOURCE_FILLED, source)
    up = ori["up"] if ori is not None else np.array([0.0, 1.0, 0.0])
    # how surely the sensors saw each fused joint-frame: the total weight behind it, 1 for
    # a tracked frontal view, 0 where the value was filled
    conf = np.where(filled, 0.0, np.minimum(w.sum(axis=0), 1.0))
    pos, contact, floor, lengths = _cleanup(pos, measured, js, fps, params, up, warnings,
                                            conf)
    q = Q_.quality(pos, js, fps, disagreement_m=dis, contact=contact, up=up,
                   sensor_positions=Pw, registration_mm=registration_mm, filled=filled)
    return dict(positions=pos, source=source, filled=filled, mirrored=mirrored,
                front=(ori["front"] if ori is not None else np.full((T, 3), np.nan)),
                up=up, contact=contact, floor=floor, lengths=lengths, quality=q,
                orientation=ori, warnings=warnings, share=share)
