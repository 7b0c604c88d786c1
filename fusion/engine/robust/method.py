"""The robust method as a stage of the engine (core calls it where the paper method selects).

    robust(evidence, terms, geometry, gating, registration, force, exclude, params,
           pre_mirrored, cache) -> (Fused, RobustExtras)

``cache``: a dict that belongs to these exact inputs (core keeps one per set of the
parameters read before the robust stages, see core._early_cached); the stages that depend
on them alone (orientation, relabelling, the weighted average for the same weight
parameters) are kept there, so a Re-fuse that changes only the cleanup redoes only the
cleanup; the world positions they were computed from are then dropped.

It takes the registered world positions of every sensor (``Geometry``), the paper's terms,
the faces found (when searched) and the registration's residuals, and runs the stages of
``pipeline.run``. Overrides apply as in the other methods: an excluded sensor gives nothing
for those joints and frames, a forced one is the only one used.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..select import Fused
from . import backviews, pipeline
from .pipeline import LATE_PARAMS  # noqa: F401  (core keys its cache on the others)
from .resample import resample


@dataclass
class RobustExtras:
    """What the robust method adds to the FusionResult."""
    quality: dict
    quality_summary: dict
    contact: np.ndarray                  # (T, 2) detected foot contacts (left, right)
    mirrored: np.ndarray                 # (C, T) sensor-frames used with left/right swapped
    front: Optional[np.ndarray]          # (T, 3) the actor's front, None: unknown
    warnings: list = field(default_factory=list)

    def attach(self, res):
        res.quality = self.quality
        res.quality_summary = self.quality_summary
        res.contact = self.contact
        res.unmirrored = self.mirrored
        if self.front is not None:
            res.front = self.front


def sensor_residuals(residuals: dict, names) -> np.ndarray:
    """(C,) per sensor the median registration residual (mm) of the pairs it is in (NaN:
    none, e.g. given extrinsics or a single sensor)."""
    out = np.full(len(names), np.nan)
    for c, n in enumerate(names):
        v = [r for k, r in residuals.items()
             if n in str(k).split("->") and r is not None and np.isfinite(r)]
        if v:
            out[c] = float(np.median(v))
    return out


def _world(ev, geo, params):
    """The world positions the robust stages read: resampled at the output times where
    the evidence has the camera frames' times (robust_resample)."""
    sample = getattr(ev, "sample_us", None)
    if params.robust_resample and sample is not None:
        return resample(geo.positions, sample, ev.timestamps_us, ev.fps)
    return geo.positions


# where orient_ahead leaves the world positions it read, for robust to take
AHEAD = "ahead_positions"


def orient_ahead(ev, geo, gating, params, cache) -> None:
    """The orientation stage of robust(ev, ..., geo, gating, ..., params, cache=cache), run
    before it (core runs it beside the final terms, which it does not read): the same call
    on the same arrays, its result kept in ``cache`` where pipeline.run finds it, with the
    world positions it read for robust to use (then dropped from the cache). Nothing when
    the orientation stage is off or there is nothing to orient."""
    C, T = geo.valid.shape[:2]
    if not (params.robust_relabel and C and T) or cache is None or "orientation" in cache:
        return
    Pw = _world(ev, geo, params)
    pipeline._orient(Pw, geo.valid, ev.joint_set, ev.fps, geo.view, _found(gating, geo),
                     cache, [])                  # its warnings: pipeline.run's own call
    cache[AHEAD] = Pw


def _found(gating, geo):
    """The faces found where a sensor has a skeleton (None: no faces searched)."""
    return (gating.found & geo.available) if gating.gated else None


def robust(ev, terms, geo, gating, reg, force, exclude, params, pre_mirrored=None,
           cache=None):
    from ...cleanup.quality import summarise
    names = list(ev.sensor_names)
    js = ev.joint_set
    # cache: belongs to these inputs (core keeps one per set of early parameters). Once it
    # holds the world-frame stages (the orientation, the relabelled arrays), the world
    # positions are not read again: neither they nor their resampled copy are kept (a third
    # of a cache entry's memory on long takes)
    warm = cache is not None and "relabelled" in cache and (
        "orientation" in cache or not params.robust_relabel)
    ahead = cache.pop(AHEAD, None) if cache is not None else None
    Pw = None
    if not warm:
        Pw = ahead if ahead is not None else _world(ev, geo, params)
    found = _found(gating, geo)
    out = pipeline.run(Pw, geo.valid, ev.states, terms, js, ev.fps, params, view=geo.view,
                       force=force, exclude=exclude,
                       found=found, registration_mm=sensor_residuals(reg.residuals_mm, names),
                       pre_mirrored=pre_mirrored, cache=cache)
    if cache is not None and "relabelled" in cache:
        geo.positions = None
    warnings = list(out["warnings"])
    n = int(out["mirrored"].sum())
    if n:
        warnings.append(f"{n} sensor-frames used with left and right swapped back "
                        "(back-facing, mirrored skeletons)")
    front = out["front"]
    summary = summarise(out["quality"], js, names, out["contact"],
                        ahead=out.get("summary_ahead"))
    # the factor each sensor's back views were used with, and what it was measured from
    bv = backviews.summary(out["backviews"], out["mirrored_weights"], names,
                           params.robust_mirrored_weight, params.robust_inferred_weight)
    summary["mirrored_weights"] = bv
    if n:
        warnings += backviews.messages(bv)
    extras = RobustExtras(
        quality=out["quality"],
        quality_summary=summary,
        contact=out["contact"], mirrored=out["mirrored"],
        front=front if np.isfinite(front).all(axis=1).any() else None, warnings=warnings)
    return Fused(out["positions"], out["source"]), extras
