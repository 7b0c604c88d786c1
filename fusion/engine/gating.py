"""The gating stages: which sensors are candidates in each frame (spec 1), and the mirror
check against the actor's front.

``face_gating`` needs no geometry (faces found, isolated ones dropped, gaps filled);
``follow_front`` needs the registered geometry (the actor's front, continuity, fallback);
``check_mirrors`` drops (or swaps back) skeletons whose left and right are swapped against
the front. Each takes plain arrays and hands back a small dataclass.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import faces, front as fr
from .geometry import Geometry


@dataclass
class Gating:
    """Candidates per sensor and frame, and why."""
    gated: bool              # faces were used at all (else every available sensor is faced)
    found: np.ndarray        # (C, T) bool: a face passed the sequence checks
    faced: np.ndarray        # (C, T) bool: the sensor is a candidate
    reasons: np.ndarray      # (C, T) int8, faces.REASONS codes
    front: np.ndarray        # (T, 3) the actor's front, NaN: unknown
    fresh: np.ndarray        # (T,) bool: the front was measured in that frame
    warnings: list = field(default_factory=list)


def face_gating(faces_found, has_color, available, faces_searched, params,
                sensor_names) -> Gating:
    """Faces accepted, isolated ones dropped and gaps filled: the candidates before any
    geometry. faces_found (C, T, K, 4) the stored candidate rectangles; available (C, T)."""
    C, T = available.shape
    reasons = np.zeros((C, T), np.int8)
    gated = params.method == "paper" or (faces_searched and has_color.any())
    nan_front = np.full((T, 3), np.nan)
    if not gated:
        return Gating(False, np.zeros((C, T), bool), available.copy(), reasons, nan_front,
                      np.zeros(T, bool))
    warnings = []
    found = faces.accept_candidates(faces_found, params.face_max_dist,
                                    params.face_size_factor, params.face_pos_tol)
    found &= has_color[:, None] & available
    found = faces.drop_isolated(found, params.face_gap_frames + 1, params.face_min_support)
    gaps = faces.fill_gaps(found, params.face_gap_frames) & available
    faced = found | gaps
    reasons[found] = faces.FACE
    reasons[gaps] = faces.GAP_FILLED
    nocol = ~has_color
    faced[nocol] = available[nocol]
    reasons[nocol] = np.where(available[nocol], faces.NO_COLOR, faces.NONE)
    if nocol.any():
        warnings.append(f"no colour stream for "
                        f"{', '.join(sensor_names[c] for c in np.flatnonzero(nocol))}"
                        ": face gating skipped there, the sensor is a candidate in every "
                        "frame it has a skeleton (reason no_color)")
    return Gating(True, found, faced, reasons, nan_front, np.zeros(T, bool), warnings)


def registration_frames(g: Gating, has_color, available, params) -> np.ndarray:
    """(C, T) bool: the frames the first registration pass uses, those near a face (with
    the sensors 90 degrees apart two rarely see the face at once; just before or after one
    they overlap)."""
    first = np.where(has_color[:, None],
                     faces.near_faced(g.faced, params.registration_near_face_frames), g.faced)
    return first & available


def follow_front(g: Gating, geo: Geometry, params) -> Gating:
    """The actor's front through the take, then continuity and fallback (they need the
    front and the sensor positions). Returns a new Gating; g.reasons is updated in place."""
    # tracking needs a face to fix the sign; without one (no colour stream, or no face
    # found anywhere) the front is the mean over the candidates' own skeletons
    if params.front_tracking and (g.found & geo.available).any():
        front, fresh = fr.track_front(geo.torso, geo.available, g.found & geo.available,
                                      geo.view, params.front_max_turn_deg)
    else:
        front, fresh = fr.voted_front(g.faced, geo.available, geo.sensor_front)
    prefer = None
    if params.mirror_check:
        # the fallback passes over sensors whose skeleton looks mirrored against the front
        prefer = ~fr.mirrored_candidates(geo.available, geo.torso, front, keep_all=False)
    faced, front = fr.continuity_and_fallback(
        g.faced & geo.available, g.reasons, front, fresh, geo.view, geo.available,
        params.continuity_min_dot, params.fallback_margin, params.continuity_max_frames,
        prefer=prefer)
    faced &= geo.available
    return Gating(g.gated, g.found, faced, g.reasons, front, fresh, list(g.warnings))


def face_coverage_warnings(g: Gating, geo: Geometry, has_color, params) -> list:
    """A warning when faces were found in under half the frames with a skeleton."""
    if not (params.method == "paper" and has_color.any()):
        return []
    anyface = (g.reasons == faces.FACE).any(axis=0)
    have = geo.available.any(axis=0)
    frac = anyface.sum() / max(have.sum(), 1)
    if frac < 0.5:
        return [f"a face was found in only {100 * frac:.0f} % of the frames: the "
                "gating leans on gap filling, continuity and fallback"]
    return []


# ----------------------------------------------------------------------------------------
# the mirroring stage


@dataclass
class Mirroring:
    faced: np.ndarray        # (C, T) bool: the candidates without the mirrored skeletons
    unmirrored: np.ndarray   # (C, T) bool: used with left and right swapped back
    warnings: list = field(default_factory=list)


def check_mirrors(g: Gating, geo: Geometry, has_color, params) -> Mirroring:
    """Candidates whose skeleton is left/right swapped against the actor's front are
    dropped; where every candidate of a frame is, and the front was measured there, they are
    marked to be used swapped back (``params.unmirror_last_resort``)."""
    faced = g.faced
    unmirrored = np.zeros(faced.shape, bool)
    warnings = []
    if not (g.gated and params.method == "paper" and params.mirror_check
            and has_color.any()):
        # only where faces were searched: without colour the front is no better than the
        # skeletons it would judge, and every sensor stays a candidate (spec 1)
        return Mirroring(faced, unmirrored, warnings)
    flip = fr.mirrored_candidates(faced, geo.torso, g.front) & has_color[:, None]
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
        every = fr.mirrored_candidates(faced, geo.torso, g.front, keep_all=False)
        unmirrored = every & g.fresh[None, :] & has_color[:, None]
    return Mirroring(faced, unmirrored, warnings)


def swap_back(m: Mirroring, geo: Geometry, terms: dict, js) -> list:
    """Swap left and right of the marked sensor-frames in place: world positions, validity
    and every term move with their labels, joint by joint. Returns its warnings."""
    if not m.unmirrored.any():
        return []
    mi = np.asarray(js.mirror)
    cs, ts = np.nonzero(m.unmirrored)
    geo.positions[cs, ts] = geo.positions[cs, ts][:, mi]
    geo.valid[cs, ts] = geo.valid[cs, ts][:, mi]
    for k in terms:
        terms[k][cs, ts] = terms[k][cs, ts][:, mi]
    return [f"{int(m.unmirrored.sum())} sensor-frames used with left and right swapped "
            "back: every candidate of the frame was mirrored against the actor's front"]
