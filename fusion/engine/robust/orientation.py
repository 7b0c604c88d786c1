"""Orientation: per sensor and frame, is the skeleton mirrored in the world frame?

A Kinect fits the body as if the actor faced it, so a sensor behind the actor returns a
*mirrored* skeleton: the joint positions are roughly right, the left/right labels swapped.
Its labelled torso front (shoulders and hips, left minus right, crossed with up) then points
backwards. Swapping the labels back makes it a usable, if noisier, view.

Deciding which way the actor faces cannot use the labels (they are what is in question), so
the stage works from label-independent cues:

1. the torso *line* (the labelled front without its sign) from every registered sensor,
   combined with doubled angles so mirrored and unmirrored sensors agree, smoothed and
   tracked through the take (the actor does not turn 90 degrees in a frame); the tracked
   front is known up to one sign per continuous segment;
2. that sign from evidence summed over the segment: the feet point forward from the ankles,
   the knees bend forward, the actor mostly walks forward, and a face found by a sensor
   means the actor faces it;
3. each sensor-frame is mirrored where its labelled front opposes the actor's front; where
   that is ambiguous (the sensor sees the actor side-on), the labelling closer to the other
   sensors' consensus skeleton decides.

Plain arrays in and out; world positions in any frame whose up axis the body defines.
"""
from __future__ import annotations

import math
import threading

import numpy as np

from ...blas import rows_dot
from ...rigid import norm3, norm3_planes
from ..normals import torso_front
from ...parallel import run_beside, split_parts, thread_map


def _nanmean2(a, b) -> np.ndarray:
    """np.nanmean(np.stack([a, b]), axis=0), the same numbers (its NaN set to 0, the two
    added, divided by the count), without the stack and nanmean's copies (several times
    faster). NaN where both are, without a warning."""
    na, nb = np.isnan(a), np.isnan(b)
    tot = np.where(na, 0.0, a)
    tot += np.where(nb, 0.0, b)
    cnt = (~na).astype(np.intp)
    cnt += ~nb
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.true_divide(tot, cnt, out=tot, casting="unsafe")


def _horizontal(v, up) -> np.ndarray:
    """v - (v . up) up for v (..., 3): the numbers of ``v - rows_dot(v, up)[..., None] * up``
    (each product, then the difference), one coordinate at a time: the broadcast product
    runs three elements at a time, several times slower on take-long arrays."""
    d = rows_dot(v, up)
    out = np.empty(np.shape(v), np.result_type(v, d, up))
    for k in range(3):
        np.multiply(d, up[k], out=out[..., k])
    return np.subtract(v, out, out=out)


def estimate_up(Pw, valid, js) -> np.ndarray:
    """Unit up vector from the body: mean direction root -> neck over every valid
    sensor-frame (label-independent). Falls back to +y."""
    root, neck = js.named("root"), js.named("neck")
    ok = valid[..., root] & valid[..., neck]
    if not ok.any():
        return np.array([0.0, 1.0, 0.0])
    # neck - root on coordinate planes (the numbers of the (..., 3) difference, whose
    # slices ran three elements at a time)
    d = np.empty(Pw.shape[:-2] + (3,), np.result_type(Pw.dtype, np.float64))
    for x in range(3):
        np.subtract(Pw[..., neck, x], Pw[..., root, x], out=d[..., x])
    v = d[ok]
    n = norm3(v, keepdims=True)
    m = (v / np.maximum(n, 1e-9)).mean(axis=0)
    nm = np.linalg.norm(m)
    return m / nm if nm > 1e-6 else np.array([0.0, 1.0, 0.0])


def _basis(up):
    a = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = a - up * (a @ up)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    return e1, e2


