"""Foot contacts: detected, held still on the floor, no floor penetration.

``detect_contacts``: a foot is in contact where its Foot joint is near the floor (the floor
height is a low percentile of the feet's heights over the take, along the body's up axis)
and slow over a tenth of a second either side; short flickers are closed and very short
contacts dropped.

With ``adaptive`` (the robust method's ``foot_adaptive``) those fixed tests only seed the
contacts, on each foot's own floor; the planted foot's noise is measured on the seeds and a
contact lasts while the foot stays a still point of that noise (hysteresis, which also
bridges short breaks), and the lock's drift radius is at least that noise's still radius
(``adaptive_contacts``, ``anchor_radius``). ``hold_unseen_ends``: a foot no sensor saw at
the take's ends is held where it stood when first (last) seen.

``lock_feet``: during each contact the Foot joint is held at the contact's mean position
(weighted by how surely the sensors saw it; its height not below the floor); a stretch of
contact along which the foot moves steadily (a shuffle: the straight-line fit of its path
is faster than ``glide_mps``) is left as measured, since holding it would drag the foot.
The ankle stays where it was measured, at the foot bone's length from the held Foot joint
(the heel lifts and rolls about planted toes; shifting it by the foot's correction would
add the toe's noise to it), and the knee is re-solved by two-bone IK from the
fixed hip with the thigh and shin lengths, bending the way it bent. The offset fades in and
out over a few frames around each contact so nothing pops. Outside contacts a foot or ankle
below the floor is lifted onto it.
"""
from __future__ import annotations

import statistics

import numpy as np

from ..blas import rows_dot
from ..rigid import norm3


def _legs(js):
    out = []
    for side in ("l", "r"):
        a, f = js.named("ankle_" + side), js.named("foot_" + side)
        k = js.parents[a]
        h = js.parents[k]
        out.append((h, k, a, f))
    return out


def leg_joints(js) -> set:
    """The joints ``lock_feet`` may move: each leg's knee, ankle and foot."""
    return {j for _, k, a, f in _legs(js) for j in (k, a, f)}


