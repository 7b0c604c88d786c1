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
from ...rigid import finite3
from ...cleanup import bones as B_
from ...cleanup import feet as FT_
from ...cleanup import filters as FL_
from ...cleanup import gaps as G_
from ...cleanup import quality as Q_
from ...parallel import run_aside, run_beside, split_parts, thread_map
from . import backviews as BV_
from .orientation import orientation, relabel
from .weighted import base_weights, crossfade, robust_average, sensor_weights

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


# The parameters read only after the orientation stage (weights, average, gaps, cleanup):
# a change of these alone leaves every earlier stage as it was, so the engine keeps those
# (core._early_cached keys its cache on every parameter but these and the overrides).
# tests/core/test_refuse_cache.py checks that no earlier stage reads one of them.
WEIGHT_PARAMS = ("robust_mirrored_weight", "robust_inferred_weight", "robust_crossfade_frames",
                 "robust_scale_m", "robust_reject_m", "robust_mirrored_auto")
LATE_PARAMS = WEIGHT_PARAMS + (
    "gap_fill", "gap_interp_frames", "gap_guesses", "gap_guess_s", "filter", "filter_order",
    "filter_torso_hz", "filter_head_hz", "filter_arms_hz", "filter_legs_hz",
    "one_euro_min_cutoff", "one_euro_beta", "bone_lengths", "foot_lock", "foot_speed_mps",
    "foot_height_m", "foot_blend_frames", "foot_lock_radius_m", "foot_glide_mps",
    "foot_adaptive")


def _orient(Pw, valid, js, fps, view, found, cache, warnings):
    """The world-frame orientation stage, reused from the cache (which belongs to these
    inputs, see run)."""
    ori = cache.get("orientation") if cache is not None else None
    if ori is None:
        ori = orientation(Pw, valid, js, view=view, found=found, fps=fps)
        if cache is not None:
            cache["orientation"] = ori
    flips = [s for s in ori["segments"] if s.get("flipped")]
    if flips:
        warnings.append("orientation: the actor's facing could not be followed at output "
                        "frame" + ("s " if len(flips) > 1 else " ")
                        + ", ".join(str(s["first"]) for s in flips) + " (a turn faster than "
                        "the views show, or guessed hips and shoulders); it was decided "
                        "again from there (check the left/right labels around it)")
    weak = [s for s in ori["segments"] if s["confidence"] < 0.2]
    if weak:
        warnings.append(f"orientation: the actor's facing is uncertain in {len(weak)} of "
                        f"{len(ori['segments'])} stretches of the take (few cues: "
                        "feet, knees, walking direction, faces); mirrored views there may "
                        "be mislabelled")
    return ori


def _cleanup(pos, measured, js, fps, params, up, warnings, confidence=None, beside=None):
    """Filter, bone lengths, foot contacts on a NaN-free motion (skipped, with a warning,
    where holes are left because gap filling is off); confidence (T, J) how surely the
    sensors saw each joint-frame (weights the foot anchors); beside(pos, moved): a job run
    beside the foot contacts on the motion before them, moved the joints they may move.
    Returns (pos, contact, floor, lengths, beside's result or None)."""
    T = pos.shape[0]
    contact = np.zeros((T, 2), bool)
    if not np.isfinite(pos).all():
        if params.filter != "none" or params.bone_lengths or params.foot_lock:
            warnings.append("temporal cleanup skipped: the fused motion has holes "
                            "(gap_fill is off)")
        return pos, contact, 0.0, B_.bone_lengths(pos, js.parents), None
    if params.foot_lock and params.foot_adaptive:
        pos = FT_.hold_unseen_ends(pos, measured, js, fps, speed_mps=params.foot_speed_mps)
    pos = smooth(pos, js, fps, params)
    # lengths from the measured joint-frames only (a filled value carries no evidence)
    lengths = B_.bone_lengths(pos, js.parents, weights=measured.astype(float))
    if params.bone_lengths:
        pos = B_.fit_lengths(pos, js.parents, lengths)
    floor = FT_.floor_height(pos, js, up)
    if not params.foot_lock:
        return pos, contact, floor, lengths, None

    def feet():
        contact, floor_, noise = FT_.detect_contacts(
            pos, js, fps, up, speed_mps=params.foot_speed_mps, height_m=params.foot_height_m,
            adaptive=params.foot_adaptive, stay_radius_m=params.foot_lock_radius_m,
            return_noise=True)
        # the contacts reported are the ones held: a gliding stretch was not one
        # (lock_feet works on its own copy: pos stays as it is for the job beside)
        new, held = FT_.lock_feet(pos, js, contact, up, floor_,
                                  lengths if params.bone_lengths else None,
                                  params.foot_blend_frames, params.foot_lock_radius_m,
                                  confidence=confidence, fps=fps,
                                  glide_mps=params.foot_glide_mps, return_held=True,
                                  noise_m=noise if params.foot_adaptive else None)
        return new, held, floor_
    if beside is None:
        (pos, contact, floor), side = feet(), None
    else:
        # the foot contacts are mostly Python loops (the GIL), the job beside take-long
        # numpy work: side by side they share the two cores well
        moved = FT_.leg_joints(js)
        (pos, contact, floor), side = run_beside(feet, lambda: beside(pos, moved))
    return pos, contact, floor, lengths, side


