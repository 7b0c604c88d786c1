"""Pairwise registration of two sensors from their skeletons, faces or no faces.

A sensor that sees the actor's back reports a mirrored skeleton: joint *positions* are about
right, left/right *labels* are swapped. As point sets the two views still agree, so for every
frame two label hypotheses are tried: b's skeleton as reported, and b's skeleton with left and
right swapped. Under the right hypothesis every frame gives the same rigid transform (the rig
is static); under the wrong one a frame gives a "mirrored twin" transform, which moves as the
actor turns. So: each sampled frame proposes a transform per hypothesis, the proposal most
frames agree with (under either hypothesis, decided per frame) wins, and the fit is refined
on the agreeing frames with each frame's own hypothesis.

Depth bias: Kinect joints sit a few centimetres towards the sensor along its viewing ray. The
fit models ``p_true = p + b * p / |p|`` per sensor (camera space) and estimates b_a and b_b
with (t) in one linear least-squares step between Kabsch steps, with a ridge pull towards
``bias_prior_m`` (see docs/method.md: only some combinations are identifiable).

Plain arrays in and out; no fusion types. ``fit_pair`` is also what a time-offset search
minimises (``PairFit.residual_mm`` / ``evaluate_pair``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..blas import rows_matmul
from ..rigid import finite3, kabsch_cov, kabsch_frames, norm3

# A frame agrees with a transform when more than half its joints are within this distance.
INLIER_M = 0.10
# The refinement's least-squares fits use at most this many overlapping frames, evenly
# spread over the take (every frame of a shorter take). A rig is static: 1,000 frames hold
# ~20,000 joint correspondences, and the fit's scatter from them is a few mm at most and
# moves the fused motion by hundredths of a mm (docs/accuracy.md, "Smaller samples"),
# while a 10-minute take's 18,000 frames would make a sigma/rho Re-fuse register for
# seconds. Every take of the accuracy benches has fewer: their fits use every frame. The fit's figures (agreeing frames, residuals,
# support, per-frame hypotheses) are measured on the frames MAX_FRAMES allows.
MAX_FIT_FRAMES = 1000
# Everything a pair's fit measures (the proposals, the refinement, the per-frame figures
# the gates and the report read) uses at most this many of its overlapping frames, evenly
# spread over the take: every frame of a shorter take. The counts (frames agreeing,
# support) are then scaled back to the take's frames (``PairFit.sampled``), so a gate
# means the same on a long take as on a short one; ``frames`` is always the exact count.
# A 10-minute take at 30 fps has 18,000 frames: measuring each pair on every one of them
# was most of a sigma/rho Re-fuse (docs/accuracy.md, "Re-fuse").
MAX_FRAMES = 2000


@dataclass
class PairFit:
    """b's camera space -> a's camera space, after bias correction of both.

    ``a_from_b`` maps ``pb + bias_b * pb/|pb|`` onto ``pa + bias_a * pa/|pa|``.
    ``swapped`` (T,) int8: 1 where b's labels had to be left/right swapped to match a's in
    that frame, 0 where as reported, -1 where the frame was not used (no data / outlier /
    not in the sample).
    ``sampled``: the fit measured a spread sample of its overlapping frames (more than
    MAX_FRAMES of them): ``inlier_frames`` and ``support`` are the sample's counts scaled
    to all ``frames``, the medians are the sample's, and ``swapped`` / ``inliers`` mark the
    sample's frames only.
    """
    R: np.ndarray
    t: np.ndarray
    bias_a: float
    bias_b: float
    residual_mm: float          # median joint distance over the inlier frames
    rms_mm: float               # RMS over the inlier joints (after trimming)
    inlier_frames: int          # frames agreeing with the fit (in frames of the take)
    frames: int                 # frames with enough joints in both sensors
    support: int                # inlier joint correspondences (scaled as inlier_frames)
    swapped: np.ndarray         # (T,) int8
    inliers: np.ndarray         # (T,) bool
    twin_ratio: float = float("inf")  # cost of the best far-away (mirrored-twin) proposal
                                       # over the chosen one's: near 1 = ambiguous
    all_frames_mm: float = float("nan")  # median over *all* overlapping frames of the
                                         # frame's median distance (honest: no inlier choice)
    notes: list = field(default_factory=list)
    sampled: bool = False       # figures from a spread sample of the overlapping frames

    @property
    def a_from_b(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    @property
    def inlier_fraction(self) -> float:
        return self.inlier_frames / self.frames if self.frames else 0.0

    def inverse(self) -> "PairFit":
        """The same fit seen from b (a's space -> b's space, biases swapped)."""
        Ri = self.R.T
        return PairFit(Ri, -Ri @ self.t, self.bias_b, self.bias_a, self.residual_mm,
                       self.rms_mm, self.inlier_frames, self.frames, self.support,
                       self.swapped.copy(), self.inliers.copy(), self.twin_ratio,
                       self.all_frames_mm, list(self.notes), self.sampled)


def ray_norms(P: np.ndarray) -> np.ndarray:
    """(..., 1) the distances unbias divides by (NaN at the origin, where a masked point
    was zeroed): they depend on the points alone, so a caller correcting the same points
    for several biases computes them once."""
    n = norm3(P, keepdims=True)
    return np.where(n > 1e-9, n, np.nan)


def unbias(P: np.ndarray, bias: float, norms=None, out=None) -> np.ndarray:
    """Move camera-space points (..., 3) by ``bias`` metres away from the sensor along their
    ray: the inverse of the Kinect's pull towards the sensor. norms: ray_norms(P) if known;
    out: an array of P's shape to write the result into (else a new one, or P itself
    when there is no bias)."""
    if not bias:
        if out is None:
            return P
        out[...] = P
        return out
    n = ray_norms(P) if norms is None else norms
    # P + bias * P / n, in one take-long array instead of three
    out = np.multiply(P, bias, out=out)
    with np.errstate(invalid="ignore", divide="ignore"):
        out /= n
    out += P
    return out


def masked_median(d, M, n=None):
    """Median over the last axis of d where M (NaN where M has none there): the numbers of
    np.nanmedian on d masked with NaN, by one sort of the short last axis (nanmedian goes
    through masked arrays and is several times slower on take-long arrays). n: M's counts
    over the last axis if known."""
    n = M.sum(-1) if n is None else n
    J = d.shape[-1]
    s = np.where(M, d, np.inf)
    s.sort(axis=-1)
    # the two middle values picked by flat index (take_along_axis is slower here)
    s = s.reshape(-1, J)
    nf = np.asarray(n).reshape(-1)
    r = np.arange(nf.size)
    a = s[r, np.maximum(nf - 1, 0) // 2]
    b = s[r, nf // 2]
    with np.errstate(invalid="ignore"):
        return np.where(nf > 0, (a + b) / 2, np.nan).reshape(np.shape(n))


def _frame_medians(R, t, Pa, Pb_h, M_h, cnt=None):
    """Median joint distance per frame and hypothesis: (H, F), inf where no joints; and the
    joint distances (H, F, J) (any value where M_h is False). cnt: M_h's counts if known."""
    # one (N, 3) @ (3, 3) product: the same numbers as the stacked one, 2-3x faster; in
    # blocks of rows, so OpenBLAS's threads (which spin after each call, taking a core from
    # the pool the pairs run on) stay asleep
    Y = rows_matmul(Pb_h.reshape(-1, 3), R.T).reshape(Pb_h.shape)
    Yr = Y.reshape(-1, 3)
    for i in range(3):                 # a column at a time: a broadcast (3,) add is slower
        Yr[:, i] += t[i]
    Y -= Pa[None]
    d = norm3(Y)
    med = masked_median(d, M_h, cnt)
    return np.where(np.isfinite(med), med, np.inf), d


