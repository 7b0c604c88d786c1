"""Re-fuse from the cached evidence: the caches never change the answer.

A re-fuse reuses, from the evidence's cache, every stage the changed parameters cannot
affect (core._early_cached: scores, registration, geometry and terms per set of early
parameters; robust.pipeline: orientation, relabelling and the weighted average).
Each test compares a re-fuse through warm caches with a fresh computation on a copy of the
evidence without any cache, so a cache keyed on too few parameters fails here."""
import copy
import pathlib
import re

import numpy as np
import pytest

from fusion.engine import fuse, refuse
from fusion.engine import core
from fusion.engine.pairwise import fit_pair, masked_median
from fusion.engine.robust.pipeline import LATE_PARAMS, WEIGHT_PARAMS
from fusion.params import SPEC, FusionParams, Override
from fusion.readers import load_take

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def fused(tmp_path_factory):
    from fusion.sim import simulate
    d = tmp_path_factory.mktemp("walk4")
    simulate(str(d), "walk360", sensors=4, frames=150, seed=4, depth=False, color=False)
    return fuse(load_take(str(d)))


def _fresh(res, params):
    """The same parameters computed on a copy of the evidence with no cache at all."""
    ev = copy.copy(res.evidence)
    if hasattr(ev, "_robust_cache"):
        del ev._robust_cache
    return core.compute(ev, params)


def _same(a, b):
    assert np.array_equal(a.positions, b.positions, equal_nan=True)
    assert np.array_equal(a.source, b.source)
    assert np.array_equal(a.world_from_camera, b.world_from_camera, equal_nan=True)
    assert a.residuals_mm == b.residuals_mm
    for k in a.terms:
        assert np.array_equal(a.terms[k], b.terms[k], equal_nan=True), k
    assert np.array_equal(a.contact, b.contact)
    assert a.quality.keys() == b.quality.keys()
    for k in a.quality:
        assert np.array_equal(np.asarray(a.quality[k]), np.asarray(b.quality[k]),
                              equal_nan=True), k
    assert a.warnings == b.warnings


# a chain of re-fuses, each from the previous result and changing one more parameter (so a
# cache keyed without that one parameter gives the previous answer): the cleanup, the
# weights, the overrides, sigma/rho (registration again), and back to the defaults
CHANGES = [
    dict(filter_legs_hz=3.0), dict(bone_lengths=False), dict(foot_lock=False),
    dict(robust_reject_m=0.05), dict(robust_inferred_weight=0.6), dict(robust_scale_m=0.02),
    dict(robust_mirrored_weight=0.1), dict(robust_crossfade_frames=0),
    dict(foot_lock=True), dict(foot_height_m=0.3, foot_speed_mps=1.0),
    dict(foot_glide_mps=0.5), dict(foot_blend_frames=8), dict(foot_lock_radius_m=0.1),
    dict(gap_interp_frames=2),
    dict(gap_guesses=False),
    dict(overrides=(Override(10, 60, "cam2", "exclude", "left_arm"),)),
    dict(sigma=1.05), dict(rho=1.3), dict(filter="one_euro"), dict(min_motion_m=0.02),
    dict(robust_relabel=False), dict(registration_bias=False),
]


def _chain():
    kw, out = {}, []
    for c in CHANGES:
        kw = dict(kw, **c)
        out.append(dict(kw))
    return out + [{}]


def test_cached_refuse_equals_a_fresh_fuse(fused):
    res = fused
    prev = fused
    for step, kw in enumerate(_chain()):
        p = FusionParams(**kw)
        r = refuse(res, p)
        _same(r, _fresh(res, p))
        # every step changes the fused motion: the comparison is not trivially true
        assert not np.array_equal(r.positions, prev.positions, equal_nan=True), (CHANGES + [{}])[step]
        prev, res = r, r


def test_the_cleanup_change_reuses_the_early_stages(fused, monkeypatch):
    refuse(fused, FusionParams(filter_legs_hz=4.0))          # warm
    calls = []
    real = core._early
    monkeypatch.setattr(core, "_early", lambda ev, p: calls.append(p) or real(ev, p))
    r = refuse(fused, FusionParams(filter_legs_hz=5.0, foot_lock=False))
    assert calls == []                                         # scores ... terms reused
    refuse(fused, FusionParams(sigma=1.4))
    assert len(calls) == 1                                     # sigma: the early stages again
    _same(r, _fresh(fused, FusionParams(filter_legs_hz=5.0, foot_lock=False)))