# A long take's per-frame work is split into stretches of at least this many frames, one
# job each on the thread pool (numpy releases the GIL on arrays this big). Every frame's
# numbers are computed exactly as in one piece: the split is only where the work runs.
SPLIT_FRAMES = 2000


def _frame_parts(T: int) -> list:
    """[(start, stop)] frame stretches covering 0..T, one per worker (one for short takes)."""
    return split_parts(T, SPLIT_FRAMES)


def _joint_parts(T: int, J: int) -> list:
    """[(start, stop)] stretches of joints, one per worker on long takes (else one)."""
    if T < SPLIT_FRAMES * 2:
        return [(0, J)]
    return split_parts(J, 1)


def _robust_average(P, w, **kw):
    """weighted.robust_average over stretches of frames side by side: it works per joint and
    frame (its sums are over the sensors), so the stretches give the same numbers."""
    parts = _frame_parts(P.shape[1])
    if len(parts) == 1:
        return robust_average(P, w, **kw)
    out = thread_map(lambda ab: robust_average(P[:, ab[0]:ab[1]], w[:, ab[0]:ab[1]], **kw),
                     parts)
    return (np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out]),
            np.concatenate([o[2] for o in out]), np.concatenate([o[3] for o in out], axis=1))


def _overridden(valid, force, exclude):
    """valid (C, T, J) with the user's overrides applied."""
    if exclude is not None:
        valid = valid & ~exclude
    if force is not None:
        valid = np.where(force.any(axis=0)[None], force & valid, valid)
    return valid


def _cache_key(values, force, exclude) -> str:
    """The key of a cached stage of these inputs (the cache belongs to them, see run): the
    values of the parameters it reads and the user's overrides (C, T, J) bool or None."""
    import hashlib
    h = hashlib.blake2b(repr(list(values)).encode(), digest_size=16)
    for a in (force, exclude):
        h.update(b"-" if a is None or not a.any() else np.packbits(a).tobytes())
    return h.hexdigest()


# What the measured mirrored weights read besides the inputs and the overrides: the weight
# parameters and the temporal filter (the differences are low-passed as the cleanup does)
BACKVIEW_PARAMS = ("robust_mirrored_auto", "robust_mirrored_weight",
                   "robust_inferred_weight", "robust_scale_m", "filter", "filter_order",
                   "filter_torso_hz", "filter_head_hz", "filter_arms_hz", "filter_legs_hz")


def _backview_weights(Pw, valid, terms, mirrored, js, fps, params, force, exclude, cache):
    """(C,) the mirrored factor per sensor (rounded to 0.01: the measure is no finer, and a
    filter change that leaves them so keeps the cached average) and the measure (None:
    the fixed factor, robust_mirrored_auto off). See robust.backviews."""
    C = valid.shape[0]
    if not params.robust_mirrored_auto:
        return np.full(C, float(params.robust_mirrored_weight)), None
    key = None
    if cache is not None:
        key = _cache_key([getattr(params, k) for k in BACKVIEW_PARAMS], force, exclude)
        hit = cache.get("backviews")
        if hit is not None and hit[0] == key:
            return hit[1]
    fc = None
    if params.filter != "none":
        # One Euro: measured as the Butterworth of the same group cutoffs (an approximation)
        fc = group_cutoffs(js, params)
        fc = np.where(fc < 0.5 * fps, fc, 0.0)
    meas = BV_.measure(Pw, _overridden(valid, force, exclude), terms["R"], mirrored, fps,
                       cutoffs=fc, order=params.filter_order, scale_m=params.robust_scale_m)
    # floored at the inferred weight: a tracked back view is a measurement, an inferred
    # joint a guess from the rest of the body
    w = np.round(BV_.weights(meas, params.robust_mirrored_weight,
                             params.robust_inferred_weight), 2)
    out = (w, meas)
    if cache is not None:
        cache["backviews"] = (key, out)
    return out


def _base_weights(terms, params):
    """weighted.base_weights of the terms (what _average's weights read before the mirrored
    factors)."""
    return base_weights(terms["R"], terms["O"], terms["D"], terms["F"],
                        inferred_weight=params.robust_inferred_weight)


