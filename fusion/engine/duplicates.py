"""Two sensors carrying the same stream: a copying mistake real data has.

A copied stream is not a second view: its skeleton rows are the other sensor's, value for
value (in that sensor's camera space), possibly shifted by some frames. Two real sensors
never report the same coordinates to the millimetre on a moving actor, so rows are compared
exactly: each row's tracked joints, rounded to 1 mm, are a key; a pair of sensors sharing
the keys of most rows of the shorter stream, at one frame shift, carries one stream. The
later sensor is the duplicate and is refused (not used as independent evidence).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_ROWS = 10             # fewer shared rows than this prove nothing
MIN_FRACTION = 0.5        # of the shorter stream's rows with a skeleton


@dataclass
class Duplicate:
    original: int          # camera index kept
    duplicate: int         # camera index refused
    rows: int              # rows shared at that shift
    fraction: float        # ... of the shorter stream's rows
    shift_frames: int      # duplicate's row k is the original's row k - shift

    def message(self, names) -> str:
        o, d = names[self.original], names[self.duplicate]
        when = ("at the same frames" if self.shift_frames == 0 else
                f"{abs(self.shift_frames)} frame{'s' if abs(self.shift_frames) != 1 else ''} "
                f"{'later' if self.shift_frames > 0 else 'earlier'}")
        return (f"{d}: refused, it carries the same stream as {o} "
                f"({100 * self.fraction:.0f} % of its skeleton rows identical to the "
                f"millimetre, {when}): a copy, not a second view, so it is not used as "
                "independent evidence. Check the recording's files")


def _keys(P: np.ndarray):
    """Per row a hashable key of its finite joints in mm (None: under 3 joints)."""
    out = []
    fin = np.isfinite(P).all(-1)
    Q = np.where(fin[..., None], np.round(np.nan_to_num(P) * 1000.0), 0).astype(np.int64)
    for k in range(P.shape[0]):
        if fin[k].sum() < 3:
            out.append(None)
        else:
            out.append(fin[k].tobytes() + Q[k].tobytes())
    return out


def find_duplicates(streams: list) -> list:
    """``streams``: per camera the actor's (F, J, 3) camera-space positions. Returns a
    list of :class:`Duplicate` (each duplicate camera once, against the first original)."""
    keys = [_keys(np.asarray(P, np.float64)) for P in streams]
    index = []
    for ks in keys:
        d = {}
        for r, k in enumerate(ks):
            if k is not None:
                d.setdefault(k, []).append(r)
        index.append(d)
    out = []
    taken = set()
    C = len(streams)
    for b in range(C):
        for a in range(b):
            if a in taken or b in taken:
                continue
            nb = sum(k is not None for k in keys[b])
            na = len(keys[a]) - keys[a].count(None)
            if min(na, nb) < MIN_ROWS:
                continue
            shifts = {}
            for r, k in enumerate(keys[b]):
                for ra in index[a].get(k, ()) if k is not None else ():
                    shifts[r - ra] = shifts.get(r - ra, 0) + 1
            if not shifts:
                continue
            s, n = max(shifts.items(), key=lambda kv: kv[1])
            frac = n / min(na, nb)
            if n >= MIN_ROWS and frac >= MIN_FRACTION:
                out.append(Duplicate(a, b, int(n), float(frac), int(s)))
                taken.add(b)
    return out