def _box(x, k, axis=0):
    """Centred moving sum over k frames (k odd) along axis 0, NaN treated as 0."""
    if k <= 1:
        return np.nan_to_num(x)
    x = np.nan_to_num(x)
    pad = [(k // 2, k // 2)] + [(0, 0)] * (x.ndim - 1)
    cs = np.cumsum(np.pad(x, pad), axis=0)
    cs = np.concatenate([np.zeros((1,) + cs.shape[1:]), cs], axis=0)
    return cs[k:] - cs[:-k]


def _source_rows(mask, mirror, J: int, cols=None) -> np.ndarray:
    """(C * T * len(cols),) the row of a (C * T * J, ...) flattened array each relabelled
    (sensor, frame, joint) is read from: the joint's counterpart where mask (C, T), else
    itself; cols: only these joints (default all), whose counterparts must be among them."""
    mi = np.asarray(mirror)
    cols = np.arange(J) if cols is None else np.asarray(cols)
    C, T = mask.shape
    src = np.where(mask[..., None], mi[cols], cols)                  # (C, T, L)
    src += (np.arange(C * T) * J).reshape(C, T, 1)
    return src.reshape(-1)


def _take_rows(a, rows, C, T, L) -> np.ndarray:
    """a (C, T, J, ...) read at the flattened rows (_source_rows): (C, T, L, ...)."""
    flat = a.reshape((-1,) + a.shape[3:])
    return np.take(flat, rows, axis=0).reshape((C, T, L) + a.shape[3:])


def relabel(P, mask, mirror, *arrays):
    """Swap left and right labels of P (C, T, J, ...) where mask (C, T); returns new arrays
    (P and each extra (C, T, J, ...) array swapped the same way). One gather per array
    (the same values as copying and swapping the masked frames, several times faster)."""
    if not np.asarray(mask).any():
        out = [a.copy() for a in (P,) + arrays]
        return out[0] if not arrays else tuple(out)
    C, T, J = P.shape[:3]
    rows = _source_rows(np.asarray(mask, bool), mirror, J)
    # one gather per array, the arrays side by side
    out = thread_map(lambda a: _take_rows(np.asarray(a), rows, C, T, J), (P,) + arrays)
    return out[0] if not arrays else tuple(out)


def _track_line(phi, strength, min_strength, max_turn, gap_frames, hold_frames=4):
    """Unwrap a line angle phi (T,) (mod pi) into a front angle psi (T,), continuous up to
    one sign per segment. Returns psi (NaN before the first measurement), seg (T,) int
    segment id (-1: no front), measured (T,) bool, resumed (T,) bool: the line was picked
    up again there after at least ``hold_frames`` frames without a measurement, within its
    segment (an actor turning fast may have turned past the line's 90-degree ambiguity
    meanwhile, so the front may have flipped there: see _signs)."""
    T = phi.shape[0]
    measured0 = np.isfinite(phi) & (strength >= min_strength)
    # plain Python floats and lists: the loop runs once per frame (numpy scalars cost
    # several times more per step); float arithmetic is the same IEEE double arithmetic
    # (Python's % and numpy's remainder agree on the sign convention)
    ph = phi.tolist()
    measured = measured0.tolist()
    psi = [math.nan] * T
    seg = [-1] * T
    resumed = [False] * T
    half_pi, pi = np.pi / 2, np.pi
    max_turn = float(max_turn)
    prev = math.nan
    have = False                               # prev is finite
    sid = -1
    stale = 0
    for t in range(T):
        if measured[t]:
            if not have or stale > gap_frames:
                sid += 1
                prev = ph[t]
                have = math.isfinite(prev)
                stale = 0
            else:
                d = (ph[t] - prev + half_pi) % pi - half_pi            # in [-pi/2, pi/2)
                if abs(d) <= max_turn:
                    resumed[t] = stale >= hold_frames
                    prev = prev + d
                    have = math.isfinite(prev)
                    stale = 0
                else:
                    stale += 1
                    measured[t] = False
        else:
            stale += 1
        if have:
            psi[t] = prev
            seg[t] = sid
    psi = np.array(psi, np.float64)
    seg = np.array(seg, np.int64)
    measured = np.array(measured, bool)
    resumed = np.array(resumed, bool)
    # frames before the first measurement take the first front of segment 0
    first = np.flatnonzero(seg >= 0)
    if first.size:
        psi[:first[0]] = psi[first[0]]
        seg[:first[0]] = seg[first[0]]
    return psi, seg, measured, resumed


def orientation(Pw, valid, js, *, view=None, found=None, fps: float = 30.0, up=None,
                smooth_frames: int = 5, min_strength: float = 0.3,
                max_turn_deg: float = 45.0, gap_frames: int = 15,
                ambiguous_dot: float = 0.5, use_consensus: bool = True) -> dict:
    """The orientation stage.

    Pw (C, T, J, 3) registered world positions as labelled (NaN: none); valid (C, T, J);
    view (C, T, 3) unit vectors root -> sensor (optional; only the face cue needs it);
    found (C, T) bool faces found (optional). Returns a dict:

    - ``mirrored`` (C, T) bool: the sensor's skeleton is left/right swapped in that frame;
    - ``front`` (T, 3) the actor's (horizontal) front, NaN where never measured;
    - ``up`` (3,);
    - ``segments`` list of dicts (first, last, sign evidence per cue, confidence in [0, 1]);
    - ``confidence`` (T,) the confidence of the frame's segment (0: no cue at all).
    """
    Pw = np.asarray(Pw, np.float64)
    C, T, J = Pw.shape[:3]
    if T == 0 or C == 0:
        up = estimate_up(Pw, valid, js) if up is None else np.asarray(up, np.float64)
        return dict(mirrored=np.zeros((C, T), bool), front=np.full((T, 3), np.nan), up=up,
                    segments=[], confidence=np.zeros(T))
    # a hold of 0.15 s: a fast spin (up to about 300 degrees/s) may pass the line's
    # 90-degree ambiguity in that time
    hold = max(2, int(round(HOLD_S * fps)))
    # two chains of similar length side by side: the up axis then the cue vectors (which
    # need only it), beside the labelled torso fronts and the left/right pairs (which need
    # nothing) then the tracked line and the fronts' horizontal part (which need the up
    # axis, long ready by then). None needs the other chain's remaining work.
    (up, vectors), (tf, htf, g, seg, resumed, pairs) = _front_chains(
        Pw, valid, js, up, fps, smooth_frames, min_strength, max_turn_deg, gap_frames, hold)
    out = dict(mirrored=np.zeros((C, T), bool), front=np.full((T, 3), np.nan), up=up,
               segments=[], confidence=np.zeros(T))
    # where the torso front cannot be measured (a shoulder or hip missing), the other
    # left/right pairs say it: labelled left minus right along the actor's left (up x
    # front). Its sign is linear in the front's, and the front is g times a sign per frame:
    # measured along g's left beside the sign cues, then signed (exactly the numbers of
    # the front's own: negating an operand negates every rounded product and sum)
    cues, lat_g = run_beside(
        lambda: _sign_cues(Pw, valid, js, g, up, fps, view, found, vectors),
        lambda: _lateral_sign(Pw, js, np.cross(up, np.nan_to_num(g)), pairs))
    sign, conf, out["segments"] = _signs(seg, resumed, cues)
    front = g * sign[:, None]
    out["front"] = front
    out["confidence"] = conf

    # 3. per sensor-frame: labelled front against the actor's front
    with np.errstate(invalid="ignore"):
        d = np.einsum("ctk,tk->ct", htf, front)
    lat = lat_g * sign[None, :] + 0.0                # + 0.0: a zero stays +0.0
    d = np.where(np.isfinite(d), d, lat)
    mirrored = np.nan_to_num(d) < 0
    if use_consensus and C > 1:
        mirrored = _consensus(Pw, valid, js, mirrored, np.abs(np.nan_to_num(d)) >= ambiguous_dot)
    avail = valid.any(axis=2)
    out["mirrored"] = mirrored & avail
    out["dot"] = d
    return out



def _front_chains(Pw, valid, js, up, fps, smooth_frames, min_strength, max_turn_deg,
                  gap_frames, hold):
    """orientation's independent take-long work in two chains side by side: ((up,
    _cue_vectors), (labelled torso fronts tf, their horizontal part, _line_front's g, seg,
    resumed, _lateral_pairs)). The second waits for the up axis, the first's opening step
    (in order on one thread, the first runs before the second: no wait there)."""
    box = {}
    ready = threading.Event()

    def first():
        try:
            box["up"] = (estimate_up(Pw, valid, js) if up is None
                         else np.asarray(up, np.float64))
        finally:
            ready.set()
        return box["up"], _cue_vectors(Pw, valid, js, box["up"], fps)

    def second():
        tf = torso_front(Pw, js)                                  # (C, T, 3) labelled
        pairs = _lateral_pairs(Pw, js)
        ready.wait()
        if "up" not in box:               # the first chain failed: its error is raised
            return None
        u = box["up"]
        e1, e2 = _basis(u)
        g, seg, resumed = _line_front(tf, e1, e2, smooth_frames, min_strength, max_turn_deg,
                                      gap_frames, hold, fps)
        return tf, _horizontal(tf, u), g, seg, resumed, pairs

    return run_beside(first, second)


HOLD_S = 0.15
SIGN_WEIGHTS = dict(feet=1.0, knees=0.5, walk=1.0, faces=3.0)
# both sides of a pick-up this sure of opposite signs: the front flipped there
FLIP_CONFIDENCE = 0.5


def _evidence(cues, a, b):
    """The weighted sign evidence of frames [a, b): (per cue, total, confidence)."""
    ev = {n: float(np.nansum(cues[n][a:b]) * SIGN_WEIGHTS[n]) for n in cues}
    tot = sum(ev.values())
    mag = sum(float(np.nansum(np.abs(cues[n][a:b])) * SIGN_WEIGHTS[n]) for n in cues)
    return ev, tot, (abs(tot) / mag if mag > 0 else 0.0)


def _signs(seg, resumed, cues):
    """Step 2: the sign of each tracked segment from its summed cue evidence. Where the
    line was picked up again after a hold, or turned faster than an actor turns
    (``resumed``, see _track_line and _fast_turns), the tracked front may have flipped by
    180 degrees: the pieces on either side are signed apart when each is sure
    (FLIP_CONFIDENCE) of the opposite sign, else they share one. A segment is a run of
    frames (_track_line numbers them in order). Returns (sign (T,), confidence (T,),
    segments: list of dicts first, last, sign, confidence, evidence, flipped)."""
    T = seg.shape[0]
    sign, conf, segments = np.ones(T), np.zeros(T), []
    for s in range(int(seg.max()) + 1 if (seg >= 0).any() else 0):
        idx = np.flatnonzero(seg == s)
        bounds = [int(idx[0])] + [int(i) for i in idx[1:] if resumed[i]] + [int(idx[-1]) + 1]
        groups = [[bounds[0], bounds[1]]]    # [first, stop) of the stretches signed apart
        for a, b in zip(bounds[1:-1], bounds[2:]):
            _, t_cur, c_cur = _evidence(cues, *groups[-1])
            _, t_new, c_new = _evidence(cues, a, b)
            if c_cur >= FLIP_CONFIDENCE and c_new >= FLIP_CONFIDENCE \
                    and (t_cur >= 0) != (t_new >= 0):
                groups.append([a, b])
            else:
                groups[-1][1] = b
        for k, (a, b) in enumerate(groups):
            ev, tot, c = _evidence(cues, a, b)
            sg = 1.0 if tot >= 0 else -1.0
            sign[a:b], conf[a:b] = sg, c
            # flipped: signed apart from the stretch before it
            segments.append(dict(first=a, last=b - 1, sign=sg, confidence=c, evidence=ev,
                                 flipped=k > 0))
    return sign, conf, segments


def _line_front(tf, e1, e2, smooth_frames, min_strength, max_turn_deg, gap_frames,
                hold_frames=4, fps=None):
    """Steps 1: the torso line from every sensor's labelled front (doubled angles, so a
    mirrored sensor agrees with an unmirrored one), smoothed and tracked. Returns (g (T, 3)
    the front up to one sign per segment, NaN where unknown; seg (T,) segment ids; resumed
    (T,) where the line was picked up again after a hold, see _track_line)."""
    # in blocks of rows: OpenBLAS stays on this thread (fusion/blas.py)
    x, y = rows_dot(tf, e1), rows_dot(tf, e2)
    q = np.hypot(x, y)
    ok = np.isfinite(q) & (q > 0.2)
    th = np.arctan2(y, x)
    z = np.where(ok, q * np.exp(2j * np.nan_to_num(th)), 0).sum(axis=0)   # (T,) complex
    w = np.where(ok, q, 0).sum(axis=0)
    zr = _box(np.stack([z.real, z.imag, w], axis=1), smooth_frames)
    with np.errstate(invalid="ignore", divide="ignore"):
        strength = np.hypot(zr[:, 0], zr[:, 1]) / zr[:, 2]
    phi = np.where(zr[:, 2] > 0, 0.5 * np.arctan2(zr[:, 1], zr[:, 0]), np.nan)
    psi, seg, _, resumed = _track_line(phi, np.nan_to_num(strength), min_strength,
                                       np.radians(max_turn_deg), gap_frames, hold_frames)
    if fps:
        resumed = resumed | _fast_turns(psi, seg, fps)
    return np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2, seg, resumed


FAST_TURN_DEG = 90.0
FAST_TURN_S = 0.5


def _fast_turns(psi, seg, fps):
    """(T,) bool: the middle frame of each stretch where the tracked front turns by more
    than FAST_TURN_DEG within FAST_TURN_S, within a segment. A walk or a spin on the spot
    rarely turns that fast; a torso line built from guessed hips and shoulders can swing
    round that fast, and the tracking then follows it through the line's 90-degree
    ambiguity (the front flips). Such a frame is a place where _signs may sign the two
    sides apart (only when each side is sure of the opposite sign)."""
    T = psi.shape[0]
    out = np.zeros(T, bool)
    h = max(1, int(round(0.5 * FAST_TURN_S * fps)))
    if T <= 2 * h:
        return out
    i = np.arange(h, T - h)
    same = (seg[i - h] == seg[i + h]) & (seg[i] >= 0)
    with np.errstate(invalid="ignore"):
        fast = same & (np.abs(psi[i + h] - psi[i - h]) > np.radians(FAST_TURN_DEG))
    m = np.zeros(T, bool)
    m[i] = fast
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        out[(a + b) // 2] = True
    return out


def _cue_vectors(Pw, valid, js, up, fps) -> tuple:
    """What step 2 projects on the tracked front, which it does not need: per sensor the
    horizontal foot (ankle -> foot) and knee-bend vectors of both legs together (C, T, 3),
    the actor's horizontal walking velocity (T, 3) and its speed (T,)."""
    T = Pw.shape[1]
    hz = lambda v: _horizontal(v, up)                             # noqa: E731
    feet = []
    knees = []
    for side in ("l", "r"):
        a, f = js.named("ankle_" + side), js.named("foot_" + side)
        k = js.parents[a]
        h = js.parents[k]
        # foot - ankle and knee - (hip + ankle) / 2 on (C, T) coordinate planes (the
        # numbers of the (C, T, 3) expressions, whose slices ran three elements at a time)
        fa = np.empty(Pw.shape[:2] + (3,), Pw.dtype)
        kb = np.empty_like(fa)
        for x in range(3):
            np.subtract(Pw[:, :, f, x], Pw[:, :, a, x], out=fa[..., x])
            mid = Pw[:, :, h, x] + Pw[:, :, a, x]
            mid *= 0.5
            np.subtract(Pw[:, :, k, x], mid, out=kb[..., x])
        feet.append(hz(fa))
        knees.append(hz(kb))
    # both legs together: label-independent (all-NaN slices, frames without legs, give NaN)
    fv = _nanmean2(*feet)                                           # (C, T, 3)
    kv = _nanmean2(*knees)
    root = js.named("root")
    rp = Pw[:, :, root]
    rv = valid[:, :, root]
    with np.errstate(invalid="ignore"):
        r = np.where(rv[..., None], rp, 0).sum(0) / rv.sum(0)[:, None]   # (T, 3)
    k = max(3, int(round(0.5 * fps)) | 1)
    have = np.isfinite(r).all(axis=1)
    rs = _box(np.where(have[:, None], r, 0), k) / np.maximum(_box(have.astype(float), k), 1)[:, None]
    vel = np.full((T, 3), np.nan)
    if T > 2:
        vel[1:-1] = (rs[2:] - rs[:-2]) * fps / 2
    v = hz(vel)
    with np.errstate(invalid="ignore"):
        sp = norm3(v)
    return fv, kv, v, sp


def _sign_cues(Pw, valid, js, g, up, fps, view, found, vectors=None) -> dict:
    """Step 2's evidence, each cue per frame in [-1, 1] (positive: g is the front): the
    feet point forward from the ankles, the knees bend forward, the actor walks forward, a
    face found means the actor faces that sensor. All label-independent. vectors:
    _cue_vectors of these inputs, if the caller has them."""
    fv, kv, v, sp = _cue_vectors(Pw, valid, js, up, fps) if vectors is None else vectors
    cues = {}
    import warnings
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cues["feet"] = np.clip(np.nanmedian(np.einsum("ctk,tk->ct", fv, g), axis=0) / 0.04,
                               -1, 1)
        cues["knees"] = np.clip(np.nanmedian(np.einsum("ctk,tk->ct", kv, g), axis=0) / 0.04,
                                -1, 1)
    with np.errstate(invalid="ignore"):
        cues["walk"] = np.where(sp > 0.15, np.clip(np.einsum("tk,tk->t", v, g) / 0.3, -1, 1),
                                0.0)
    if found is not None and view is not None:
        with np.errstate(invalid="ignore"):
            d = np.einsum("ctk,tk->ct", view, g)
            cues["faces"] = np.clip(np.where(found & (np.abs(d) > 0.3), np.sign(d), 0).sum(0),
                                    -1, 1)
    return cues

def _lateral_pairs(Pw, js):
    """(C, T, P, 3) labelled left minus right of the P left/right joint pairs (None: no
    pairs): what _lateral_sign projects on the actor's left."""
    mi = np.asarray(js.mirror)
    pairs = [j for j in range(len(mi)) if mi[j] > j]
    if not pairs:
        return None
    # which of each pair is the left one: the joint set names it (roles via the shoulders)
    sl = js.named("shoulder_l")
    lefts = np.array([j if (j == sl or "left" in js.names[j].lower()) else mi[j]
                      for j in pairs])
    rights = mi[lefts]
    # left minus right written straight into the result, one run of consecutive joints
    # (on both sides) at a time: slices, no gathered copies (the same differences)
    diff = np.empty(Pw.shape[:2] + (lefts.size,) + Pw.shape[3:], Pw.dtype)
    for a, b in _runs(lefts, rights):
        l, r, n = lefts[a], rights[a], b - a
        np.subtract(Pw[:, :, l:l + n], Pw[:, :, r:r + n], out=diff[:, :, a:b])
    return diff


def _runs(lefts, rights) -> list:
    """[(a, b)]: the stretches of pairs whose left and right joints both go up by one."""
    out, a = [], 0
    for i in range(1, len(lefts) + 1):
        if i == len(lefts) or lefts[i] != lefts[i - 1] + 1 or rights[i] != rights[i - 1] + 1:
            out.append((a, i))
            a = i
    return out


def _lateral_sign(Pw, js, left, pairs=None):
    """(C, T) in [-1, 1]: the mean over the available left/right joint pairs of the sign of
    (labelled left - right) . the actor's left (NaN where no pair or no front); negative:
    mirrored labels. pairs: _lateral_pairs of these inputs, if the caller has them."""
    if pairs is None:
        pairs = _lateral_pairs(Pw, js)
    if pairs is None:
        return np.full(Pw.shape[:2], np.nan)
    with np.errstate(invalid="ignore"):
        v = np.einsum("ctpk,tk->ctp", pairs, left)
        fin = np.isfinite(v)
        n = fin.sum(-1)
        # the signs summed without nansum's copies (a sum of small integers: exact)
        m = np.where(n > 0, np.where(fin, np.sign(v), 0.0).sum(-1) / np.maximum(n, 1), np.nan)
    return m


# frames x lateral joints per block of the consensus: a block's per-sensor temporaries
# (positions as labelled and swapped, the others' sums) stay in the core's cache. Every
# frame is judged on its own (sums over the joints of that frame), so blocks, and the
# stretches of frames the pool runs side by side, give the numbers of the one piece.
CONSENSUS_ROWS = 1 << 13
CONSENSUS_SPLIT = 2000


def _consensus(Pw, valid, js, mirrored, confident):
    """Side-on sensor-frames (not confident) take the labelling closer to the other
    sensors' confident skeletons; a confident one is overruled only when the swapped
    labelling is closer by a factor of two to at least two other sensors' consensus."""
    C, T = Pw.shape[:2]
    mi = np.asarray(js.mirror)
    lat = np.flatnonzero(mi != np.arange(len(mi)))
    # only the lateral joints are compared, and a lateral joint's counterpart is lateral:
    # relabel and average those only (mil: the mirror within them)
    where = {j: k for k, j in enumerate(lat)}
    mil = np.array([where[mi[j]] for j in lat], int)
    mask = np.asarray(mirrored, bool)
    valid = np.asarray(valid, bool)
    confident = np.asarray(confident, bool)
    out = mask.copy()
    step = max(1, CONSENSUS_ROWS // max(1, lat.size))

    def part(ab):
        for a in range(ab[0], ab[1], step):
            b = min(ab[1], a + step)
            out[:, a:b] ^= _consensus_block(Pw[:, a:b], valid[:, a:b], mask[:, a:b],
                                            confident[:, a:b], mi, lat, mil)
    thread_map(part, split_parts(T, CONSENSUS_SPLIT))
    return out


def _consensus_block(Pw, valid, mask, confident, mi, lat, mil):
    """The flips (C, T) of _consensus on a block of frames. Positions coordinate-major
    inside, (C, 3, T, L): every operation runs on contiguous (T, L) planes (the (T, L, 3)
    ones with a (T, L) mask or count broadcast run three elements at a time); the
    numbers are those of the (T, L, 3) operations (norm3's, elementwise)."""
    C, T, J = Pw.shape[:3]
    L = lat.size
    frame_rows = (np.arange(T) * J)[:, None]
    lab = np.where(mask[..., None], mi[lat], lat)             # (C, T, L) joint as labelled
    fixed = np.empty((C, 3, T, L), Pw.dtype)                   # the lateral joints as labelled
    swapped = np.empty((C, 3, T, L), Pw.dtype)                 # and with left and right swapped
    vfix = np.empty((C, T, L), bool)
    for c in range(C):
        rows = lab[c] + frame_rows
        vfix[c] = np.take(np.ascontiguousarray(valid[c]).reshape(-1), rows)
        rows *= 3
        flat = np.ascontiguousarray(Pw[c]).reshape(-1)
        for k in range(3):
            # (mode clip: the rows are in range, and take then writes to out unbuffered)
            np.take(flat[k:], rows, out=fixed[c, k], mode="clip")
    # swapped: each lateral joint's counterpart as labelled (lab with mil is the other
    # labelling), copied from the block-sized planes, not gathered again from the take
    np.take(fixed, mil, axis=3, out=swapped, mode="clip")
    use_all = confident[..., None] & vfix
    held = np.where(use_all[:, None], fixed, 0)                   # (C, 3, T, L)
    flips = np.zeros((C, T), bool)
    for c in range(C):
        # sensor c's frames judged against the others' consensus
        others = [o for o in range(C) if o != c]
        # the others' sums added one sensor after the other (what .sum(0) of their stack
        # adds, without the stacked copy)
        n = use_all[others[0]].astype(np.int64)
        tot = held[others[0]].copy()
        for o in others[1:]:
            n += use_all[o]
            tot += held[o]
        with np.errstate(invalid="ignore"):
            ref = np.divide(tot, n, out=tot)                          # (3, T, L)
        vc = vfix[c]
        ok = vc & np.take(vc, mil, axis=1) & (n > 0) & (np.take(n, mil, axis=1) > 0)
        d_as = np.where(ok, norm3_planes(fixed[c], ref), 0).sum(1)
        d_sw = np.where(ok, norm3_planes(swapped[c], ref), 0).sum(1)
        judged = ok.sum(1) >= 4
        flip_amb = judged & ~confident[c] & (d_sw < d_as)
        strong = judged & confident[c] & (d_sw < 0.5 * d_as) & (n.min(1) >= 1)
        flips[c] = flip_amb | strong
    return flips
