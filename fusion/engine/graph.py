"""The sensor graph: every pair fitted, links gated, chained to one reference, loops checked.

Plain arrays in and out. ``register_graph`` fits every pair of sensors with
:func:`fusion.engine.pairwise.fit_pair`, keeps the links that pass the gates (residual,
inlier frames, inlier fraction, a clear decision between the label hypotheses), pools each
sensor's depth bias over its links and refits with it fixed, chains the sensors to the
reference along a maximum-support spanning tree, and checks every loop the other links close.
A sensor is

- ``reference``: its camera space is the world;
- ``registered``: reached from the reference through links that passed every gate;
- ``refused``: it overlaps other sensors but no link to the registered ones passed the gates
  (or two independent chains put it in different places): excluded from fusion;
- ``unreachable``: it never shares enough joints of a frame with a registered sensor.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..rigid import finite3, pose_inverse
from . import pairwise as PW
from ..parallel import thread_map

STATES = ("reference", "registered", "refused", "unreachable")
# two sensors closer than this, looking the same way, are one stream copied twice
SAME_PLACE_M = 0.15
SAME_PLACE_DEG = 5.0


@dataclass(frozen=True)
class GraphGates:
    max_residual_mm: float = 100.0   # median joint distance over all overlapping frames
    min_inlier_frames: int = 10      # frames agreeing with the link
    min_inlier_fraction: float = 0.5  # ... of the frames the two sensors share
    min_twin_ratio: float = 1.03     # mirrored-twin cost / ours: below, the labels are a coin toss
    loop_max_deg: float = 3.0        # independent chains must agree this well ...
    loop_max_mm: float = 100.0       # ... on the relative pose


@dataclass
class GraphResult:
    world_from_camera: np.ndarray    # (C, 4, 4), NaN where not registered
    bias_m: np.ndarray               # (C,) depth bias along the rays (0 where unknown)
    state: list                      # per sensor, one of STATES
    reason: list                     # per sensor: why refused / unreachable ("" otherwise)
    residual_mm: np.ndarray          # (C,) of the link that placed it (NaN: none)
    inlier_frames: np.ndarray        # (C,) of that link (0: none)
    parent: np.ndarray               # (C,) the sensor it was chained from (-1: none)
    reference: int
    pairs: dict = field(default_factory=dict)     # (a, b) a < b -> PairFit (all fitted pairs)
    links: dict = field(default_factory=dict)     # (a, b) -> "ok" | why rejected
    loops: list = field(default_factory=list)     # (a, b, rot_deg, trans_mm, ok)
    warnings: list = field(default_factory=list)

    @property
    def registered(self) -> np.ndarray:
        return np.array([s in ("reference", "registered") for s in self.state])


def _rot_deg(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _link_ok(fit, gates: GraphGates) -> str:
    if fit is None:
        return "too few frames in common"
    if fit.all_frames_mm < 0.5 and fit.inlier_fraction > 0.9:
        # two real sensors never agree to half a millimetre: one stream copied into both
        return "the two carry the same stream (identical skeletons): a copying mistake"
    if (np.linalg.norm(fit.t) < SAME_PLACE_M and _rot_deg(fit.R) < SAME_PLACE_DEG
            and fit.inlier_fraction > 0.5):
        # two sensors cannot sit in one place looking the same way: the same stream again,
        # perhaps shifted in time (the fit then finds the identity plus the motion's drift)
        return ("the two carry the same stream, perhaps shifted in time (the fit puts them "
                f"{1000 * np.linalg.norm(fit.t):.0f} mm and {_rot_deg(fit.R):.1f} degrees "
                "apart): a copying mistake")
    if not fit.all_frames_mm <= gates.max_residual_mm:
        over = (f"a spread sample of {PW.MAX_FRAMES} of {fit.frames}" if fit.sampled
                else f"{fit.frames}")
        return (f"the sensors disagree by {fit.all_frames_mm:.0f} mm (median over "
                f"{over} shared frames; at most {gates.max_residual_mm:.0f})")
    if fit.inlier_frames < gates.min_inlier_frames:
        return (f"only {fit.inlier_frames} frames agree (at least "
                f"{gates.min_inlier_frames})")
    if fit.inlier_fraction < gates.min_inlier_fraction:
        return (f"only {100 * fit.inlier_fraction:.0f} % of {fit.frames} shared frames agree "
                f"(at least {100 * gates.min_inlier_fraction:.0f} %)")
    if fit.twin_ratio < gates.min_twin_ratio:
        return (f"a mirrored-twin pose fits almost as well (cost ratio {fit.twin_ratio:.3f}): "
                "the left/right labels cannot be told apart")
    return "ok"


def register_graph(P, usable, mirror, names=None, reference: int = 0, *,
                   gates: GraphGates = GraphGates(), allow_swap: bool = True,
                   bias: bool = True, bias_prior_m: float = 0.02, bias_ridge: float = 0.1,
                   min_joints: int = 6, inlier_m: float = PW.INLIER_M,
                   fixed_bias=None, finite=None) -> GraphResult:
    """Register C sensors. P (C, T, J, 3) camera-space joints on one timeline (NaN where
    missing); usable (C, T, J) joints allowed in the fits; mirror (J,) left/right
    counterparts; reference: preferred world sensor (another is taken when it cannot be
    registered with anyone: the one with the most link support). fixed_bias: optional (C,)
    biases (NaN: estimate). finite: finite3(P) if the caller knows it (the same booleans)."""
    P = np.asarray(P, np.float64)
    C = P.shape[0]
    names = list(names) if names is not None else [f"sensor{c + 1}" for c in range(C)]
    usable = np.asarray(usable, bool) & (finite3(P) if finite is None else finite)
    fixed = (np.full(C, np.nan) if fixed_bias is None else np.asarray(fixed_bias, float))
    kw = dict(mirror=mirror, allow_swap=allow_swap, bias=bias, bias_prior_m=bias_prior_m,
              bias_ridge=bias_ridge, min_joints=min_joints, inlier_m=inlier_m,
              max_frames=PW.MAX_FRAMES,     # read here: a test or bench sets None for all
              masks_finite=True)            # usable is finite-checked above
    pairs, links = _fit_links(P, usable, fixed, kw, gates)
    bias_m = np.where(np.isfinite(fixed), fixed, bias_prior_m if bias else 0.0)
    if bias:
        bias_m = _pool_biases(P, usable, fixed, bias_m, pairs, links, kw, gates)

    def link(a, b):
        """(a_from_b 4x4, fit) for an accepted link, either direction."""
        if (a, b) in pairs:
            return pairs[(a, b)].a_from_b, pairs[(a, b)]
        f = pairs[(b, a)]
        return pose_inverse(f.a_from_b), f

    ok = {k for k, v in links.items() if v == "ok"}
    warnings = []
    _vote_triangles(ok, pairs, links, link, gates, names, warnings)
    support = np.zeros(C)
    for a, b in ok:
        support[a] += pairs[(a, b)].support
        support[b] += pairs[(a, b)].support
    ref = int(reference)
    if not any(ref in k for k in ok) and support.any():
        ref = int(np.argmax(support))
        warnings.append(f"{names[reference]} cannot be registered with any other sensor; "
                        f"the world frame is {names[ref]}'s camera space")
    # a copy of another sensor's stream is never a second view, even where it links fine
    # to a third sensor (it would then count twice in the fusion)
    refused = {b: f"it carries the same stream as {names[a]}"
               for (a, b), v in sorted(links.items()) if "same stream" in v and b != ref}
    while True:
        W, parent, depth = _tree(C, ref, ok, pairs, link, refused)
        loops, bad = _check_loops(W, parent, depth, ok, pairs, link, gates, refused)
        if bad is None:
            break
        refused[bad[0]] = bad[1]
    state, reason, residual, inl = _states(C, ref, W, parent, ok, pairs, links, link, refused,
                                           names)
    bias_out = np.where([s in ("reference", "registered") for s in state], bias_m, 0.0)
    warnings += _warnings(state, reason, links, names)
    return GraphResult(world_from_camera=W, bias_m=bias_out, state=state, reason=reason,
                       residual_mm=residual, inlier_frames=inl, parent=parent, reference=ref,
                       pairs=pairs, links=links, loops=loops, warnings=warnings)


def _fit_links(P, usable, fixed, kw, gates):
    """Every pair with data fitted and gated: ({(a, b): PairFit}, {(a, b): "ok" | why})."""
    C = P.shape[0]
    fb = lambda c: None if not np.isfinite(fixed[c]) else float(fixed[c])
    jobs = [(a, b) for a in range(C) for b in range(a + 1, C)
            if usable[a].any() and usable[b].any()]
    fits = thread_map(lambda ab: PW.fit_pair(P[ab[0]], P[ab[1]], usable[ab[0]], usable[ab[1]],
                                           bias_a=fb(ab[0]), bias_b=fb(ab[1]), **kw), jobs)
    pairs, links = {}, {}
    for (a, b), f in zip(jobs, fits):                # the pairs fitted side by side
        if f is not None:
            pairs[(a, b)] = f
            links[(a, b)] = _link_ok(f, gates)
    return pairs, links


def _pool_biases(P, usable, fixed, bias_m, pairs, links, kw, gates):
    """One bias per sensor: the support-weighted mean of its accepted links' estimates;
    then every accepted link is refitted with the biases fixed, so all links agree on them
    (pairs and links are updated in place). Returns the biases (C,)."""
    bias_m = bias_m.copy()
    for c in range(len(bias_m)):
        if np.isfinite(fixed[c]):
            continue
        est, w = [], []
        for (a, b), f in pairs.items():
            if links[(a, b)] == "ok" and c in (a, b):
                est.append(f.bias_a if c == a else f.bias_b)
                w.append(f.support)
        if w:
            bias_m[c] = float(np.average(est, weights=w))
    for (a, b), f in list(pairs.items()):
        if links[(a, b)] != "ok":
            continue
        if abs(f.bias_a - bias_m[a]) < 0.002 and abs(f.bias_b - bias_m[b]) < 0.002:
            continue                      # a refit would move it by well under a millimetre
        g = PW.fit_pair(P[a], P[b], usable[a], usable[b], init=f, iterations=2, **dict(
            kw, bias_a=float(bias_m[a]), bias_b=float(bias_m[b])))
        if g is not None:
            g.twin_ratio = f.twin_ratio
            pairs[(a, b)] = g
            links[(a, b)] = _link_ok(g, gates)
    return bias_m


def _states(C, ref, W, parent, ok, pairs, links, link, refused, names):
    """Per sensor: state, reason, residual (mm) and inlier frames of the link that placed it
    (for a refused sensor: of its best link to a registered one)."""
    state, reason = [], []
    residual = np.full(C, np.nan)
    inl = np.zeros(C, int)
    other = lambda k, c: k[0] if k[1] == c else k[1]
    for c in range(C):
        fit = None
        if c == ref:
            st, why = "reference", ""
            fits = [pairs[k] for k in ok if c in k]
            fit = max(fits, key=lambda f: f.support) if fits else None
        elif np.isfinite(W[c]).all():
            st, why = "registered", ""
            fit = link(parent[c], c)[1]
        elif c in refused:
            st, why = "refused", refused[c]
        else:
            tried = [(k, links[k]) for k in links if c in k]
            reg = [(k, v) for k, v in tried if np.isfinite(W[other(k, c)]).all()]
            if not tried:
                st, why = "unreachable", "it never shares enough joints of a frame with another sensor"
            elif not reg:
                st = "unreachable"
                why = ("no link to a registered sensor passed the gates: "
                       + "; ".join(f"with {names[other(k, c)]}: {v}" for k, v in tried))
            else:
                # the best link it has to a registered sensor says why it failed
                k, v = max(reg, key=lambda kv: pairs[kv[0]].inlier_frames)
                st, why = "refused", f"with {names[other(k, c)]}: {v}"
                fit = pairs[k]
        state.append(st)
        reason.append(why)
        if fit is not None:
            residual[c], inl[c] = fit.all_frames_mm, fit.inlier_frames
    return state, reason, residual, inl


def _hint(reason: str, name: str) -> str:
    """What to try for a refused sensor, by why it was refused."""
    if "same stream" in reason:
        return "remove the copy from the take (or give the camera its own recording)"
    if "twin" in reason:
        return ("a take where the actor turns or walks about (then the left/right labels "
                "can be told apart), or the take's extrinsics")
    if "disagree" in reason or "agree" in reason:
        return (f"check that {name}'s stream shows the same actor at the same time (its "
                f"time offset: --time-offset {name}=SECONDS; the tracked body), or register "
                "it with the take's extrinsics")
    if "chains" in reason or "loop" in reason:
        return ("fuse without the sensors of that loop one at a time (--sensors) to find "
                "the odd one, or give the take's extrinsics")
    return "register it with the take's extrinsics"


def _warnings(state, reason, links, names):
    out = []
    for a, b in sorted(k for k, v in links.items() if "same stream" in v):
        out.append(f"{names[a]} and {names[b]} carry the same stream (a copying mistake): "
                   f"{names[b]} is not used as a second view")
    for c, st in enumerate(state):
        if st == "refused":
            out.append(f"{names[c]}: refused, not used in the fusion ({reason[c]}). Try: "
                       f"{_hint(reason[c], names[c])}")
        elif st == "unreachable":
            out.append(f"{names[c]}: cannot be registered ({reason[c]}): its data is unused")
    return out


def _vote_triangles(ok, pairs, links, link, gates, names, warnings):
    """Every three sensors linked to each other make a loop: a -> b -> c -> a must be the
    identity. A link that is in bad triangles and in no good one disagrees with the chains
    through the other sensors: it is dropped (the worst first, then the votes are counted
    again). Where the votes cannot tell (one triangle, every link in it equally bad), the
    least supported link of the triangle goes and a warning says so."""
    def key(a, b):
        return (a, b) if a < b else (b, a)
    while True:
        nodes = sorted({x for k in ok for x in k})
        good = {k: 0 for k in ok}
        bad = {k: 0 for k in ok}
        worst_tri = None
        for i, a in enumerate(nodes):
            for j, b in enumerate(nodes[i + 1:], i + 1):
                for c in nodes[j + 1:]:
                    ks = [key(a, b), key(b, c), key(a, c)]
                    if not all(k in ok for k in ks):
                        continue
                    M = link(a, b)[0] @ link(b, c)[0] @ link(c, a)[0]
                    r, t = _rot_deg(M[:3, :3]), float(np.linalg.norm(M[:3, 3]) * 1000)
                    fine = r <= gates.loop_max_deg and t <= gates.loop_max_mm
                    for k in ks:
                        (good if fine else bad)[k] += 1
                    if not fine and worst_tri is None:
                        worst_tri = (ks, r, t)
        if worst_tri is None:
            return
        cands = [k for k in ok if bad[k] and not good[k]]
        if cands:
            k = max(cands, key=lambda k: (bad[k], -pairs[k].support))
            why = (f"it disagrees with the chains through the other sensors ({bad[k]} "
                   "inconsistent loops, none consistent)")
        else:
            ks, r, t = worst_tri
            k = min(ks, key=lambda k: pairs[k].support)
            why = (f"a loop of three sensors does not close ({r:.1f} degrees, {t:.0f} mm) "
                   "and this is its least supported link")
            warnings.append(f"registration: the loop {', '.join(names[x] for x in sorted(set(sum(map(list, ks), []))))} "
                            f"does not close ({r:.1f} degrees, {t:.0f} mm); the link "
                            f"{names[k[0]]}-{names[k[1]]} (least supported) is not used")
        links[k] = why
        ok.discard(k)


def _tree(C, ref, ok, pairs, link, refused):
    """Prim's maximum-support spanning tree from the reference over the accepted links
    (refused sensors left out): each sensor is placed through the best-supported link that
    reaches it, so a link fitted on a handful of frames loses to solid ones."""
    W = np.full((C, 4, 4), np.nan)
    parent = np.full(C, -1)
    depth = np.zeros(C, int)
    W[ref] = np.eye(4)
    done = {ref}
    while True:
        best = None
        for a, b in ok:
            for u, v in ((a, b), (b, a)):
                if u in done and v not in done and v not in refused:
                    s = pairs[(a, b)].support
                    if best is None or s > best[0]:
                        best = (s, u, v)
        if best is None:
            break
        _, u, v = best
        T, _ = link(u, v)
        W[v] = W[u] @ T
        parent[v] = u
        depth[v] = depth[u] + 1
        done.add(v)
    return W, parent, depth


def _check_loops(W, parent, depth, ok, pairs, link, gates, refused):
    """Every accepted link outside the tree closes a loop: the two chains must agree. A
    link that disagrees is the loop's weakest (the tree keeps the best-supported links);
    when it is still well supported (at least half the support of the weakest tree link
    of the loop), the two chains are independent evidence that disagree, and the sensor of
    the loop deepest in the tree (the longest chain) is refused; else the weak link is only
    noted. Returns (loops, (sensor, reason) or None)."""
    loops = []
    for a, b in sorted(ok):
        if parent[b] == a or parent[a] == b:
            continue
        if not (np.isfinite(W[a]).all() and np.isfinite(W[b]).all()):
            continue
        T, f = link(a, b)
        d = pose_inverse(W[a] @ T) @ W[b]
        r, tmm = _rot_deg(d[:3, :3]), float(np.linalg.norm(d[:3, 3]) * 1000)
        good = r <= gates.loop_max_deg and tmm <= gates.loop_max_mm
        loops.append((a, b, r, tmm, good))
        if good:
            continue
        # the tree path a .. b
        pa, pb = [a], [b]
        while pa[-1] != -1:
            pa.append(parent[pa[-1]])
        while pb[-1] != -1:
            pb.append(parent[pb[-1]])
        common = next(x for x in pa if x in pb)
        cyc = pa[:pa.index(common) + 1] + pb[:pb.index(common)][::-1]
        tree_support = min(link(cyc[i], cyc[i + 1])[1].support for i in range(len(cyc) - 1))
        if f.support >= 0.5 * tree_support:
            worst = max((c for c in cyc if parent[c] != -1), key=lambda c: depth[c])
            return loops, (worst, f"two independent chains place it {r:.1f} degrees and "
                                  f"{tmm:.0f} mm apart (loop through "
                                  f"{len(cyc)} sensors)")
    return loops, None


class _Rel:
    """The relative pose of two registered sensors, as evaluate_pair wants it (positions
    already bias-corrected, so no bias here)."""
    bias_a = bias_b = 0.0

    def __init__(self, M):
        self.R, self.t = M[:3, :3], M[:3, 3]


def pair_residuals(P, usable, W, mirror, min_joints: int = 6, finite=None) -> dict:
    """(a, b) -> median over every frame the two share (>= min_joints joints) of the frame's
    median joint distance in the world, the better label hypothesis per frame when mirror
    is given: the registration's honest disagreement, no inlier selection. P bias-corrected;
    W (C, 4, 4) world_from_camera (every entry finite). On a long take the median is over a
    spread sample of at most pairwise.MAX_FRAMES of the shared frames, like the fits'.
    finite: finite3(P) if the caller knows it (the same booleans)."""
    C = P.shape[0]
    jobs = [(a, b) for a in range(C) for b in range(a + 1, C)
            if usable[a].any() and usable[b].any()]
    # each sensor's finite joints once, not once per pair it is in
    live = sorted({c for ab in jobs for c in ab})
    ok = dict(zip(live, thread_map(lambda c: np.asarray(usable[c], bool) & (
        finite3(P[c]) if finite is None else finite[c]), live)))

    def one(ab):
        a, b = ab
        return PW.evaluate_pair(_Rel(pose_inverse(W[a]) @ W[b]), P[a], P[b], ok[a],
                                ok[b], mirror, min_joints=min_joints,
                                max_frames=PW.MAX_FRAMES, masks_finite=True)
    return {ab: e["all_frames_mm"] for ab, e in zip(jobs, thread_map(one, jobs)) if e["frames"]}