def _runs(mask):
    m = np.concatenate([[False], mask, [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def floor_height(pos, js, up, percentile: float = 5.0) -> float:
    """Height (along up) of the floor: a low percentile of both Foot joints' heights."""
    f = [js.named("foot_l"), js.named("foot_r")]
    h = rows_dot(np.asarray(pos)[:, f], up).ravel()
    h = h[np.isfinite(h)]
    return float(np.percentile(h, percentile)) if h.size else 0.0


# the foot's speed for the contact test is measured over this span either side of the
# frame: a planted foot stays put for longer than that, while over one frame a noisy
# sensor's jitter alone reads as tens of cm/s
SPEED_SPAN_S = 0.1


def _speed(p, fps, span_s):
    """(T,) speed of the track p (T, 3): the central difference over k = round(span_s * fps)
    frames either side (at least 1; shorter at the take's ends)."""
    T = p.shape[0]
    k = max(1, int(round(span_s * fps)))
    i = np.arange(T)
    lo, hi = np.maximum(i - k, 0), np.minimum(i + k, T - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return norm3(p[hi] - p[lo]) * fps / np.maximum(hi - lo, 1)


def detect_contacts(pos, js, fps: float, up, *, speed_mps: float = 0.35,
                    height_m: float = 0.08, min_frames: int = 4, close_frames: int = 2,
                    floor=None, adaptive: bool = False, stay_radius_m: float = 0.03,
                    return_noise: bool = False):
    """(contact (T, 2) bool for the left and right foot, floor height). pos (T, J, 3)
    without NaN, world metres.

    With ``adaptive`` the fixed tests only seed the contacts (``adaptive_contacts``): each
    foot gets its own floor, the take's own noise of each planted foot is measured on the
    seeds and a contact lasts while looser, noise-relative tests hold. ``return_noise``
    adds (2,) the noise measured per foot (m, 1 sigma per horizontal axis; 0 where it was
    not measured), for ``lock_feet``'s ``noise_m``."""
    pos = np.asarray(pos, np.float64)
    up = np.asarray(up, np.float64)
    T = pos.shape[0]
    fl = floor_height(pos, js, up) if floor is None else float(floor)
    contact = np.zeros((T, 2), bool)
    noise = np.zeros(2)
    if T < 3:
        return (contact, fl, noise) if return_noise else (contact, fl)
    for s, (_, _, a, f) in enumerate(_legs(js)):
        p = 0.5 * (pos[:, f] + pos[:, a])
        v = _speed(p, fps, SPEED_SPAN_S)
        if adaptive:
            contact[:, s], noise[s] = adaptive_contacts(
                pos[:, f], v, up, fl, fps, speed_mps=speed_mps, height_m=height_m,
                min_frames=min_frames, close_frames=close_frames,
                stay_radius_m=stay_radius_m)
            continue
        h = rows_dot(pos[:, f], up) - fl
        contact[:, s] = _clean_runs((h < height_m) & (v < speed_mps), min_frames,
                                    close_frames)
    return (contact, fl, noise) if return_noise else (contact, fl)


def _clean_runs(c, min_frames, close_frames):
    """Short breaks (at most ``close_frames``) closed, then runs shorter than
    ``min_frames`` dropped."""
    c = np.array(c, bool)
    T = c.shape[0]
    for a0, b0 in _runs(~c):
        if a0 > 0 and b0 < T and b0 - a0 <= close_frames:
            c[a0:b0] = True
    for a0, b0 in _runs(c):
        if b0 - a0 < min_frames:
            c[a0:b0] = False
    return c


# the floor of one foot: this low percentile of its own heights (as floor_height)
FOOT_FLOOR_PERCENTILE = 5.0
# a still, noisy point's speed over the contact span stays below this many sigmas of its
# per-axis noise (in metres) times sqrt(2) / (2 span): the 99th percentile of a chi
# distribution with 3 degrees of freedom is 3.4; its position stays within this many
# sigmas (horizontally, the 99th percentile of a Rayleigh is 3.0) of where it stands
STILL_SPEED_SIGMAS = 3.4
STILL_RADIUS_SIGMAS = 3.0
# a vertical sigma: the 99th percentile of one normal axis
STILL_HEIGHT_SIGMAS = 2.6
# at least this many seed frames to measure a foot's noise on
NOISE_MIN_FRAMES = 10
# the deviation over the lag sees the part of the noise that decorrelates within it; a
# slower part (a guessed joint's drift, noise the filter has smoothed) is left out, and a
# planted foot scatters over a whole contact. On the tuning takes' planted feet (the
# boxing BVH, the hard sensor model's assimp and boxing takes, seed 21) the scatter over a
# plant was about twice the short-lag figure: the still tests use twice it
NOISE_SPAN_FACTOR = 2.0


def foot_floor(h, floor: float) -> float:
    """The floor under one foot: a low percentile of its own heights h (T,), not below the
    common floor. A sensor's foot can sit centimetres higher than the other one (bias,
    a guessed joint), so a common floor alone misses that foot's plants."""
    h = h[np.isfinite(h)]
    if not h.size:
        return float(floor)
    return max(float(floor), float(np.percentile(h, FOOT_FLOOR_PERCENTILE)))


def seed_noise(foot, seeds, up, lag: int):
    """(horizontal sigma per axis, vertical sigma) in metres of the foot track foot (T, 3)
    on the seed frames: its deviation from the midpoint of the positions ``lag`` frames
    before and after (all three frames seeds). A foot standing still or moving steadily
    (a boxer's shuffle, a slow pivot) has none, so what is left is the take's own noise;
    the scatter about a seed's mean spot would count the shuffle as noise. For noise
    independent over the lag, the deviation's variance is 1.5 sigma^2 per axis. Robust
    (medians: a Rayleigh's is 1.177 sigma, |normal|'s 0.674 sigma). (0, 0) where fewer
    than NOISE_MIN_FRAMES frames are there to measure it on."""
    T = foot.shape[0]
    lag = max(1, int(lag))
    if T <= 2 * lag:
        return 0.0, 0.0
    i = np.arange(lag, T - lag)
    m = seeds[i] & seeds[i - lag] & seeds[i + lag]
    if m.sum() < NOISE_MIN_FRAMES:
        return 0.0, 0.0
    i = i[m]
    d = foot[i] - 0.5 * (foot[i - lag] + foot[i + lag])
    y = rows_dot(d, up)
    hor = norm3(d - y[:, None] * up)
    g = np.sqrt(1.5)
    return (float(np.median(hor)) / (1.177 * g), float(np.median(np.abs(y))) / (0.674 * g))


def _median_rows(x) -> np.ndarray:
    """np.median(x, axis=0) of a short (n, 3) stretch, on plain floats (once per contact
    run: numpy's per-call overhead is most of its time there): the middle value, or the
    mean of the middle two as np.median takes it ((a + b) / 2); NaN anywhere: np.median."""
    cols = x.T.tolist()
    if not x.shape[0] or any(v != v for c in cols for v in c):
        return np.median(x, axis=0)
    n = x.shape[0]
    h = n // 2
    out = []
    for c in cols:
        c.sort()
        out.append(c[h] if n % 2 else (c[h - 1] + c[h]) / 2.0)
    return np.array(out)


def adaptive_contacts(foot, v, up, floor, fps, *, speed_mps, height_m, min_frames=4,
                      close_frames=2, stay_radius_m=0.03):
    """One foot's contacts, with tests that adapt to the take's noise. foot (T, 3) the Foot
    joint, v (T,) the speed of the point between foot and ankle (``_speed``).

    1. seeds: near the foot's own floor (``foot_floor``) within ``height_m`` and slower than
       ``speed_mps`` (the fixed tests, on the foot's own floor);
    2. the noise of the planted foot, measured on the seeds (``seed_noise``);
    3. hysteresis: from each seed the contact extends, frame by frame both ways, while the
       foot stays within the still-point bounds of that noise: its speed below the larger
       of ``speed_mps`` and a still point's noise speed, its height below the larger of
       ``height_m`` and its vertical noise's bound, and its horizontal position within the
       larger of ``stay_radius_m`` and the noise's still radius of the seed's median spot
       (on a clean take the noise's bounds are the smaller: the fixed tests). That also
       bridges short breaks of the seed tests inside a plant: the foot has stayed put
       across them. A foot that moves off its spot leaves the contact, however slowly.

    Returns (contact (T,) bool, horizontal noise sigma per axis in m)."""
    T = foot.shape[0]
    h = rows_dot(foot, up)
    ff = foot_floor(h, floor)
    h = h - ff
    seeds = _clean_runs((h < height_m) & (v < speed_mps), min_frames, close_frames)
    k = max(1, int(round(SPEED_SPAN_S * fps)))
    sh, sv = seed_noise(foot, seeds, up, k)
    sh, sv = NOISE_SPAN_FACTOR * sh, NOISE_SPAN_FACTOR * sv
    span = 2.0 * k / fps
    v_stay = max(speed_mps, STILL_SPEED_SIGMAS * np.sqrt(2.0) * sh / span)
    h_stay = max(height_m, STILL_HEIGHT_SIGMAS * sv)
    r_stay = max(stay_radius_m, STILL_RADIUS_SIGMAS * sh)
    loose = (h < h_stay) & (v < v_stay)
    c = seeds.copy()
    r2 = r_stay * r_stay
    runs = _runs(seeds)
    if runs:
        # every seed's median spot at once (per axis: _median_rows's numbers)
        ab = np.asarray(runs, np.intp)
        centres = np.stack([_runs_median(foot[:, i], ab[:, 0], ab[:, 1]) for i in range(3)],
                           axis=1)
    for (a0, b0), centre in zip(runs, centres if runs else ()):

        def near(t):
            d = foot[t] - centre
            d = d - (d @ up) * up
            return loose[t] and float(d @ d) <= r2

        t = a0 - 1
        while t >= 0 and not c[t] and near(t):
            c[t] = True
            t -= 1
        t = b0
        while t < T and not c[t] and near(t):
            c[t] = True
            t += 1
    # the seeds' own short flickers are closed; the extension never makes runs shorter
    return _clean_runs(c, min_frames, close_frames), sh


def hold_unseen_ends(pos, measured, js, fps: float, *, speed_mps: float = 0.25):
    """Feet no sensor saw at the take's start (or end), held where they were first (last)
    seen, if they stood still there. pos (T, J, 3) filled (no NaN), measured (T, J) bool
    the joint-frames with a fused value before the filling. The gap filling hangs an unseen
    joint from its parent at a held offset; where the whole leg is unseen (a sensor that
    starts late, dropped frames), that puts a planted foot centimetres off, and the
    low-pass then smears the jump into the first measured frames, which reads as a foot
    sliding into its plant. Only where the ankle is unseen over the same frames too (else
    the fill hangs the foot from the seen ankle, which is sound). Still when first seen:
    the medians of its first k and next k measured positions (k = 2 SPEED_SPAN_S of
    frames; medians, as these are unfiltered) are nearer than ``speed_mps`` over the time
    between them; the foot and the ankle are then held at the first median (the ankle at
    its median offset from the foot). A foot moving when first seen keeps the filled
    values (no evidence says where it came from). Returns
    the new positions (the filled mask is the caller's, unchanged): a copy where a foot was
    held, else pos itself (as float64; nothing to change, nothing copied)."""
    pos = np.asarray(pos, np.float64)
    src = pos
    measured = np.asarray(measured, bool)
    T = pos.shape[0]
    k = max(2, int(round(2 * SPEED_SPAN_S * fps)))
    for _, _, a, f in _legs(js):
        idx = np.flatnonzero(measured[:, f])
        if idx.size < 2 * k:
            continue
        for w, unseen in ((idx[:2 * k], slice(0, int(idx[0]))),
                          (idx[::-1][:2 * k], slice(int(idx[-1]) + 1, T))):
            # where the ankle was seen the fill hangs the foot from it, which is sound
            if unseen.stop - unseen.start <= 0 or measured[unseen, a].any():
                continue
            m1 = np.median(pos[w[:k], f], axis=0)
            m2 = np.median(pos[w[k:], f], axis=0)
            dt = abs(float(np.median(w[k:])) - float(np.median(w[:k]))) / fps
            if float(norm3(m2 - m1)) >= speed_mps * dt:
                continue
            off = np.median(pos[w[:k], a] - pos[w[:k], f], axis=0)
            if pos is src:
                pos = pos.copy()        # the caller's array stays as it was
            pos[unseen, f] = m1
            pos[unseen, a] = m1 + off
    return pos


def two_bone_ik(root, target, l1, l2, pole):
    """Middle joint of a chain root -> mid -> end reaching for target (clamped to reach),
    bending towards pole (a direction, (N, 3)). Returns (mid, end)."""
    d = target - root
    dist = norm3(d, keepdims=True)
    dist_c = np.clip(dist, abs(l1 - l2) + 1e-4, l1 + l2 - 1e-4)
    dn = d / np.maximum(dist, 1e-9)
    end = root + dn * dist_c
    a = (l1 ** 2 - l2 ** 2 + dist_c ** 2) / (2 * dist_c)
    h = np.sqrt(np.maximum(l1 ** 2 - a ** 2, 0.0))
    side = pole - (pole * dn).sum(-1, keepdims=True) * dn
    n = norm3(side, keepdims=True)
    side = side / np.maximum(n, 1e-9)
    return root + dn * a + side * h, end


def _pieces(free, conf, a0, b0, radius):
    """Split the contact run [a0, b0) into pieces where a CONFIDENT frame of the free foot
    lies farther than ``radius`` from the confidence-weighted mean of its current piece.
    A frame the sensors hardly saw (conf below half the run's median) joins the current
    piece with its small weight and never starts a new one, nor does a piece made of such
    frames alone split at the first sure frame: one guessed frame must not move a planted
    foot. Returns [(start, stop, anchor (3,))]."""
    # plain floats: this loop runs once per contact frame. Only the run's own frames are
    # converted (fl[t - a0]): the whole take's, once per run, cost seconds on a 10-minute
    # take
    fl = free[a0:b0].tolist()
    cf = conf[a0:b0].tolist()
    r2 = radius * radius
    # the median of the plain floats: np.median's number ((a + b) / 2 of the middle two),
    # without its per-call overhead (once per contact run); NaN: np.median's NaN
    sure = 0.5 * (statistics.median(cf) if all(c == c for c in cf)
                  else float(np.median(conf[a0:b0])))
    pieces = []
    start = a0

    def seed(t):
        w = max(cf[t - a0], 1e-6)
        return [fl[t - a0][0] * w, fl[t - a0][1] * w, fl[t - a0][2] * w, w]

    acc = seed(a0)
    for t in range(a0 + 1, b0 + 1):
        if t < b0:
            x, y, z = fl[t - a0]
            w = max(cf[t - a0], 1e-6)
            n = acc[3]
            dx, dy, dz = x - acc[0] / n, y - acc[1] / n, z - acc[2] / n
            # a guessed frame never splits, and a piece of guesses alone has no mean to
            # drift from: the first sure frame joins it
            if cf[t - a0] < sure or n < sure or dx * dx + dy * dy + dz * dz <= r2:
                acc = [acc[0] + x * w, acc[1] + y * w, acc[2] + z * w, n + w]
                continue
        pieces.append((start, t, np.array(acc[:3]) / acc[3]))
        if t < b0:
            start = t
            acc = seed(t)
    return pieces


def _padded(a, b, width, T):
    """(S, width) frame indices a[i] + k (clamped into the take) and where k < b[i] - a[i]."""
    k = np.arange(width)
    ix = a[:, None] + k[None]
    return np.minimum(ix, T - 1), ix < b[:, None]


def _width_groups(n):
    """[(width, rows)]: the stretches of lengths n grouped by the power of two (at least
    16) that holds them, so that padded rows waste at most half their width."""
    wd = np.maximum(16, 1 << np.ceil(np.log2(np.maximum(n, 1))).astype(np.intp))
    return [(int(w), np.flatnonzero(wd == w)) for w in np.unique(wd)]


def _runs_median(x, a, b) -> np.ndarray:
    """(R,) np.median(x[a[i]:b[i]]) of each run (non-empty) of x (T,), from sorts of the
    runs laid out as rows: the middle value, or (lo + hi) / 2 of the middle two (as
    statistics.median and np.median take it); NaN where the run has a NaN."""
    a, b = np.asarray(a, np.intp), np.asarray(b, np.intp)
    out = np.empty(a.size)
    for width, g in _width_groups(b - a):
        n = b[g] - a[g]
        ix, ok = _padded(a[g], b[g], width, x.shape[0])
        v = np.where(ok, x[ix], np.inf)
        bad = np.isnan(v).any(axis=1)
        v.sort(axis=1)
        r = np.arange(g.size)
        h = n // 2
        lo, hi = v[r, np.maximum(h - 1, 0)], v[r, h]
        out[g] = np.where(bad, np.nan, np.where(n % 2 == 1, hi, (lo + hi) / 2))
    return out


# the longest contact run _pieces_many lays out as a padded row (frames)
LONG_RUN = 512


def _pieces_many(free, conf, runs, radius):
    """``_pieces`` of every run (a0, b0) in runs, the same numbers, as arrays in the order
    of the runs and then of the frames: (run index, start, stop (P,), anchor (P, 3)).
    Each piece's running sums are np.cumsum's along the rows of the runs laid out side by
    side (padded), which adds in ``_pieces``'s order, so every test and anchor is its own.
    A round finds each stretch's first split; the rest of a split stretch is the next
    round's (runs of similar length together, so the padding stays small). A run longer
    than LONG_RUN frames goes through ``_pieces`` itself: a long plant split into many
    pieces would take a round per piece over its whole remaining length."""
    T = free.shape[0]
    ab = np.asarray(runs, np.intp).reshape(-1, 2)
    if not ab.shape[0]:
        z = np.zeros(0, np.intp)
        return z, z, z, np.zeros((0, 3))
    found = []
    long_ = np.flatnonzero(ab[:, 1] - ab[:, 0] > LONG_RUN)
    for i in long_:
        ps = _pieces(free, conf, int(ab[i, 0]), int(ab[i, 1]), radius)
        found.append((np.full(len(ps), i, np.intp), np.array([p[0] for p in ps], np.intp),
                      np.array([p[1] for p in ps], np.intp), np.array([p[2] for p in ps])))
    short = np.flatnonzero(ab[:, 1] - ab[:, 0] <= LONG_RUN)
    sure = np.full(len(ab), np.nan)
    if short.size:
        sure[short] = 0.5 * _runs_median(conf, ab[short, 0], ab[short, 1])
    r2 = radius * radius
    todo = (short, ab[short, 0], ab[short, 1])
    while todo[0].size:
        ri, a, b = todo
        n = b - a
        nxt = []
        for width, g in _width_groups(n):
            rg, ag, bg, ng = ri[g], a[g], b[g], n[g]
            ix, ok = _padded(ag, bg, width, T)
            cf = conf[ix]
            w = np.where(ok, np.maximum(cf, 1e-6), 0.0)
            X = free[ix]
            C = np.cumsum(np.where(ok[..., None], X * w[..., None], 0.0), axis=1)
            W = np.cumsum(w, axis=1)
            # frame k (k >= 1) against the piece's sums up to frame k - 1
            nk = W[:, :-1]
            x1 = X[:, 1:]
            dx = x1[..., 0] - C[:, :-1, 0] / nk
            dy = x1[..., 1] - C[:, :-1, 1] / nk
            dz = x1[..., 2] - C[:, :-1, 2] / nk
            s = sure[rg][:, None]
            keep = (cf[:, 1:] < s) | (nk < s) | (dx * dx + dy * dy + dz * dz <= r2)
            split = ok[:, 1:] & ~keep
            has = split.any(axis=1)
            stop = np.where(has, split.argmax(axis=1) + 1, ng)
            rows = np.arange(g.size)
            found.append((rg, ag, ag + stop, C[rows, stop - 1] / W[rows, stop - 1][:, None]))
            if has.any():
                nxt.append((rg[has], ag[has] + stop[has], bg[has]))
        todo = (tuple(np.concatenate([t[k] for t in nxt]) for k in range(3)) if nxt
                else (np.zeros(0, np.intp),) * 3)
    run, s0, s1, m = (np.concatenate([f[k] for f in found]) for k in range(4))
    o = np.lexsort((s0, run))
    return run[o], s0[o], s1[o], m[o]


def _gliding(free, conf, s0, s1, fps, up, glide_mps, radius_m) -> bool:
    """A piece along which the foot moves steadily (the confidence-weighted straight-line
    fit of its horizontal path) faster than ``glide_mps`` and, over the piece, farther
    than ``radius_m``: a shuffle or a slide the sensors saw, not a plant. Holding it would
    drag the foot behind the actor."""
    n = s1 - s0
    if glide_mps is None or n < 3 or fps is None:
        return False
    w = np.maximum(conf[s0:s1], 1e-6)
    ws = w.sum()
    tt = np.arange(n, dtype=np.float64)
    tt -= (w * tt).sum() / ws
    seg = free[s0:s1] - (w[:, None] * free[s0:s1]).sum(0) / ws
    slope = (w[:, None] * tt[:, None] * seg).sum(0) / max((w * tt * tt).sum(), 1e-12) * fps
    slope = slope - (slope @ up) * up
    # np.linalg.norm of a vector is the square root of its dot with itself
    speed = float(np.sqrt(slope.dot(slope)))
    # and far enough to have left its anchor: on a short piece, the noise of a planted
    # foot alone can fit a fast but tiny drift. Over the frames the sensors saw: filled
    # ones (confidence 0) carry no weight in the fit, and the slope of the seen ones
    # carried over them would be a drift nobody measured
    seen = np.flatnonzero(conf[s0:s1] > 0)
    span = (seen[-1] - seen[0]) if seen.size >= 3 else 0
    return speed > glide_mps and speed * span / fps > radius_m


# a batched glide fit whose speed or drift is this near its threshold (m/s, m) is decided
# by ``_gliding`` itself: the batched sums round differently (by ~1e-16 relative), never
# by this much, so the decisions are ``_gliding``'s
GLIDE_RECHECK = 1e-7


def _gliding_many(free, conf, spans, fps, up, glide_mps, radius_m) -> np.ndarray:
    """(len(spans),) bool ``_gliding`` of each piece (s0, s1) in spans, the fits of all of
    them in a few calls over their frames laid end to end (np.add.reduceat per piece)
    instead of a dozen small numpy calls per piece."""
    M = len(spans)
    out = np.zeros(M, bool)
    if glide_mps is None or fps is None or not M:
        return out
    se = np.asarray(spans, np.intp).reshape(M, 2)
    sel = np.flatnonzero(se[:, 1] - se[:, 0] >= 3)
    if not sel.size:
        return out
    a, n = se[sel, 0], se[sel, 1] - se[sel, 0]
    starts = np.concatenate([[0], np.cumsum(n)[:-1]])
    k = np.arange(int(n.sum())) - np.repeat(starts, n)       # frame within its piece
    idx = np.repeat(a, n) + k
    c = conf[idx]
    w = np.maximum(c, 1e-6)
    ws = np.add.reduceat(w, starts)
    tt = k.astype(np.float64)
    tt -= np.repeat(np.add.reduceat(w * tt, starts) / ws, n)
    F = free[idx]
    seg = F - np.repeat(np.add.reduceat(w[:, None] * F, starts, axis=0) / ws[:, None], n,
                        axis=0)
    wt = w * tt
    den = np.maximum(np.add.reduceat(wt * tt, starts), 1e-12)
    slope = np.add.reduceat(wt[:, None] * seg, starts, axis=0) / den[:, None] * fps
    slope -= (slope[:, 0] * up[0] + slope[:, 1] * up[1] + slope[:, 2] * up[2])[:, None] * up
    speed = np.sqrt((slope * slope).sum(axis=1))
    seen = c > 0
    cnt = np.add.reduceat(seen.astype(np.intp), starts)
    last = np.maximum.reduceat(np.where(seen, k, -1), starts)
    first = np.minimum.reduceat(np.where(seen, k, np.iinfo(np.intp).max), starts)
    drift = speed * np.where(cnt >= 3, last - first, 0) / fps
    dec = (speed > glide_mps) & (drift > radius_m)
    close = ((np.abs(speed - glide_mps) < GLIDE_RECHECK)
             | (np.abs(drift - radius_m) < GLIDE_RECHECK) | ~np.isfinite(drift))
    for i in np.flatnonzero(close):
        dec[i] = _gliding(free, conf, int(a[i]), int(a[i] + n[i]), fps, up, glide_mps,
                          radius_m)
    out[sel] = dec
    return out


def _anchored(free, runs, radius, blend, conf=None, fps=None, up=None, glide_mps=None):
    """Lock targets (T, 3) for the contact runs: each run is split where the free foot
    drifts more than ``radius`` from the mean of its current piece (a foot that pivots
    gets a new anchor instead of being dragged back), the move to a new anchor spread over
    ``blend`` frames; a gliding piece (``_gliding``) is not held. conf (T,) the foot's
    confidence (the fusion weights; default all 1) weights each anchor and decides which
    frames may start a new piece. NaN outside the held pieces. (All pieces of all runs at
    once: ``_pieces_many``, ``_gliding_many``; the numbers of the piece-by-piece loop.)"""
    T = free.shape[0]
    tgt = np.full((T, 3), np.nan)
    conf = np.ones(T) if conf is None else np.asarray(conf, np.float64)
    up = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, np.float64)
    run, s0, s1, m = _pieces_many(free, conf, runs, radius)
    if not run.size:
        return tgt
    keep = ~_gliding_many(free, conf, np.stack([s0, s1], axis=1), fps, up, glide_mps,
                          radius)
    n = s1 - s0
    k = np.flatnonzero(keep)
    tgt[_frames_of(s0[k], n[k])] = np.repeat(m[k], n[k], axis=0)
    # a held piece right after a held piece of its run: the move to its anchor is spread
    # over its first frames
    after = np.zeros(run.size, bool)
    after[1:] = keep[1:] & keep[:-1] & (run[1:] == run[:-1])
    k = np.flatnonzero(after)
    if k.size and blend > 0:
        nb = np.minimum(blend, n[k])
        i = _frames_of(np.zeros_like(nb), nb)
        w = ((i + 1.0) / (blend + 1.0))[:, None]
        tgt[np.repeat(s0[k], nb) + i] = (np.repeat(m[k - 1], nb, axis=0) * (1 - w)
                                         + np.repeat(m[k], nb, axis=0) * w)
    return tgt


def _frames_of(start, n) -> np.ndarray:
    """The frames start[i] .. start[i] + n[i] - 1 of every span, laid end to end."""
    tot = int(n.sum())
    return np.repeat(start - np.concatenate([[0], np.cumsum(n)[:-1]]), n) + np.arange(tot)


def _fade(delta, inside, frames):
    """The offset outside the contacts: the nearest contact frame's, fading linearly to 0
    over ``frames`` frames (so the foot eases into and out of its hold)."""
    T = inside.shape[0]
    if frames <= 0 or not inside.any():
        return np.where(inside[:, None], delta, 0.0)
    idx = np.arange(T)
    big = 10 * (T + frames + 1)
    last = np.maximum.accumulate(np.where(inside, idx, -big))
    nxt = np.minimum.accumulate(np.where(inside, idx, big)[::-1])[::-1]
    dl, dn = idx - last, nxt - idx
    near = np.clip(np.where(dl <= dn, last, nxt), 0, T - 1)
    w = np.clip(1.0 - np.minimum(dl, dn) / (frames + 1.0), 0.0, 1.0)
    return np.where(inside[:, None], delta, w[:, None] * delta[near])


def _ankle_on_foot(ankle, foot_meas, foot):
    """The ankle of a moved foot: on the line from the moved Foot joint to where the ankle
    was measured, at the measured foot-bone length (the bone fit has made it the fitted
    one). Shifting it rigidly by the foot's own correction would add the Foot joint's
    measurement noise to the ankle, which moves on its own during a contact (the heel lifts
    and rolls about the planted toes). Where the foot is not moved it is the ankle as
    measured, and it follows the foot's faded offset continuously."""
    length = norm3(ankle - foot_meas, keepdims=True)
    d = ankle - foot
    n = norm3(d, keepdims=True)
    return np.where(n > 1e-9, foot + d * (length / np.maximum(n, 1e-9)), ankle)


def anchor_radius(radius_m: float, noise_m=None) -> float:
    """The drift radius of a held foot: ``radius_m``, or the still radius of its measured
    noise where that is larger (a noisy sensor's planted foot scatters farther than a
    clean one's without moving)."""
    if noise_m is None or not np.isfinite(noise_m):
        return float(radius_m)
    return max(float(radius_m), STILL_RADIUS_SIGMAS * float(noise_m))


def lock_feet(pos, js, contact, up, floor: float, lengths=None, blend_frames: int = 3,
              radius_m: float = 0.03, *, confidence=None, fps=None, glide_mps=None,
              return_held: bool = False, noise_m=None):
    """pos (T, J, 3) without NaN; contact (T, 2) from detect_contacts; lengths (J,) bone
    lengths (default: the median over the take); radius_m: a contact piece's anchor is
    renewed when the free foot drifts farther than this; confidence (T, J) how surely the
    sensors saw each joint-frame (0: filled; default all 1); glide_mps with fps: a contact
    piece whose foot moves steadily faster than this is not held; noise_m (2,) each foot's
    measured noise (``detect_contacts(return_noise=True)``): a foot's radius is at least
    its still radius (``anchor_radius``), so its own jitter neither splits a plant into
    pieces nor reads as a glide. Returns the new
    positions, and with ``return_held`` also (T, 2) bool the contact frames actually held
    (a gliding stretch is not a contact after all)."""
    pos = np.array(pos, np.float64)
    up = np.asarray(up, np.float64)
    T = pos.shape[0]
    held = np.zeros((T, 2), bool)
    if T == 0:
        return (pos, held) if return_held else pos
    for s, (h, k, a, f) in enumerate(_legs(js)):
        runs = _runs(contact[:, s])
        conf = None if confidence is None else np.asarray(confidence)[:, f]
        r = anchor_radius(radius_m, None if noise_m is None else noise_m[s])
        tgt = _anchored(pos[:, f], runs, r, blend_frames, conf, fps, up, glide_mps)
        inside = np.isfinite(tgt).all(axis=1)
        held[:, s] = inside
        hgt = rows_dot(tgt, up)
        low = inside & (hgt < floor)
        tgt[low] += (floor - hgt[low])[:, None] * up
        delta = np.where(inside[:, None], tgt - pos[:, f], 0.0)
        delta = _fade(delta, inside, blend_frames)
        foot = pos[:, f] + delta
        ankle = _ankle_on_foot(pos[:, a], pos[:, f], foot)
        # no penetration: feet and ankles not below the floor (the foot is moved rigidly:
        # lifting one end lifts the other)
        for p in (foot, ankle):
            lift = np.maximum(floor - rows_dot(p, up), 0.0)[:, None] * up
            foot += lift
            ankle += lift
        changed = norm3(ankle - pos[:, a]) > 1e-9
        if not changed.any():
            continue
        if lengths is None:
            l1 = float(np.median(norm3(pos[:, k] - pos[:, h])))
            l2 = float(np.median(norm3(pos[:, a] - pos[:, k])))
        else:
            l1, l2 = float(lengths[k]), float(lengths[a])
        pole = pos[:, k] - 0.5 * (pos[:, h] + pos[:, a])
        knee, end = two_bone_ik(pos[:, h], ankle, l1, l2, pole)
        off = foot - ankle
        sel = changed
        pos[sel, k] = knee[sel]
        pos[sel, a] = end[sel]
        pos[sel, f] = end[sel] + off[sel]
    return (pos, held) if return_held else pos


def foot_slide_mm(pos, js, contact, up) -> np.ndarray:
    """(T, 2) horizontal displacement (mm) of each Foot joint from the previous frame while
    in contact (both frames), 0 elsewhere."""
    pos = np.asarray(pos, np.float64)
    up = np.asarray(up, np.float64)
    T = pos.shape[0]
    out = np.zeros((T, 2))
    if T < 2:
        return out
    for s, (_, _, _, f) in enumerate(_legs(js)):
        d = pos[1:, f] - pos[:-1, f]
        d = d - rows_dot(d, up)[:, None] * up
        both = contact[1:, s] & contact[:-1, s]
        out[1:, s] = np.where(both, norm3(d) * 1000, 0.0)
    return out