def _hypotheses(Pa, Pb, va, vb, mirror, allow_swap):
    """b's joints under each label hypothesis and the joints usable in both: (H, T, J, 3),
    (H, T, J). Built in place (no stacked copies: the arrays are take-long)."""
    H = 2 if allow_swap else 1
    Pb_h = np.empty((H,) + Pb.shape, Pb.dtype)
    Pb_h[0] = Pb
    M_h = np.empty((H,) + vb.shape, bool)
    np.logical_and(va, vb, out=M_h[0])
    if allow_swap:
        _check_mirror(mirror, Pb.shape[1])
        # mode="clip" (the indices are checked): with the default, take buffers ``out``
        np.take(Pb, mirror, axis=1, out=Pb_h[1], mode="clip")
        np.logical_and(va, np.take(vb, mirror, axis=1), out=M_h[1])
    return Pb_h, M_h


def _check_mirror(mirror, J):
    """A mirror index array must name joints of the set (a take in clip mode relies on
    it): an IndexError as numpy's take would raise, otherwise nothing."""
    if mirror.size and (mirror.min() < 0 or mirror.max() >= J):
        raise IndexError(f"mirror indices must lie in 0..{J - 1}")


class _Moments:
    """The sums a refit's alternating steps read, taken once from its correspondences:
    every Kabsch and bias step of ``_fit_rt_bias`` is then a 3 x 3 computation instead of
    passes over ~30,000 points per round. The fields stacked per point are b's point, its
    ray (unit vector from b's sensor), a's point and its ray (12 columns, in that order);
    ``C`` (12, 12) holds their centred cross products summed, ``m`` (12,) their means,
    ``n`` the points. Every set the steps sum (the corrected points, the bias step's
    residual and columns) is a linear combination of the fields, so its sums follow from
    these: the numbers of summing it point by point, to rounding."""

    def __init__(self, Pa, Pb, rays=True):
        n = len(Pa)
        # one field a row (contiguous passes), a last row of ones: one product then gives
        # the sums and the cross products together
        X = np.empty((13, n))
        X[0:3] = Pb.T
        X[6:9] = Pa.T
        if rays:
            for i in (0, 6):
                r = X[i] * X[i]
                r += X[i + 1] * X[i + 1]
                r += X[i + 2] * X[i + 2]
                np.sqrt(r, out=r)
                with np.errstate(invalid="ignore", divide="ignore"):
                    np.divide(X[i:i + 3], r, out=X[i + 3:i + 6])
        else:
            X[3:6] = X[9:12] = 0.0
        # shifted by a few points' mean, near the centroid, so the centred moments below
        # lose no digits to cancellation
        c = X[:12, :: max(1, n // 16)].mean(1)
        X[:12] -= c[:, None]
        X[12] = 1.0
        G = X @ X.T
        s = G[12, :12]
        self.n = n
        self.m = s / n + c
        self.C = C = G[:12, :12] - np.outer(s, s) / n
        blocks = C.reshape(4, 3, 4, 3).transpose(0, 2, 1, 3)        # C_kl (4, 4, 3, 3)
        self.traces = np.einsum("klii->kl", blocks)
        # tr(R C_kl) = sum_ij R_ij (C_kl)_ji: the b-a blocks transposed, flattened
        self.cross = blocks[:2, 2:].transpose(0, 1, 3, 2).reshape(4, 9)
        self.means = self.m.reshape(4, 3)

    def kabsch(self, ba, bb):
        """The rigid fit of b's corrected points (p + bb ray) onto a's (p + ba ray): (R, t)
        or None (degenerate)."""
        C, m = self.C, self.m
        H = C[0:3, 6:9] + ba * C[0:3, 9:12] + bb * C[3:6, 6:9] + (ba * bb) * C[3:6, 9:12]
        return kabsch_cov(H, m[0:3] + bb * m[3:6], m[6:9] + ba * m[9:12])

    def solve_bias(self, R, prior, ridge, fix_a, fix_b):
        """(t, ba, bb) minimising |R (pb + bb ub) + t - (pa + ba ua)|^2 + ridge n ((ba-p)^2
        + (bb-p)^2) over the points, R fixed; fixed biases are given as numbers (None:
        estimated). t is eliminated first (it is not pulled): the biases solve the centred
        normal equations, t = mean(y) - mean(columns) . biases.

        With b's fields rotated (R pb, R ub) every vector in the problem is a scalar
        combination of the four fields, so its sums of dot products are those of the 4 x 4
        block traces tr(C'_kl): tr(C_kl) where both or neither field is rotated (a rotation
        keeps the trace), tr(R C_kl) where one is."""
        n = self.n
        T = self.traces.copy()
        x = (self.cross @ R.ravel()).reshape(2, 2)              # tr(R C_kl), k: b, l: a
        T[:2, 2:] = x
        T[2:, :2] = x.T
        means = self.means.copy()
        means[:2] = means[:2] @ R.T
        # y = pa - R pb (+ the fixed biases' terms); the columns: the free biases' directions
        y = np.array([-1.0, -(fix_b or 0.0), 1.0, fix_a or 0.0])
        cols = ([np.array([0.0, 0.0, 0.0, -1.0])] if fix_a is None else []) + \
               ([np.array([0.0, 1.0, 0.0, 0.0])] if fix_b is None else [])
        t = y @ means
        sol = []
        if cols:
            L = np.stack(cols)
            # per correspondence: the prior's weight grows with the data, so a bias moves
            # off the prior only where the data constrain it well (docs/method.md)
            A = L @ T @ L.T + ridge * n * np.eye(len(L))
            sol = np.linalg.solve(A, L @ T @ y + ridge * n * prior)
            t = t - sol @ (L @ means)
        it = iter(sol)
        ba = fix_a if fix_a is not None else next(it)
        bb = fix_b if fix_b is not None else next(it)
        return t, float(np.clip(ba, -0.15, 0.15)), float(np.clip(bb, -0.15, 0.15))


def _fit_rt_bias(Pa, Pb, *, bias, prior, ridge, fix_a, fix_b, ba, bb, rounds=3):
    """Alternate Kabsch on bias-corrected points and the linear (t, biases) step (both from
    the points' moments, taken once). None: fewer than 3 points or degenerate."""
    if len(Pa) < 3:
        return None
    mo = _Moments(Pa, Pb, rays=bool(bias or ba or bb))    # (no rays: no bias to move by)
    for _ in range(rounds if bias else 1):
        fit = mo.kabsch(ba, bb)
        if fit is None:
            return None
        R, t = fit
        if not bias:
            break
        t, ba, bb = mo.solve_bias(R, prior, ridge, fix_a, fix_b)
    return R, t, ba, bb


@dataclass
class _Pair:
    """The two sensors' overlapping frames under both label hypotheses (NaN set to 0 where
    masked). Only the frames with >= min_joints joints in both (under some hypothesis) are
    held: ``index`` says which frames of the take they are."""
    Pa0: np.ndarray       # (F, J, 3)
    Pb_h: np.ndarray      # (H, F, J, 3) b as reported (, b swapped)
    M_h: np.ndarray       # (H, F, J) joints usable in both under each hypothesis
    cnt: np.ndarray       # (H, F) their counts
    frames: np.ndarray    # (F,) 0..F-1: the frames of these arrays to use
    min_joints: int
    inlier_m: float
    index: np.ndarray = None   # (F,) frame of the take of each; None: 0..F-1
    T: int = 0                 # frames of the take
    na: np.ndarray = None      # (F, J, 3) ray_norms(Pa0) for each coordinate, None: not
                               # computed
    nb_h: np.ndarray = None    # (H, F, J, 3) ray_norms(Pb_h) likewise
    overlap: int = 0           # the take's overlapping frames (> F: the arrays hold a
                               # spread sample of them)

    def corrected(self, ba, bb):
        return unbias(self.Pa0, ba, self.na), unbias(self.Pb_h, bb, self.nb_h)

    @property
    def every_frame(self) -> bool:
        """frames is every frame held (0..F-1): index with it without a copy."""
        return self.frames.size == self.cnt.shape[1]

    def counts(self, h) -> np.ndarray:
        """(F,) the usable joints of each frame of ``frames`` under hypothesis h (F,)."""
        idx = np.arange(self.frames.size) if self.every_frame else self.frames
        return self.cnt[h, idx]

    def _part(self, f) -> "_Pair":
        """The pair on its frames f (an index array), from 0 again."""
        cut = lambda a, ax: None if a is None else (a[f] if ax == 0 else a[:, f])  # noqa: E731
        return _Pair(self.Pa0[f], self.Pb_h[:, f], self.M_h[:, f], self.cnt[:, f],
                     np.arange(f.size), self.min_joints, self.inlier_m,
                     na=cut(self.na, 0), nb_h=cut(self.nb_h, 1))

    corrected_frames = corrected   # every frame held is an overlapping one

    def sub(self, n: int) -> "_Pair | None":
        """The same pair on at most n of its overlapping frames, evenly spread (None: it
        has no more than n)."""
        if self.frames.size <= n:
            return None
        return self._part(_spread(self.frames, n))


def _masks(Pa, Pb, va, vb, finite):
    """The joints usable in each: va / vb and finite (not checked again where the caller
    says its masks hold finite joints only)."""
    if finite and va is not None and vb is not None:
        return np.asarray(va, bool), np.asarray(vb, bool)
    fa = finite3(Pa)
    fb = finite3(Pb)
    va = fa if va is None else (np.asarray(va, bool) & fa)
    vb = fb if vb is None else (np.asarray(vb, bool) & fb)
    return va, vb


def _setup(Pa, Pb, va, vb, mirror, allow_swap, min_joints, inlier_m,
           max_frames=None, finite=False) -> "_Pair | None":
    """The pair's overlapping frames (at most max_frames of them, evenly spread)."""
    Pa = np.asarray(Pa, np.float64)
    Pb = np.asarray(Pb, np.float64)
    va, vb = _masks(Pa, Pb, va, vb, finite)
    if allow_swap:
        if mirror is None:
            raise ValueError("fit_pair: allow_swap needs the joint set's mirror indices")
        mirror = np.asarray(mirror, int)
    # the overlapping frames first, from the masks alone: the positions of only those are
    # copied (on a long take, most of the pair's work was on frames it never used)
    cnt = _count(va & vb)
    if allow_swap:
        cnt = np.maximum(cnt, _count(va & vb[:, mirror]))
    frames = np.flatnonzero(cnt >= min_joints)
    if frames.size < 3:
        return None
    overlap = frames.size
    if max_frames is not None:
        frames = _spread(frames, max_frames)
    va, vb = va[frames], vb[frames]
    # masked joints zeroed (a copy, then a boolean assignment: faster than np.where's
    # broadcast over the coordinates, the same numbers)
    Pa0, Pb0 = Pa.take(frames, axis=0), Pb.take(frames, axis=0)
    Pa0[~va] = 0.0
    Pb0[~vb] = 0.0
    Pb_h, M_h = _hypotheses(Pa0, Pb0, va, vb, mirror, allow_swap)
    # the ray lengths once for every bias the fit tries (a swapped skeleton's are the same
    # numbers, moved with its joints), repeated for each coordinate: a division by a
    # same-shape array is twice as fast as one broadcast over the last axis (same numbers)
    nb = np.repeat(ray_norms(Pb0), 3, -1)
    nb_h = np.empty((Pb_h.shape[0],) + nb.shape)
    nb_h[0] = nb
    if allow_swap:
        np.take(nb, mirror, axis=1, out=nb_h[1], mode="clip")      # checked in _hypotheses
    return _Pair(Pa0, Pb_h, M_h, _count(M_h), np.arange(frames.size), min_joints, inlier_m,
                 frames, Pa.shape[0], na=np.repeat(ray_norms(Pa0), 3, -1), nb_h=nb_h,
                 overlap=overlap)


def _count(M) -> np.ndarray:
    """M.sum(-1) for a bool array (the same counts, intp): a byte matrix-vector product
    is several times faster than numpy's reduction over a short last axis."""
    J = M.shape[-1]
    if J > 255:
        return M.sum(-1)
    return (M.view(np.uint8) @ np.ones(J, np.uint8)).astype(np.intp)


def _spread(frames, n):
    return frames if frames.size <= n else frames[np.linspace(0, frames.size - 1, n).astype(int)]


def _to_take(count: int, d: "_Pair") -> int:
    """A count over the pair's held frames in frames of the take (scaled when they are a
    sample of its overlapping frames; the count itself otherwise)."""
    F = d.frames.size
    return int(count) if d.overlap <= F else int(round(count * d.overlap / F))


def _propose_at(d: _Pair, ba, bb, max_candidates, max_score_frames):
    """_propose on the bias-corrected frames it reads only (unbias is per point, so the
    numbers are those of correcting the whole take)."""
    sel = _spread(d.frames, max_candidates)
    sc = _spread(d.frames, max_score_frames)
    f = np.union1d(sel, sc)
    part = d._part(f)
    return _propose(part, *part.corrected(ba, bb), max_candidates, max_score_frames,
                    sel=np.searchsorted(f, sel), sc=np.searchsorted(f, sc))


def _propose(d: _Pair, Pa_c, Pb_hc, max_candidates, max_score_frames, sel=None, sc=None):
    """The best of every sampled frame's fit under either hypothesis: (R, t, twin ratio) or
    None. Every proposal is scored on the sampled frames, the better hypothesis per frame,
    by a truncated cost (the mean of min(frame mean, inlier_m)), so the frames a proposal
    explains count by how well, and the others by a fixed penalty."""
    sel = _spread(d.frames, max_candidates) if sel is None else sel
    sc = _spread(d.frames, max_score_frames) if sc is None else sc
    props = []
    for h in range(d.Pb_h.shape[0]):
        f = sel[d.cnt[h, sel] >= d.min_joints]
        if f.size:
            R, t, ok = kabsch_frames(Pb_hc[h, f], Pa_c[f], d.M_h[h, f])
            props += [(R[i], t[i]) for i in np.flatnonzero(ok)]
    if not props:
        return None
    Rs = np.stack([p[0] for p in props])
    ts = np.stack([p[1] for p in props])
    cost = _proposal_costs(Rs, ts, Pa_c[sc], Pb_hc[:, sc], d.M_h[:, sc], d.cnt[:, sc],
                           d.min_joints, d.inlier_m)
    order = np.argsort(cost, kind="stable")
    best = order[0]
    R, t = Rs[best], ts[best]
    # the best proposal clearly elsewhere (> 10 degrees or 0.25 m away): usually the mirrored
    # twin (the true pose turned 180 degrees about the actor's vertical axis, which fits a
    # mostly flat skeleton nearly as well). Its cost over ours says how clearly the label
    # hypotheses were decided.
    # (the angle of Rs[k] R^T from its trace, sum_ij Rs[k]_ij R_ij)
    dR = np.degrees(np.arccos(np.clip((np.einsum("kij,ij->k", Rs, R) - 1) / 2, -1, 1)))
    far = (dR > 10) | (norm3(ts - t) > 0.25)
    far_k = order[1:][far[order[1:]]]
    twin = float(cost[far_k[0]] / max(cost[best], 1e-9)) if far_k.size else float("inf")
    return R, t, twin


def _score_features(A, X, M):
    """Per point and hypothesis, the 17 products whose dot product with a proposal's
    ``_score_coeffs`` is the squared distance |R x + t - a|^2, so scoring every proposal
    is one matrix product instead of a transform and a norm per proposal. A (F, J, 3) a's
    points, X (H, F, J, 3) b's under each hypothesis, M (H, F, J) the joints to score.
    Returns (17, N) in (J, H, F) point order (the per-frame sums over joints then add
    contiguous slabs), with the centres (cx, ca) the coordinates are taken about: close to
    the points, so the expanded square loses no digits to cancellation. A point outside M
    has every product 0: its squared distance is exactly 0."""
    H, F, J = M.shape
    Ma = M.any(0)
    cx = X[M].mean(0) if Ma.any() else np.zeros(3)
    ca = A[Ma].mean(0) if Ma.any() else np.zeros(3)
    # the joints outside M may hold NaN: zeroed by selection (NaN * 0 would stay NaN)
    Mt = np.transpose(M, (2, 0, 1))                                   # (J, H, F)
    w = Mt.astype(np.float64)
    Phi = np.empty((17, J, H, F))
    xt = Phi[1:4]
    np.copyto(xt, np.transpose(X - cx, (3, 2, 0, 1)))                 # (3, J, H, F)
    xt[:, ~Mt] = 0.0
    at = np.where(Ma.T, np.transpose(A - ca, (2, 1, 0)), 0.0)[:, :, None, :]  # (3, J, 1, F)
    np.multiply(at, w, out=Phi[4:7])
    for j in range(3):
        np.multiply(at[j], xt, out=Phi[7 + 3 * j:10 + 3 * j])
    Phi[0] = xt[0] * xt[0]
    for i in range(3):
        if i:
            Phi[0] += xt[i] * xt[i]
        Phi[0] += Phi[4 + i] * at[i]
    Phi[16] = w
    return Phi.reshape(17, -1), cx, ca


def _score_coeffs(Rs, ts, cx, ca):
    """(K, 17): per proposal (Rs (K, 3, 3), ts (K, 3)) the factors of ``_score_features``'
    products: with t' = R cx + t - ca, |R x' + t' - a'|^2 = |x'|^2 + |a'|^2 + 2 (R^T t').x'
    - 2 t'.a' - 2 sum_jk R_jk a'_j x'_k + |t'|^2."""
    tp = Rs @ cx + ts - ca
    Psi = np.empty((len(Rs), 17))
    Psi[:, 0] = 1.0
    Psi[:, 1:4] = 2.0 * np.einsum("kji,kj->ki", Rs, tp)
    Psi[:, 4:7] = -2.0 * tp
    Psi[:, 7:16] = -2.0 * Rs.reshape(-1, 9)
    Psi[:, 16] = np.einsum("ki,ki->k", tp, tp)
    return Psi


# the largest m n k of one block of _proposal_costs' product (OpenBLAS's dgemm runs on
# several threads above 65536 * 4)
COST_BLOCK = 65536 * 4


def _proposal_costs(Rs, ts, A, X, M, cnt, min_joints, inlier_m, chunk=None):
    """Per proposal the truncated cost _propose ranks by: over the frames, the mean of
    min(better hypothesis' frame mean of min(joint distance, inlier_m), inlier_m); a frame
    with fewer than min_joints joints under a hypothesis does not count for it. A (F, J,
    3), X (H, F, J, 3), M (H, F, J), cnt (H, F) = M's counts."""
    H, F, J = M.shape
    Phi, cx, ca = _score_features(A, X, M)
    Psi = _score_coeffs(Rs, ts, cx, ca)
    ok = (cnt >= min_joints).reshape(-1)
    inv = 1.0 / np.maximum(cnt, 1).reshape(-1)
    cost = np.empty(len(Rs))
    # as few products as memory allows (each packs the whole of Phi again): a take's
    # 120 proposals x 300 frames x 2 hypotheses x 20 joints are one (12 MB)
    chunk = chunk or max(1, 2_000_000 // Phi.shape[1])
    N = Phi.shape[1]
    for k0 in range(0, len(Rs), chunk):
        Pk = Psi[k0:k0 + chunk]
        # (k, N) squared distances, in blocks of columns below OpenBLAS's threading size
        # (m n k <= 65536 * 4): its threads spin for ~0.1 s after a threaded call, taking a
        # core from the pool the pairs are fitted on. A column's sums are its own (17
        # products), rounded as the kernel of that size rounds them (the proposals' order,
        # hence the fit, is that of the one product unless two costs agree to ~1e-15)
        D = np.empty((len(Pk), N))
        cols = max(2, COST_BLOCK // (17 * len(Pk)))
        for a in range(0, N, cols):
            np.matmul(Pk, Phi[:, a:a + cols], out=D[:, a:a + cols])
        np.maximum(D, 0.0, out=D)        # rounding can take a near-zero square below 0
        np.sqrt(D, out=D)
        # per frame the mean of truncated joint distances, not the median: the twin differs
        # from the truth on the few joints off the body's coronal plane (feet, hands, head),
        # which a median would ignore
        np.minimum(D, inlier_m, out=D)
        fm = D.reshape(len(D), J, H * F).sum(1)
        fm *= inv
        fm[:, ~ok] = np.inf
        cost[k0:k0 + chunk] = np.minimum(fm.reshape(-1, H, F).min(1), inlier_m).mean(-1)
    return cost


def _best_hypothesis(d: _Pair, R, t, Pa_c, Pb_hc):
    """Per overlapping frame: the better hypothesis h, its median joint distance m and the
    joint distances dj (F, J) under it. Pa_c, Pb_hc: d.corrected_frames(...)."""
    M, cnt = (d.M_h, d.cnt) if d.every_frame else (d.M_h[:, d.frames], d.cnt[:, d.frames])
    med, dist = _frame_medians(R, t, Pa_c, Pb_hc, M, cnt)
    h = np.argmin(med, 0)
    idx = np.arange(d.frames.size)
    return h, med[h, idx], np.where(M[h, idx], dist[h, idx], np.nan)


def _select(d: _Pair, h, m, dj, thr):
    """The correspondences a refit uses: the frames agreeing below thr, each under its own
    hypothesis, joints trimmed. Returns (src, dst, good) or None (fewer than 3 frames)."""
    good = (m < thr) & (d.counts(h) >= d.min_joints)
    if good.sum() < 3:
        return None
    fsel, hsel = d.frames[good], h[good]
    Mj = d.M_h[hsel, fsel]
    dd = dj[good]
    # joint-level trimming inside agreeing frames (glitches, inferred joints)
    v = dd[Mj]
    medj = np.median(v)
    Mj &= dd <= max(medj + 3.0 * 1.4826 * np.median(np.abs(v - medj)), 0.01)
    # the chosen joints gathered directly (in the order of the boolean mask's), by flat
    # index into the point arrays (one take: faster than indexing three axes)
    F, J = d.Pa0.shape[:2]
    ja = (fsel * J)[:, None] + np.arange(J)
    ia = ja[Mj]
    ib = (ja + (hsel * (F * J))[:, None])[Mj]
    return (d.Pb_h.reshape(-1, 3).take(ib, axis=0), d.Pa0.reshape(-1, 3).take(ia, axis=0),
            good)


def _refine(d: _Pair, R, t, ba, bb, iterations, fit_kw):
    """Refit on the agreeing frames, each with its own hypothesis, joints trimmed; the
    agreement threshold tightens towards the data's own spread. Returns (R, t, ba, bb,
    (src, dst) of the last refit or None, the threshold of the last selection)."""
    thr = d.inlier_m
    used, last_thr = None, thr
    for _ in range(iterations):
        Pa_c, Pb_hc = d.corrected_frames(ba, bb)
        h, m, dj = _best_hypothesis(d, R, t, Pa_c, Pb_hc)
        s = _select(d, h, m, dj, thr)
        if s is None:
            break
        src, dst, good = s
        if src.shape[0] < 3:
            break
        out = _fit_rt_bias(dst, src, ba=ba, bb=bb, **fit_kw)
        if out is None:
            break
        R, t, ba, bb = out
        used, last_thr = (src, dst), thr
        thr = min(d.inlier_m, max(0.04, 3.0 * float(np.median(m[good]))))
    return R, t, ba, bb, used, last_thr


def _finish(d: _Pair, R, t, ba, bb, used, twin, T, select_thr=None) -> PairFit:
    """The figures of a fit: agreement at the loose threshold (the frames that support it),
    per-frame hypotheses, residuals. select_thr (the fit came from a subset of the frames):
    the support and RMS are of the correspondences the refit's rule selects on every frame
    held at that threshold, not of the subset's. Counts in frames of the take (_to_take)."""
    Pa_c, Pb_hc = d.corrected_frames(ba, bb)
    h, m, dj = _best_hypothesis(d, R, t, Pa_c, Pb_hc)
    if select_thr is not None and used is not None:
        s = _select(d, h, m, dj, select_thr)
        used = s[:2] if s is not None else used
    good = (m < d.inlier_m) & (d.counts(h) >= d.min_joints)
    inl = np.zeros(T, bool)
    inl[d.index[d.frames[good]]] = True
    hyp = np.full(T, -1, np.int8)
    hyp[d.index[d.frames[good]]] = h[good]
    resid = float(np.nanmedian(dj[good])) * 1000.0 if good.any() else np.inf
    # no frame agreed even with the best proposal: its (poor) figures still say how far
    # apart the sensors are
    src, dst = used if used is not None else (np.zeros((0, 3)), np.zeros((0, 3)))
    r = norm3(rows_matmul(unbias(src, bb), R.T) + t - unbias(dst, ba))
    return PairFit(R=R, t=t, bias_a=float(ba), bias_b=float(bb), residual_mm=resid,
                   rms_mm=float(np.sqrt(np.mean(r ** 2)) * 1000.0) if r.size else np.inf,
                   inlier_frames=_to_take(good.sum(), d), frames=int(d.overlap),
                   support=_to_take(src.shape[0], d), swapped=hyp, inliers=inl,
                   twin_ratio=twin, all_frames_mm=float(np.median(np.minimum(m, 10.0))) * 1000.0,
                   sampled=d.overlap > d.frames.size)


def fit_pair(Pa, Pb, va=None, vb=None, mirror=None, *, allow_swap: bool = True,
             bias: bool = True, bias_prior_m: float = 0.0, bias_ridge: float = 1.0,
             bias_a: "float | None" = None, bias_b: "float | None" = None,
             min_joints: int = 6, inlier_m: float = INLIER_M, max_candidates: int = 60,
             max_score_frames: int = 300, iterations: int = 4, init=None,
             max_fit_frames: int = MAX_FIT_FRAMES,
             max_frames: "int | None" = MAX_FRAMES,
             masks_finite: bool = False) -> "PairFit | None":
    """Rigid fit (+ depth biases) of sensor b onto sensor a from corresponding frames.

    Pa, Pb: (T, J, 3) camera-space joints of the same output frames, NaN where missing.
    va, vb: (T, J) bool, joints allowed in the fit (default: the finite ones). mirror (J,):
    the joint set's left/right counterpart of every joint (needed when allow_swap).
    bias_a / bias_b: a number fixes that sensor's bias (None: estimated when ``bias``).
    bias_ridge: the pull towards bias_prior_m per correspondence (docs/method.md, 3).
    init: a previous PairFit (or (R, t)) to refine instead of searching proposals (fast, for
    time-offset searches). max_fit_frames: the refinement fits on at most this many of the
    overlapping frames, evenly spread (MAX_FIT_FRAMES). max_frames: everything is measured
    on at most this many of them, evenly spread, counts scaled to the take (MAX_FRAMES;
    None: every frame). masks_finite: va and vb are given and hold finite joints only (the
    caller checked; a take-long check per pair saved). Returns a PairFit, or None when
    fewer than 3 frames overlap.
    """
    d = _setup(Pa, Pb, va, vb, mirror, allow_swap, min_joints, inlier_m, max_frames,
               masks_finite)
    if d is None:
        return None
    ba = float(bias_prior_m if bias_a is None else bias_a) if bias else 0.0
    bb = float(bias_prior_m if bias_b is None else bias_b) if bias else 0.0
    twin = float("inf")
    if init is None:
        prop = _propose_at(d, ba, bb, max_candidates, max_score_frames)
        if prop is None:
            return None
        R, t, twin = prop
    else:
        R, t = (init.R, init.t) if isinstance(init, PairFit) else init
        if isinstance(init, PairFit) and bias:
            ba = init.bias_a if bias_a is None else bias_a
            bb = init.bias_b if bias_b is None else bias_b
    fit_kw = dict(bias=bias, prior=bias_prior_m, ridge=bias_ridge, fix_a=bias_a,
                  fix_b=bias_b)
    sub = d.sub(max_fit_frames)
    R, t, ba, bb, used, thr = _refine(d if sub is None else sub, R, t, ba, bb, iterations,
                                      fit_kw)
    return _finish(d, R, t, ba, bb, used, twin, d.T,
                   None if sub is None else thr)


def evaluate_pair(fit, Pa, Pb, va=None, vb=None, mirror=None, *, min_joints: int = 6,
                  inlier_m: float = INLIER_M, max_frames: "int | None" = MAX_FRAMES,
                  masks_finite: bool = False) -> dict:
    """How well a given fit (PairFit) explains other corresponding frames (e.g. b shifted in
    time), without refitting: per frame the better label hypothesis. Returns dict(
    residual_mm = median joint distance over agreeing frames, frames = frames with data,
    inlier_frames, score = mean over frames with data of min(frame median, inlier_m) in mm,
    a bounded cost that is lowest where the two streams line up). max_frames: the figures
    are measured on at most this many of the frames with data, evenly spread (MAX_FRAMES;
    None: every frame); ``frames`` is the exact count, ``inlier_frames`` scaled to it.
    masks_finite: as fit_pair's."""
    Pa = np.asarray(Pa, np.float64)
    Pb = np.asarray(Pb, np.float64)
    va, vb = _masks(Pa, Pb, va, vb, masks_finite)
    allow = mirror is not None
    mirror = np.asarray(mirror, int) if allow else None
    cnt = _count(va & vb)
    if allow:
        cnt = np.maximum(cnt, _count(va & vb[:, mirror]))
    frames = np.flatnonzero(cnt >= min_joints)
    if frames.size == 0:
        return dict(residual_mm=np.inf, frames=0, inlier_frames=0, all_frames_mm=np.inf,
                    score=inlier_m * 1000.0)
    overlap = frames.size
    if max_frames is not None:
        frames = _spread(frames, max_frames)
    # the overlapping frames only (every step is per frame: the same numbers); the joints
    # outside M_h are not zeroed: the per-frame medians leave them out
    va, vb = va[frames], vb[frames]
    Pa0 = Pa[frames]
    Pb_h, M_h = _hypotheses(Pa0, Pb[frames], va, vb, mirror, allow)
    Pa_c = unbias(Pa0, fit.bias_a)
    Pb_hc = unbias(Pb_h, fit.bias_b)
    med, _ = _frame_medians(fit.R, fit.t, Pa_c, Pb_hc, M_h, _count(M_h))
    m = med.min(0)
    good = m < inlier_m
    return dict(residual_mm=float(np.median(m[good]) * 1000.0) if good.any() else np.inf,
                frames=int(overlap), inlier_frames=(
                    int(good.sum()) if overlap <= frames.size
                    else int(round(good.sum() * overlap / frames.size))),
                all_frames_mm=float(np.median(m) * 1000.0),
                score=float(np.mean(np.minimum(m, inlier_m)) * 1000.0))
