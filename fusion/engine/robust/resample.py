"""Sub-frame resampling: each sensor's joints at the output frame's exact time.

The timeline pairs every output frame with each camera's *nearest* frame, up to half a
period away (cameras are not synchronised: each starts at its own moment and its frames
jitter). A joint moving at 1-2 m/s is then up to 15-30 mm from where it was at the output
time, a different amount for every sensor, which no averaging removes. Here every sensor's
joint is linearly interpolated at the output time between the two of its frames around it
(where both exist and are at most ``max_gap`` periods apart); elsewhere the nearest frame's
value stays.
"""
from __future__ import annotations

import numpy as np

from ...parallel import thread_map
from ...rigid import finite3


def resample(P, sample_us, out_us, fps: float, max_gap: float = 1.6):
    """P (C, T, J, 3) positions of the nearest camera frame per output slot (NaN: none);
    sample_us (C, T) that frame's timestamp (-1 or NaN: none); out_us (T,) output times.
    Returns new (C, T, J, 3) positions."""
    P = np.asarray(P, np.float64)
    # every camera's row is written once: interpolated where it can be, the nearest
    # frame's value elsewhere (no copy of the take first)
    out = np.empty(P.shape, np.float64)
    C, T, J = P.shape[:3]
    period = 1e6 / fps
    tq = np.asarray(out_us, np.float64)

    def one(c):
        s = np.asarray(sample_us[c], np.float64)
        ok = np.isfinite(s) & (s >= 0)
        ts = first = None
        if ok.sum() >= 2:
            # each camera frame once, in time order; all joints share the frame times, so
            # the interpolation runs on the whole skeleton at once, and a joint missing in
            # either neighbouring frame (NaN) keeps its nearest frame's value
            ts, first = np.unique(s[ok], return_index=True)
        if ts is None or ts.size < 2:
            out[c] = P[c]
            return
        frame = np.flatnonzero(ok)[first]                           # (N,) of ts
        k = np.searchsorted(ts, tq, side="right")                   # ts[k-1] <= tq < ts[k]
        kk = np.clip(k, 1, ts.size - 1)
        t0, t1 = ts[kk - 1], ts[kk]
        use = (k > 0) & (k < ts.size) & (t1 - t0 <= max_gap * period)
        w = ((tq - t0) / np.maximum(t1 - t0, 1.0))[:, None, None]
        # P[c, frame][kk - 1] (1 - w) + P[c, frame][kk] w, written into the camera's row
        # (take's mode clip: the frames are in range, and it then writes out unbuffered)
        v = out[c]
        np.take(P[c], frame[kk - 1], axis=0, out=v, mode="clip")
        v *= 1 - w
        nxt = np.take(P[c], frame[kk], axis=0)
        nxt *= w
        v += nxt                                                    # (T, J, 3)
        # the nearest frame's value where not interpolated: a masked copy in place (the
        # same values as v[keep] = P[c][keep], without the selected rows' copy)
        keep = finite3(v)
        keep &= finite3(P[c])
        keep &= use[:, None]
        np.logical_not(keep, out=keep)
        np.copyto(v, P[c], where=keep[..., None])
    # each camera into its own row: the cameras side by side
    thread_map(one, range(C))
    return out