def test_a_cache_entry_drops_the_world_positions_once_its_stages_hold_them(fused):
    """The world positions (and their resampled copy) are read only by the orientation
    and the relabelling: once those are cached, the entry keeps neither (a third of its
    memory on long takes), and every later re-fuse from it, a cleanup or a weight change,
    still equals a fresh computation."""
    p = FusionParams(sigma=1.25)
    refuse(fused, p)
    entry = fused.evidence._robust_cache["early"][core._early_key(p)]
    assert entry.geo.positions is None and "resampled" not in entry.stage
    assert {"orientation", "relabelled", "average"} <= set(entry.stage)
    for kw in (dict(filter_legs_hz=5.0), dict(robust_mirrored_weight=0.3, foot_lock=False)):
        q = FusionParams(sigma=1.25, **kw)
        _same(refuse(fused, q), _fresh(fused, q))


def test_a_registration_reused_from_the_cache_rebuilds_its_debiased_skeletons(fused,
                                                                            monkeypatch):
    """The registration's cache keeps no take-long skeletons: on a hit (an early parameter
    the registration does not read) the debiased ones are rebuilt from the biases, and the
    re-fuse equals a fresh computation."""
    p = FusionParams(robust_relabel=False, filter_legs_hz=4.5)
    for hit in fused.evidence._robust_cache["registration"].values():
        assert hit.positions is None
    calls = []
    real = core.register_poses
    monkeypatch.setattr(core, "register_poses",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    r = refuse(fused, p)
    assert calls == []                                  # the registration was reused
    monkeypatch.setattr(core, "register_poses", real)
    _same(r, _fresh(fused, p))
    entry = fused.evidence._robust_cache["early"][core._early_key(p)]
    assert entry.reg.positions is None and entry.reg.bias_m is not None


def test_the_cache_holds_a_bounded_number_of_parameter_sets(fused):
    for s in (1.1, 1.3, 1.5, 1.7):
        refuse(fused, FusionParams(sigma=s))
    assert len(fused.evidence._robust_cache["early"]) == core.EARLY_ENTRIES


def test_late_parameters_are_read_by_the_late_stages_only():
    """Every name in LATE_PARAMS is a parameter, and no module of the early stages (nor the
    robust method's orientation and resampling) reads it: a change of it then cannot
    affect what core._early_cached keeps."""
    names = {p.name for p in SPEC}
    assert set(LATE_PARAMS) <= names and set(WEIGHT_PARAMS) <= set(LATE_PARAMS)
    eng = ROOT / "fusion" / "engine"
    early = [f for f in eng.glob("*.py")] + [eng / "robust" / "orientation.py",
                                             eng / "robust" / "resample.py"]
    for f in early:
        src = f.read_text()
        for n in LATE_PARAMS:
            assert not re.search(rf"params\.{n}\b|[\"']{n}[\"']", src), (f.name, n)


def test_masked_median_is_nanmedian():
    rng = np.random.default_rng(1)
    d = rng.random((2, 400, 25))
    M = rng.random(d.shape) > 0.5
    M[0, :7] = False
    M[1, 3] = True
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        ref = np.nanmedian(np.where(M, d, np.nan), axis=-1)
    assert np.array_equal(masked_median(d, M), ref, equal_nan=True)


def _rig_pair(T, seed=0):
    """Two sensors of a static rig seeing a moving 20-joint body with Kinect-like noise
    and a few glitches: (Pa, Pb, true a_from_b)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 30.0
    body = rng.normal(0, 0.25, (1, 20, 3)) * [1, 2.5, 0.5]
    path = np.stack([np.sin(0.3 * t), 0.1 * np.sin(2 * t), 2.5 + 0.8 * np.cos(0.2 * t)], -1)
    world = body + path[:, None]
    ang = np.radians(70)
    R = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    tr = np.array([2.0, 0.1, 1.0])
    Pa = world + rng.normal(0, 0.015, world.shape)
    Pb = (world - tr) @ R + rng.normal(0, 0.015, world.shape)      # R^T (x - t)
    glitch = rng.random((T, 20)) < 0.02
    Pb[glitch] += rng.normal(0, 0.3, (int(glitch.sum()), 3))
    return Pa, Pb, R, tr


def test_the_fit_from_a_spread_subset_is_the_full_fit():
    """The refinement on MAX_FIT_FRAMES spread frames against every frame: the same pose
    to about a millimetre and a few hundredths of a degree, and every figure measured on
    every frame."""
    Pa, Pb, R, tr = _rig_pair(3000)
    full = fit_pair(Pa, Pb, allow_swap=False, max_fit_frames=10 ** 9)
    part = fit_pair(Pa, Pb, allow_swap=False)                  # MAX_FIT_FRAMES (1,000)
    # the subset's scatter is statistical (measured 0.006-0.017 degrees, 0.3-0.7 mm over
    # seeds and 3,000-18,000 frames), of the order of the full fit's own error
    for f in (full, part):
        assert np.linalg.norm(f.t - tr) < 0.002
    dR = part.R @ full.R.T
    ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    assert ang < 0.03 and np.linalg.norm(part.t - full.t) < 0.0015
    assert abs(part.bias_a - full.bias_a) < 0.001 and abs(part.bias_b - full.bias_b) < 0.001
    assert part.frames == full.frames == 3000
    assert abs(part.inlier_frames - full.inlier_frames) <= 3
    assert abs(part.support - full.support) < 0.01 * full.support
    # short takes: the subset is the whole take, so the very same fit
    a = fit_pair(Pa[:400], Pb[:400], allow_swap=False)
    b = fit_pair(Pa[:400], Pb[:400], allow_swap=False, max_fit_frames=10 ** 9)
    assert np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t) and a.support == b.support


def test_a_long_pair_is_measured_on_a_spread_sample_with_counts_in_take_frames():
    """Beyond pairwise.MAX_FRAMES overlapping frames a pair's fit measures a spread sample:
    the same pose as measuring every frame to about a millimetre, ``frames`` the exact
    count and the agreeing frames and support scaled back to the take (so a gate on them
    means the same); at most MAX_FRAMES, every frame is used (the very same fit)."""
    from fusion.engine import pairwise as PW
    Pa, Pb, R, tr = _rig_pair(9000, seed=3)
    full = fit_pair(Pa, Pb, allow_swap=False, max_frames=None)
    part = fit_pair(Pa, Pb, allow_swap=False, max_frames=2000)
    assert part.sampled and not full.sampled
    for f in (full, part):
        assert np.linalg.norm(f.t - tr) < 0.002
    dR = part.R @ full.R.T
    ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    assert ang < 0.05 and np.linalg.norm(part.t - full.t) < 0.002
    assert part.frames == full.frames == 9000
    assert abs(part.inlier_frames - full.inlier_frames) < 0.01 * full.inlier_frames
    assert abs(part.support - full.support) < 0.02 * full.support
    assert abs(part.residual_mm - full.residual_mm) < 0.5
    assert abs(part.all_frames_mm - full.all_frames_mm) < 0.5
    assert part.inliers.sum() <= 2000 < full.inliers.sum()     # per frame: the sample's
    e_full = PW.evaluate_pair(full, Pa, Pb, max_frames=None)
    e_part = PW.evaluate_pair(full, Pa, Pb, max_frames=2000)
    assert e_part["frames"] == e_full["frames"] == 9000
    assert abs(e_part["inlier_frames"] - e_full["inlier_frames"]) < 0.01 * 9000
    assert abs(e_part["all_frames_mm"] - e_full["all_frames_mm"]) < 0.5
    # no more overlapping frames than the sample: every frame, the very same numbers
    a = fit_pair(Pa[:2000], Pb[:2000], allow_swap=False, max_frames=2000)
    b = fit_pair(Pa[:2000], Pb[:2000], allow_swap=False, max_frames=None)
    assert not a.sampled
    assert np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)
    assert (a.support, a.inlier_frames, a.residual_mm, a.all_frames_mm) == (
        b.support, b.inlier_frames, b.residual_mm, b.all_frames_mm)
    assert np.array_equal(a.swapped, b.swapped)


def test_a_sampled_registration_refuses_as_a_fresh_fuse(fused, monkeypatch):
    """With the sample smaller than the take (150 frames, a sample of 60; parameter sets
    the module fixture has not cached with the default sample), a sigma/rho
    re-fuse through the caches still equals a fresh fuse, and the registration figures are
    in take frames (no agreeing-frame count above the shared frames)."""
    from fusion.engine import pairwise as PW
    monkeypatch.setattr(PW, "MAX_FRAMES", 60)
    for kw in (dict(sigma=1.15), dict(sigma=1.3, rho=2.2), dict(sigma=1.3, rho=2.2,
                                                                filter_legs_hz=4.0)):
        p = FusionParams(**kw)
        r = refuse(fused, p)
        _same(r, _fresh(fused, p))
        assert r.registration_info is not None
        assert all(n <= 150 for n in r.registration_info["inlier_frames"])
        assert max(r.registration_info["inlier_frames"]) > 60      # scaled to the take
