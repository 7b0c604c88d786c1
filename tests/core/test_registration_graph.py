"""Registration without faces: label hypotheses per frame, depth bias, the sensor graph's
gates (refused, unreachable), loop consistency; on synthetic skeletons with a known rig."""
import numpy as np
import pytest

from fusion.joints import get_joint_set
from fusion.engine import graph as GR
from fusion.engine import pairwise as PW

JS = get_joint_set("kinect_v1")
MIRROR = np.asarray(JS.mirror)


def _rot_y(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _template(rng):
    """A left/right symmetric body (x lateral, y up, z forward) that is not flat: every
    joint gets a forward offset, the same for both sides of a pair."""
    J = len(JS.names)
    p = np.zeros((J, 3))
    for j in range(J):
        m = MIRROR[j]
        if m < j:
            p[j] = p[m] * [-1, 1, 1]
            continue
        p[j] = [0.0 if m == j else rng.uniform(0.1, 0.35), rng.uniform(0.0, 1.7),
                rng.uniform(-0.05, 0.15)]
    return p


def _look_at(pos, target=(0.0, 0.9, 0.0)):
    z = np.asarray(target, float) - pos
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = x, y, z, pos
    return M


def _take(n_sensors=2, T=160, turn=420.0, seed=0, bias=(0.02,), noise=0.008, walk_m=0.0,
          radius=2.5):
    """Skeletons of an actor turning ``turn`` degrees in place (walking up to walk_m about
    the centre) seen by sensors on a ring: camera-space joints (C, T, J, 3), true
    camera_to_world (C, 4, 4), mirrored (C, T) bool (a back view: labels swapped)."""
    rng = np.random.default_rng(seed)
    body = _template(rng)
    yaw = np.linspace(0, turn, T)
    centre = np.stack([walk_m * np.sin(np.linspace(0, 2 * np.pi, T)), np.zeros(T),
                       walk_m * np.sin(np.linspace(0, 4 * np.pi, T))], -1)
    swing = np.sin(np.linspace(0, 12 * np.pi, T))
    # poses differ frame to frame and left from right (an arm and a leg swing)
    world = np.empty((T, len(body), 3))
    for t in range(T):
        b = body.copy()
        b[JS.index["HandLeft"], 2] += 0.3 * swing[t]
        b[JS.index["HandRight"], 2] -= 0.3 * swing[t]
        b[JS.index["FootLeft"], 2] += 0.15 * swing[t]
        world[t] = b @ _rot_y(yaw[t]).T + centre[t]
    fwd = np.stack([np.sin(np.radians(yaw)), np.zeros(T), np.cos(np.radians(yaw))], -1)
    C = n_sensors
    G = np.stack([_look_at(np.array([radius * np.sin(2 * np.pi * c / C) + 0.1 * c, 1.0 + 0.05 * c,
                                     radius * np.cos(2 * np.pi * c / C)])) for c in range(C)])
    P = np.empty((C, T, len(body), 3))
    mirrored = np.zeros((C, T), bool)
    bias = list(bias) * C
    for c in range(C):
        inv = np.linalg.inv(G[c])
        p = world @ inv[:3, :3].T + inv[:3, 3]
        p = p - bias[c] * p / np.linalg.norm(p, axis=-1, keepdims=True)
        p = p + rng.normal(0, noise, p.shape)
        to_sensor = G[c][:3, 3] - centre
        to_sensor[:, 1] = 0
        mirrored[c] = (fwd * to_sensor).sum(-1) < 0
        p[mirrored[c]] = p[mirrored[c]][:, MIRROR]
        P[c] = p
    return P, G, mirrored


def _pose_error(a_from_b, G, a, b):
    true = np.linalg.inv(G[a]) @ G[b]
    d = np.linalg.inv(true) @ a_from_b
    ang = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
    return ang, np.linalg.norm(a_from_b[:3, 3] - true[:3, 3]) * 1000


def test_label_hypotheses_decided_per_frame_on_a_front_back_rig():
    # front/back: one of the two sensors always sees the back, so every frame of the pair
    # has one skeleton mirrored. The consensus finds the one transform that holds.
    P, G, mir = _take(2, bias=(0.0,))
    f = PW.fit_pair(P[0], P[1], mirror=MIRROR, bias=False)
    ang, mm = _pose_error(f.a_from_b, G, 0, 1)
    assert ang < 0.5 and mm < 20
    assert f.inlier_fraction > 0.95
    truth = (mir[0] ^ mir[1]).astype(int)
    used = f.swapped >= 0
    assert (f.swapped[used] == truth[used]).mean() > 0.97
    # with the reported labels only, no single transform explains the take
    g = PW.fit_pair(P[0], P[1], mirror=MIRROR, bias=False, allow_swap=False)
    assert g.inlier_fraction < 0.7 or _pose_error(g.a_from_b, G, 0, 1)[0] > 5


def test_graph_registers_back_only_sensor_and_refuses_without_swap():
    P, G, _ = _take(2, bias=(0.0,))
    ok = np.isfinite(P).all(-1)
    g = GR.register_graph(P, ok, MIRROR, ["front", "back"], bias=False)
    assert g.state == ["reference", "registered"]
    ang, mm = _pose_error(np.linalg.inv(g.world_from_camera[0]) @ g.world_from_camera[1],
                          G, 0, 1)
    assert ang < 0.5 and mm < 20
    h = GR.register_graph(P, ok, MIRROR, ["front", "back"], bias=False, allow_swap=False)
    assert h.state[1] in ("refused", "unreachable")
    assert any("back" in w and ("refused" in w or "cannot be registered" in w)
               for w in h.warnings)


def test_bias_recovery_where_the_rays_vary():
    # the actor walks about the room, so each sensor's rays change direction: each bias is
    # identifiable on its own (a weak ridge lets the data speak)
    P, G, _ = _take(2, T=200, bias=(0.035, 0.01), noise=0.003, walk_m=0.9, seed=2)
    f = PW.fit_pair(P[0], P[1], mirror=MIRROR, bias_prior_m=0.0, bias_ridge=1e-4)
    assert f.bias_a == pytest.approx(0.035, abs=0.006)
    assert f.bias_b == pytest.approx(0.01, abs=0.006)
    g = PW.fit_pair(P[0], P[1], mirror=MIRROR, bias=False)
    assert _pose_error(f.a_from_b, G, 0, 1)[1] < 0.5 * _pose_error(g.a_from_b, G, 0, 1)[1]
    corrected = PW.unbias(P[0, 0], f.bias_a)
    assert np.allclose(np.linalg.norm(corrected, axis=-1) - np.linalg.norm(P[0, 0], axis=-1),
                       f.bias_a)


def test_bias_prior_holds_what_the_data_cannot_tell():
    # in place, two opposite sensors: the sum of their biases is a shift along the line
    # between them, which the translation absorbs; the ridge keeps it at the prior
    P, G, _ = _take(2, bias=(0.02,), noise=0.008, seed=4)
    f = PW.fit_pair(P[0], P[1], mirror=MIRROR, bias_prior_m=0.02, bias_ridge=0.1)
    assert f.bias_a + f.bias_b == pytest.approx(0.04, abs=0.01)
    assert _pose_error(f.a_from_b, G, 0, 1)[1] < 30


def test_time_shifted_sensor_is_refused_and_named():
    P, G, _ = _take(3, T=200, seed=5, walk_m=0.6)
    P[2] = np.roll(P[2], 45, axis=0)              # its clock is 1.5 s off: another pose
    g = GR.register_graph(P, np.isfinite(P).all(-1), MIRROR, ["a", "b", "c"])
    assert g.state[:2] == ["reference", "registered"]
    assert g.state[2] == "refused"
    assert not np.isfinite(g.world_from_camera[2]).any()
    assert "disagree" in g.reason[2]
    w = [w for w in g.warnings if w.startswith("c:")]
    assert len(w) == 1 and "refused" in w[0] and "disagree" in w[0] and "Try" in w[0]


def test_sensor_without_overlap_is_unreachable():
    P, G, _ = _take(3, T=120, seed=6)
    P[2, :] = np.nan
    P[2, :3] = P[0, :3]                           # three frames only: too few to fit
    g = GR.register_graph(P, np.isfinite(P).all(-1), MIRROR, ["a", "b", "c"])
    assert g.state[2] in ("unreachable", "refused")
    assert g.state[:2] == ["reference", "registered"]


def test_loops_agree_on_a_ring_and_a_bad_link_is_caught(monkeypatch):
    P, G, _ = _take(4, T=160, seed=7)
    ok = np.isfinite(P).all(-1)
    g = GR.register_graph(P, ok, MIRROR)
    assert all(s in ("reference", "registered") for s in g.state)
    assert g.loops and all(l[4] for l in g.loops)
    for a in range(4):
        for b in range(a + 1, 4):
            rel = np.linalg.inv(g.world_from_camera[a]) @ g.world_from_camera[b]
            ang, mm = _pose_error(rel, G, a, b)
            assert ang < 1.0 and mm < 40
    # one link turned by 8 degrees (as a wrong fit would be) and strongly supported: every
    # loop through it fails, every other link is in a good loop too: that link is dropped,
    # and the sensor is placed through the others
    real = PW.fit_pair

    def bent(Pa, Pb, *a, **k):
        f = real(Pa, Pb, *a, **k)
        if f is not None and np.shares_memory(Pb, P[3]) and np.shares_memory(Pa, P[0]):
            f.R = _rot_y(8.0) @ f.R
            f.support *= 10
        return f
    monkeypatch.setattr(PW, "fit_pair", bent)
    h = GR.register_graph(P, ok, MIRROR, bias=False)
    assert "disagrees with the chains" in h.links[(0, 3)]
    assert all(s in ("reference", "registered") for s in h.state)
    rel = np.linalg.inv(h.world_from_camera[0]) @ h.world_from_camera[3]
    assert _pose_error(rel, G, 0, 3)[0] < 1.0
    assert all(l[4] for l in h.loops)


def test_pair_residuals_are_honest():
    P, G, _ = _take(2, bias=(0.0,), noise=0.005)
    W = np.stack([np.eye(4), np.linalg.inv(G[0]) @ G[1]])
    good = GR.pair_residuals(P, np.isfinite(P).all(-1), W, MIRROR)[(0, 1)]
    assert good < 15
    W[1, :3, 3] += [0.2, 0, 0]
    assert GR.pair_residuals(P, np.isfinite(P).all(-1), W, MIRROR)[(0, 1)] > 150


def test_evaluate_pair_finds_the_time_offset():
    # the score a time-offset search minimises is lowest at the true shift
    P, G, _ = _take(2, T=200, seed=8, walk_m=0.5)
    f = PW.fit_pair(P[0], P[1], mirror=MIRROR)
    scores = {s: PW.evaluate_pair(f, P[0][10:-10], np.roll(P[1], s, axis=0)[10:-10],
                                  mirror=MIRROR)["score"] for s in range(-5, 6)}
    assert min(scores, key=scores.get) == 0


def test_per_frame_mode_uses_back_views_and_stays_near_the_take_pose():
    # the paper's per-frame registration, made robust: a front/back pair has one mirrored
    # skeleton in every frame; with the swapped hypothesis every frame gives a pose, and the
    # running median of the corrections keeps the poses near the take-level one
    from fusion.engine import registration as G
    P, G_true, _ = _take(2, T=120, bias=(0.0,), seed=9)
    ok = np.isfinite(P).all(-1)
    W = np.stack([np.eye(4), np.linalg.inv(G_true[0]) @ G_true[1]])

    def spread(Wt):
        dev = np.linalg.norm(Wt[1, :, :3, 3] - W[1, :3, 3], axis=-1)
        ang = G.rotation_angle_deg(np.einsum("tba,bd->tad", Wt[1, :, :3, :3], W[1, :3, :3]))
        return (dev > 1e-9).sum(), np.percentile(dev, 95), ang.max()

    n_raw, p95_raw, _ = spread(G.per_frame(P, ok, W, 6, 0, 0.03, mirror=MIRROR))
    n, p95, ang = spread(G.per_frame(P, ok, W, 6, 0, 0.03, mirror=MIRROR, smooth_frames=15))
    assert n_raw == n == 120
    assert p95 < 0.5 * p95_raw and p95 < 0.03 and ang < 1.5