def _average(Pw, valid, terms, mirrored, registration_mm, force, exclude, params,
             mirrored_weight=None, base=None):
    """Weights, cross-fade and the robust average: (positions, source, disagreement,
    share, tracked (T, J) some sensor tracks the joint-frame, the total weight (T, J)).
    mirrored_weight (C,) the factor per sensor (None: robust_mirrored_weight); base the
    _base_weights of terms computed earlier (overwritten) or None."""
    valid = _overridden(valid, force, exclude)
    if mirrored_weight is None:
        mirrored_weight = params.robust_mirrored_weight
    else:
        mirrored_weight = BV_.where_measured(mirrored_weight, valid, terms["R"], mirrored,
                                             params.robust_mirrored_weight)
    C, T, J = valid.shape
    w = np.empty((C, T, J), np.float32)
    tracked_any = np.empty((T, J), bool)

    def weights_of(ab):
        """The weights of joints a..b: per joint they are their own (the cross-fade runs
        along each sensor's and joint's frames), so stretches of joints run side by side
        with the same numbers."""
        j = (slice(None), slice(None), slice(*ab))
        mw = mirrored_weight
        if np.ndim(mw) == 3:
            mw = mw[j]
        wj = sensor_weights(terms["R"][j], terms["O"][j], terms["D"][j], terms["F"][j],
                            mirrored=mirrored, registration_mm=registration_mm,
                            inferred_weight=params.robust_inferred_weight,
                            mirrored_weight=mw, base=None if base is None else base[j])
        wj = crossfade(np.where(valid[j], wj, 0.0), params.robust_crossfade_frames)
        # a cross-faded weight can reach 0 at a lone frame; keep the data there
        w[j] = np.where(valid[j] & (wj <= 0), 1e-6, wj)
        # what the late stages read of the weights: the joint-frames some sensor tracks
        # (not only guesses; NaN >= 0.75 is False)
        tracked_any[:, ab[0]:ab[1]] = ((np.asarray(terms["R"][j]) >= 0.75)
                                       & valid[j]).any(axis=0)
    thread_map(weights_of, _joint_parts(T, J))
    pos, source, dis, share = _robust_average(Pw, w, scale_m=params.robust_scale_m,
                                              reject_m=params.robust_reject_m)
    # and the total weight behind each fused joint-frame
    return pos, source, dis, share, tracked_any, w.sum(axis=0)


def _gaps(pos, tracked_any, js, fps, params, force):
    """The gap stages on a copy of the average's positions (the cached average stays as it
    was): (positions, filled (T, J), measured (T, J) before the filling, never (J,) the
    joints no sensor ever saw, or None without gap filling)."""
    pos = pos.copy()
    filled = np.zeros(pos.shape[:2], bool)
    if params.gap_fill and params.gap_guesses:
        # in seconds: how fast a limb's pose drifts from the tracked frames' is a matter
        # of time, not of the frame rate
        drop = G_.short_guesses(finite3(pos), tracked_any,
                                int(round(params.gap_guess_s * fps)))
        if force is not None:
            drop &= ~force.any(axis=0)      # the user chose that sensor there, guess or not
        pos[drop] = np.nan
    measured = finite3(pos)
    never = None
    if params.gap_fill:
        # filled in place: pos is this run's own copy
        pos, filled, never = G_.fill_gaps(pos, js.parents, params.gap_interp_frames,
                                          overwrite=True)
    return pos, filled, measured, never


