"""Before the evidence pass: which streams are independent, who the actor is, and when.

``synchronise(take, params)`` runs on the skeletons only (no image is decoded):

1. duplicate streams (``duplicates``): a sensor carrying another's stream is refused;
2. the actor's track in every sensor (``actors``): id changes followed, and the body that
   agrees with the other sensors chosen where a sensor tracks several;
3. the sensors' clocks (``clocks``): offsets (and drift) from the skeletons, or as the
   take / the user gives them; the take's timeline is rebuilt on them (``Take.aligned``
   then interpolates every camera's skeleton onto the output times).

It changes the take in place (actor, clocks) and returns a JSON-ready dict that the result
and the report carry (``FusionResult.sync``).
"""
from __future__ import annotations

import numpy as np

from ..errors import TakeError
from . import actors as A_
from . import clocks as K_
from . import duplicates as D_

CLOCK_MODES = ("auto", "off")


def _locked(take, params) -> dict:
    """{camera index: offset s}: take.json's time_offset_s, then the user's values."""
    names = [c.name for c in take.cameras]
    out = {i: c.time_offset_s for i, c in enumerate(take.cameras)
           if c.time_offset_s is not None}
    for item in getattr(params, "time_offsets", ()) or ():
        try:
            name, value = item
            value = float(value)
        except (TypeError, ValueError):
            raise TakeError(f"time offset {item!r}: expected (camera name, seconds)") from None
        if name not in names:
            raise TakeError(f"time offset for unknown camera {name!r} (cameras: "
                            f"{', '.join(names)})", take.source)
        if not np.isfinite(value):
            raise TakeError(f"time offset of {name} is not a finite number of seconds")
        out[names.index(name)] = value
    return out


def synchronise(take, params, used=None) -> dict:
    """See the module doc. ``used``: camera indices the fusion will use (default all).
    Returns dict(clocks=per camera name, duplicates=[...], refused={name: reason},
    actors={name: ...}, warnings=[...])."""
    mode = getattr(params, "clock_sync", "auto")
    if mode not in CLOCK_MODES:
        raise TakeError(f"clock_sync must be one of {CLOCK_MODES}, got {mode!r}")
    cams = take.cameras
    names = [c.name for c in cams]
    used = list(range(len(cams))) if used is None else list(used)
    warnings = []
    locked = _locked(take, params)

    # 1. duplicates among the used cameras
    dups = D_.find_duplicates([cams[c].skeleton.actor_positions() for c in used])
    refused = {}
    for d in dups:
        d.original, d.duplicate = used[d.original], used[d.duplicate]
        refused[names[d.duplicate]] = f"duplicate of {names[d.original]}"
        warnings.append(d.message(names))
    exclude = {d.duplicate for d in dups} | (set(range(len(cams))) - set(used))

    # 2. the actor's track in each sensor (id changes followed); where a sensor tracks
    # several bodies, the choice that agrees across sensors, first on the recorded clocks,
    # then again on the estimated ones (3.) if they moved
    tr0 = {c: A_.tracks(cams[c].skeleton) for c in used}
    multi = [c for c in used if len(tr0[c]) > 1]
    first = A_.Association({c: t[0] for c, t in tr0.items() if t}, [], [])
    chosen = first.choice
    assoc = None
    if multi:
        assoc = A_.associate(take)
        chosen = assoc.choice
    A_.apply(take, A_.Association(chosen, [], []))
    kw = dict(mode=mode, exclude=exclude,
              max_offset_s=getattr(params, "clock_max_offset_s", None))
    res = K_.estimate_clocks(take, locked, **kw)
    take.set_clocks(res.clocks)
    if multi and any(not k.identity for k in res.clocks):
        again = A_.associate(take)
        def same(x, y):
            return (y is not None and np.array_equal(x.rows, y.rows)
                    and np.array_equal(x.bodies, y.bodies))
        if not all(same(t, chosen.get(c)) for c, t in again.choice.items()):
            assoc, chosen = again, again.choice
            A_.apply(take, assoc)
            res = K_.estimate_clocks(take, locked, **kw)
            take.set_clocks(res.clocks)
    if assoc is not None:
        for c in assoc.changed:
            warnings.append(
                f"{names[c]}: tracks {len(tr0[c])} bodies; the actor is the one that agrees "
                f"with the other sensors (body id {assoc.choice[c].ids[0]}), not its "
                "most-tracked body")
    actors = {}
    for c, tr in chosen.items():
        actors[names[c]] = dict(body_ids=list(tr.ids), rows=int(tr.size),
                                bodies_tracked=len(tr0.get(c, [])))
        if len(tr.ids) > 1:
            warnings.append(f"{names[c]}: the actor's body id changed mid-take "
                            f"({' -> '.join(str(i) for i in tr.ids)}); followed as one actor")
    warnings += res.warnings
    clocks = res.report(names)
    for c in exclude:
        if names[c] in clocks:
            clocks[names[c]]["source"] = "unused"
    est = [f"{names[c]} {k.offset_s:+.3f} s" + (f" ({k.drift * 1e6:+.0f} ppm)" if k.drift
                                                else "")
           for c, k in enumerate(res.clocks) if k.source == "estimated"]
    if est:
        warnings.append("clocks: time offsets estimated from the skeletons: " + ", ".join(est)
                        + "; lock them with --time-offset NAME=SECONDS if they look wrong")
    return dict(clocks=clocks, duplicates=[dict(original=names[d.original],
                                                duplicate=names[d.duplicate],
                                                shift_frames=d.shift_frames,
                                                fraction=round(d.fraction, 3))
                                           for d in dups],
                refused=refused, actors=actors, warnings=warnings, mode=mode,
                time_offsets=[list(t) for t in getattr(params, "time_offsets", ()) or ()],
                max_offset_s=getattr(params, "clock_max_offset_s", None))
