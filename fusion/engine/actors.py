"""The same actor in every sensor.

A sensor may track several bodies (a second person walking through, a reflection), and its
tracker may lose the actor and find them again under a new body id. Two steps:

1. **tracks** per sensor: each body id's rows are a segment; a segment that starts within
   ``STITCH_GAP_S`` after another ended, with its root within ``STITCH_DIST_M`` of where the
   other's was, continues it (an id change mid-take is followed);
2. **association** across sensors: for every pair of sensors and every pair of their tracks,
   a robust rigid fit on the frames both tracks have (on the take's timeline, both label
   hypotheses) counts the frames where the two agree; the rig pose of a sensor pair is the
   best-supported track pair's (any person seen by both gives the same pose), and the actor
   is the choice of one track per sensor that agrees best across all pairs, ties going to
   the most tracked. So a sensor whose most-tracked body is the other person still follows
   the actor the other sensors see.
"""
from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..take import TRACKED

STITCH_GAP_S = 1.0
STITCH_DIST_M = 0.5
AGREE_M = 0.15            # a frame agrees when its median joint is this close
MIN_TRACK_ROWS = 5
MAX_COMBINATIONS = 4096


@dataclass
class Track:
    rows: np.ndarray       # (n,) rows of the sensor's stream, increasing
    bodies: np.ndarray     # (n,) body index in each row
    ids: list = field(default_factory=list)   # tracker ids it went through

    @property
    def size(self) -> int:
        return int(self.rows.size)


def tracks(stream) -> list:
    """Tracks of one sensor's stream (see the module doc), longest first."""
    F, B = stream.present.shape
    if B == 0 or F == 0:
        return []
    root = 0
    tracked = (stream.states == TRACKED).any(axis=2) & stream.present
    ts = stream.timestamps_us.astype(np.float64) / 1e6
    segs = []
    for b in range(B):
        rows = np.flatnonzero(stream.present[:, b] & np.isfinite(
            stream.positions[:, b, root]).all(-1))
        if rows.size == 0:
            continue
        segs.append(dict(rows=rows, body=b, n=int(tracked[rows, b].sum())))
    segs.sort(key=lambda s: s["rows"][0])
    nxt, prv = {}, {}
    links = []
    for i, s in enumerate(segs):
        end = s["rows"][-1]
        for k, t in enumerate(segs):
            if k == i or t["rows"][0] <= end:
                continue
            gap = ts[t["rows"][0]] - ts[end]
            d = np.linalg.norm(stream.positions[t["rows"][0], t["body"], root]
                               - stream.positions[end, s["body"], root])
            if gap <= STITCH_GAP_S and d <= STITCH_DIST_M:
                links.append((gap, d, i, k))
    for _, _, i, k in sorted(links):
        if i not in nxt and k not in prv:
            nxt[i], prv[k] = k, i
    out = []
    for i in range(len(segs)):
        if i in prv:
            continue
        rows, bodies, ids = [], [], []
        k = i
        while k is not None:
            s = segs[k]
            rows.append(s["rows"])
            bodies.append(np.full(s["rows"].size, s["body"]))
            ids.append(int(stream.body_ids[s["body"]]))
            k = nxt.get(k)
        out.append(Track(np.concatenate(rows), np.concatenate(bodies), ids))
    out.sort(key=lambda t: -t.size)
    return out


def track_positions(stream, tr: Track) -> np.ndarray:
    """(F, J, 3) the track's joints in the sensor's rows, NaN elsewhere."""
    P = np.full((len(stream),) + stream.positions.shape[2:], np.nan)
    P[tr.rows] = stream.positions[tr.rows, tr.bodies]
    return P


@dataclass
class Association:
    choice: dict                     # camera index -> Track chosen as the actor
    changed: list                    # cameras whose actor is not their most tracked body
    followed: list                   # cameras whose actor went through several body ids
    agreement: dict = field(default_factory=dict)   # (a, b) -> agreeing frames