def run(Pw, valid, states, terms, js, fps, params, *, view=None, found=None,
        registration_mm=None, pre_mirrored=None, cache=None, force=None,
        exclude=None) -> dict:
    """Pw (C, T, J, 3) registered world positions as labelled; valid (C, T, J); states
    (C, T, J); terms dict of (C, T, J) "R", "O", "D", "F" (NaN: no data); view (C, T, 3);
    found (C, T) faces found; registration_mm (C,) per-sensor registration residual;
    pre_mirrored (C, T) the sensor-frames already swapped back in camera space (before
    registration, see core._relabel_cameras): this stage then only catches what that missed,
    with the registered sensors' consensus, and the weights treat both alike; cache: a dict
    that belongs to these exact inputs (the caller keeps one per set of them: core keeps one
    per set of early parameters), where the orientation, the relabelled arrays and the
    weighted average (per weight parameters and overrides) are kept, so a re-fuse that
    changes only the cleanup redoes only the late stages; force, exclude
    (C, T, J) bool the user's overrides (select.override_masks). They name the actor's
    joints, so they apply after the relabelling: "force cam2 for ElbowLeft" is the actor's
    left elbow, whichever label cam2 gave it.

    Returns dict: positions (T, J, 3) (no NaN unless no sensor ever saw anything), source
    (T, J) int (SOURCE_FILLED where filled), filled (T, J), mirrored (C, T), front (T, 3),
    up (3,), contact (T, 2), floor, lengths (J,), quality (dict of arrays), orientation,
    warnings, share (C, T, J) each sensor's share of the weight, mirrored_weights (C,) the
    factor of each sensor's mirrored views and backviews the measure behind it
    (robust.backviews.measure; None: the fixed factor), summary_ahead the
    quality.summarise_disagreement of the quality's disagreement_mm."""
    C, T, J = valid.shape
    warnings = []
    ori = None
    if params.robust_relabel and C and T:
        ori = _orient(Pw, valid, js, fps, view, found, cache, warnings)
    prep = cache.get("relabelled") if cache is not None else None
    if prep is None:
        mirrored = ori["mirrored"] if ori is not None else np.zeros((C, T), bool)
        terms_r = {k: terms[k] for k in ("R", "O", "D", "F")}
        if mirrored.any():
            # every array in one call: their gathers run side by side
            keys = list(terms_r)
            Pw, valid, states, *tr = relabel(Pw, mirrored, js.mirror, valid, states,
                                             *(np.asarray(terms[k]) for k in keys))
            terms_r = dict(zip(keys, tr))
        if pre_mirrored is not None:
            # swapped in camera space and again here: back to as recorded, i.e. not mirrored
            mirrored = mirrored ^ pre_mirrored
        prep = (Pw, valid, states, terms_r, mirrored)
        if cache is not None:
            cache["relabelled"] = prep
    Pw, valid, states, terms, mirrored = prep
    def measure():
        return _backview_weights(Pw, valid, terms, mirrored, js, fps, params, force,
                                 exclude, cache)
    base = None
    if params.robust_mirrored_auto and (cache is None or "average" not in cache):
        # the average will be computed: its weights' product of the terms (which the
        # mirrored factors do not enter) on a thread beside the back-view measure, which
        # keeps the pool
        base, (mw, backviews) = run_aside(lambda: _base_weights(terms, params), measure)
    else:
        mw, backviews = measure()
    # the weighted average depends on the weight parameters, the mirrored factors and the
    # overrides only
    key = None
    if cache is not None:
        key = _cache_key([getattr(params, k) for k in WEIGHT_PARAMS] + mw.tolist(), force,
                         exclude)
    avg = cache.get("average") if cache is not None else None
    if avg is None or avg[0] != key:
        avg = (key, _average(Pw, valid, terms, mirrored, registration_mm, force, exclude,
                             params, mw, base=base))
        if cache is not None:
            cache["average"] = avg
    pos, source, dis, share, tracked_any, wsum = avg[1]

    def disagreement():
        # read from the average alone: its figures (and the summary's) beside the gaps
        # (mostly Python loops) instead of after the cleanup
        dmm = Q_.disagreement_in_mm(dis)
        return dmm, Q_.summarise_disagreement(dmm, js)
    (pos, filled, measured, never), (dis_mm, summary_ahead) = run_beside(
        lambda: _gaps(pos, tracked_any, js, fps, params, force), disagreement)
    if never is not None and never.any():
        warnings.append("no sensor ever saw " + ", ".join(js.names[j] for j in
                        np.flatnonzero(never)) + ": placed at a token offset from the "
                        "parent joint (marked filled)")
    source = np.where(filled, SOURCE_FILLED, source)
    up = ori["up"] if ori is not None else np.array([0.0, 1.0, 0.0])
    # how surely the sensors saw each fused joint-frame: the total weight behind it, 1 for
    # a tracked frontal view, 0 where the value was filled
    conf = np.where(filled, 0.0, np.minimum(wsum, 1.0))
    # the quality figures of the joints the foot lock leaves alone are computed beside it
    ahead = (lambda p, moved: Q_.quality_ahead(
        p, js, fps, [j for j in range(J) if j not in moved], sensor_positions=Pw))
    pos, contact, floor, lengths, ahead = _cleanup(pos, measured, js, fps, params, up,
                                                   warnings, conf, beside=ahead)
    q = Q_.quality(pos, js, fps, disagreement_mm=dis_mm, contact=contact, up=up,
                   sensor_positions=Pw, registration_mm=registration_mm, filled=filled,
                   ahead=ahead)
    return dict(positions=pos, source=source, filled=filled, mirrored=mirrored,
                front=(ori["front"] if ori is not None else np.full((T, 3), np.nan)),
                up=up, contact=contact, floor=floor, lengths=lengths, quality=q,
                orientation=ori, warnings=warnings, share=share,
                mirrored_weights=mw, backviews=backviews, summary_ahead=summary_ahead)