def _agree(Pa, ta, Pb, tb, js, period):
    """Frames where b's track (on a's times) agrees with a's under the best rigid fit of
    the two (both label hypotheses), and the fit's loss."""
    from .clocks import _b_on_a, rigid_loss
    Q = _b_on_a(Pb, tb, ta, 0.0, 0.0, 0.0, 1.6 * period)
    best = (0, None)
    for mi in (None, np.asarray(js.mirror)):
        loss, pose = rigid_loss(Pa, Q, mi)
        if pose is None:
            continue
        R, t = pose
        QQ = Q if mi is None else Q[:, mi]
        d = np.linalg.norm(QQ @ R.T + t - Pa, axis=-1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # frames without a joint
            med = np.nanmedian(d, axis=1)
        n = int((med < AGREE_M).sum())
        if n > best[0]:
            best = (n, pose)
    return best[0]


def associate(take, times_us=None) -> Association:
    """Choose the actor's track in every sensor (see the module doc). ``times_us``: per
    camera its rows' take-clock times (default: the cameras' clocks)."""
    cams = take.cameras
    C = len(cams)
    period = 1e6 / take.fps
    trs = [[t for t in tracks(c.skeleton) if t.size >= MIN_TRACK_ROWS] or tracks(c.skeleton)
           for c in cams]
    if times_us is None:
        times_us = [c.take_times_us() for c in cams]
    choice = {c: trs[c][0] for c in range(C) if trs[c]}
    res = Association(choice, [], [c for c in choice if len(choice[c].ids) > 1])
    multi = [c for c in range(C) if len(trs[c]) > 1]
    if not multi or C < 2:
        return res
    P = {(c, i): track_positions(cams[c].skeleton, t) for c in range(C)
         for i, t in enumerate(trs[c])}
    agree = {}
    for a in range(C):
        for b in range(a + 1, C):
            for i in range(len(trs[a])):
                for j in range(len(trs[b])):
                    agree[(a, i, b, j)] = _agree(P[(a, i)], times_us[a], P[(b, j)],
                                                 times_us[b], take.joint_set, period)
    ranges = [range(len(trs[c])) if trs[c] else range(1) for c in range(C)]
    total = int(np.prod([len(r) for r in ranges]))

    def score(comb):
        s = 0.0
        for a in range(C):
            for b in range(a + 1, C):
                s += agree.get((a, comb[a], b, comb[b]), 0)
        # ties: the most tracked
        return s + 1e-3 * sum(trs[c][comb[c]].size for c in range(C) if trs[c])

    if total <= MAX_COMBINATIONS:
        best = max(itertools.product(*ranges), key=score)
    else:                                        # coordinate ascent from the longest
        best = [0] * C
        for _ in range(3):
            for c in multi:
                best[c] = max(ranges[c], key=lambda i: score(best[:c] + [i] + best[c + 1:]))
    for c in range(C):
        if trs[c]:
            choice[c] = trs[c][best[c]]
    res.changed = [c for c in range(C) if trs[c] and best[c] != 0]
    res.followed = [c for c in choice if len(choice[c].ids) > 1]
    res.agreement = {(a, b): agree.get((a, best[a], b, best[b]), 0)
                     for a in range(C) for b in range(a + 1, C)}
    return res


def apply(take, assoc: Association) -> None:
    """Make each sensor's chosen track its actor (``SkeletonStream.actor_rows``)."""
    for c, tr in assoc.choice.items():
        s = take.cameras[c].skeleton
        if len(tr.ids) <= 1 and np.all(tr.bodies == tr.bodies[0]):
            s.actor = int(tr.bodies[0])
            s.actor_rows = None
            continue
        rows = np.full(len(s), -1, np.int64)
        rows[tr.rows] = tr.bodies
        s.actor_rows = rows
        s.actor = int(np.bincount(tr.bodies).argmax())
    take.reset_timeline()
