"""Unit tests of the robust method's stages, each on synthetic arrays."""
import numpy as np
import pytest

from fusion.result import SOURCE_BLEND, SOURCE_NONE
from fusion.engine.robust import orientation, relabel, crossfade, robust_average, sensor_weights
from fusion.engine.robust.resample import resample
from fusion.cleanup import filters as FL
from fusion.cleanup import gaps as G
from fusion.cleanup import bones as B
from fusion.cleanup import feet as FT
from fusion.cleanup import quality as Q
from tests.core.standing_pose import BASE, JS


def _yaw(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def walking_turn(T=120, turn=2 * np.pi, speed=0.8):
    """(T, J, 3): the pose turning by `turn` over the take while walking forward."""
    out = np.empty((T, len(JS), 3))
    pos = np.zeros(3)
    for t in range(T):
        R = _yaw(turn * t / T)
        fwd = R @ np.array([0, 0, 1.0])
        pos = pos + fwd * speed / 30
        out[t] = BASE @ R.T + pos
    return out


# ------------------------------------------------------------------ orientation / relabel

def test_relabel_on_a_mirrored_stream_recovers_the_labels():
    truth = walking_turn()
    T = truth.shape[0]
    mi = np.array(JS.mirror)
    # sensor 0 at +z far away, sensor 1 at -z: whoever the actor turns away from mirrors
    centres = np.array([[0, 1, 5.0], [0, 1, -5.0]])
    P = np.repeat(truth[None], 2, axis=0).copy()
    true_mirror = np.zeros((2, T), bool)
    rng = np.random.default_rng(0)
    for c in range(2):
        for t in range(T):
            front = _yaw(2 * np.pi * t / T) @ np.array([0, 0, 1.0])
            view = centres[c] - truth[t, 0]
            if front @ view < 0:
                true_mirror[c, t] = True
                P[c, t] = truth[t][mi]
    P += rng.normal(0, 0.01, P.shape)
    valid = np.ones(P.shape[:3], bool)
    o = orientation(P, valid, JS, fps=30)
    assert true_mirror.any() and (~true_mirror).any()
    assert (o["mirrored"] == true_mirror).mean() > 0.97
    fixed = relabel(P, o["mirrored"], mi)
    err = np.linalg.norm(fixed - truth[None], axis=-1).mean()
    assert err < 0.03                     # every view now labelled right
    assert np.linalg.norm(P - truth[None], axis=-1).mean() > 0.05


def test_orientation_needs_no_labels_single_sensor_facing_away():
    # one sensor the actor walks away from the whole take: every frame is mirrored
    truth = walking_turn(turn=0.0)
    P = truth[None][:, :, np.array(JS.mirror)]
    o = orientation(P, np.ones(P.shape[:3], bool), JS, fps=30)
    assert o["mirrored"].all()
    assert o["front"][:, 2].mean() > 0.9          # the actor faces +z (walks forward)


def test_a_fast_spin_the_torso_line_lost_does_not_flip_the_front():
    # walking forward, a 140-degree spin in 8 frames (525 deg/s) during which no sensor
    # sees the shoulders and hips: the line is picked up again 40 degrees from where it
    # was lost, the wrong way round. The stretches before and after are each sure of their
    # own sign (feet, knees, walking forward), so they are signed apart.
    T, a, b = 96, 40, 48
    yaw = np.where(np.arange(T) < a, 0.0,
                   np.where(np.arange(T) < b, (np.arange(T) - a + 1) / (b - a) * 140.0, 140.0))
    yaw = np.radians(yaw)
    truth = np.empty((T, len(JS), 3))
    pos = np.zeros(3)
    for t in range(T):
        R = _yaw(yaw[t])
        pos = pos + R @ np.array([0, 0, 1.0]) * 0.8 / 30
        truth[t] = BASE @ R.T + pos
    mi = np.array(JS.mirror)
    centres = np.array([[0, 1, 5.0], [0, 1, -5.0]])
    P = np.repeat(truth[None], 2, axis=0).copy()
    true_mirror = np.zeros((2, T), bool)
    for c in range(2):
        for t in range(T):
            if (_yaw(yaw[t]) @ np.array([0, 0, 1.0])) @ (centres[c] - truth[t, 0]) < 0:
                true_mirror[c, t] = True
                P[c, t] = truth[t][mi]
    P += np.random.default_rng(4).normal(0, 0.01, P.shape)
    valid = np.ones(P.shape[:3], bool)
    torso = [JS.named(n) for n in ("shoulder_l", "shoulder_r", "hip_l", "hip_r")]
    P[:, a:b, torso] = np.nan
    valid[:, a:b, torso] = False
    o = orientation(P, valid, JS, fps=30)
    front = np.stack([np.sin(yaw), np.zeros(T), np.cos(yaw)], axis=1)
    outside = np.r_[0:a, b + 3:T]
    assert ((o["front"][outside] * front[outside]).sum(1) > 0.5).mean() > 0.95
    assert (o["mirrored"][:, outside] == true_mirror[:, outside]).mean() > 0.95
    assert len(o["segments"]) == 2 and o["segments"][1]["flipped"]
    assert not o["segments"][0]["flipped"]


def test_a_torso_line_swinging_round_on_guessed_joints_does_not_flip_the_front():
    # walking forward, facing +z; for half a second every sensor's hips and shoulders are
    # guesses that swing round the spine by 180 degrees (a smooth turn the tracking
    # follows); after it the line is the true one again, which the tracking took up the
    # wrong way round. The turn is too fast for a walk, and the stretches either side are
    # each sure of their own sign, so they are signed apart.
    T, a, b = 100, 40, 55
    truth = walking_turn(T, turn=0.0)
    mi = np.array(JS.mirror)
    P = np.repeat(truth[None], 2, axis=0).copy()
    P[1] = truth[:, mi]                        # sensor 1 behind the actor: mirrored
    torso = [JS.named(n) for n in ("shoulder_l", "shoulder_r", "hip_l", "hip_r")]
    root = JS.named("root")
    for t in range(a, b):
        R = _yaw(np.pi * (t - a + 1) / (b - a))
        for c in range(2):
            centre = P[c, t, root]
            P[c, t, torso] = (P[c, t, torso] - centre) @ R.T + centre
    P += np.random.default_rng(6).normal(0, 0.01, P.shape)
    o = orientation(P, np.ones(P.shape[:3], bool), JS, fps=30)
    outside = np.r_[0:a, b + 3:T]
    assert (o["front"][outside, 2] > 0.5).mean() > 0.95
    assert (~o["mirrored"][0, outside]).mean() > 0.95 and o["mirrored"][1, outside].mean() > 0.95
    assert any(s["flipped"] for s in o["segments"])


# ------------------------------------------------------------------ weighted fusion

def test_weighted_fusion_rejects_an_outlier_sensor():
    rng = np.random.default_rng(1)
    T = 50
    truth = np.repeat(BASE[None], T, axis=0)
    P = np.repeat(truth[None], 4, axis=0) + rng.normal(0, 0.005, (4, T, len(JS), 3))
    P[3, :, 6] += np.array([0.4, 0, 0])           # sensor 3's left wrist is 40 cm off
    w = np.ones(P.shape[:3])
    pos, src, dis, share = robust_average(P, w)
    assert np.linalg.norm(pos[:, 6] - truth[:, 6], axis=-1).max() < 0.015
    assert share[3, :, 6].max() == 0.0            # rejected
    assert (src == SOURCE_BLEND).all()
    plain = P.mean(axis=0)
    assert np.linalg.norm(plain[:, 6] - truth[:, 6], axis=-1).mean() > 0.08


def test_weighted_fusion_lone_sensor_and_none():
    P = np.full((2, 3, len(JS), 3), np.nan)
    P[0, 0] = BASE
    w = np.ones(P.shape[:3])
    pos, src, dis, share = robust_average(P, w)
    assert np.allclose(pos[0], BASE)
    assert (src[0] == 0).all() and (src[1:] == SOURCE_NONE).all()
    assert np.isnan(pos[1:]).all()


def test_sensor_weights_order():
    one = np.ones((1, 1, 1))
    w_tracked = sensor_weights(one, one, one, one)
    w_inferred = sensor_weights(0.5 * one, one, one, one)
    w_occl = sensor_weights(one, 0 * one, one, one)
    w_mirr = sensor_weights(one, one, one, one, mirrored=np.ones((1, 1), bool))
    w_reg = sensor_weights(one, one, one, one, registration_mm=np.array([100.0]))
    assert w_tracked > w_inferred and w_tracked > w_occl and w_tracked > w_mirr > 0
    assert w_tracked > w_reg > 0
    assert sensor_weights(np.full((1, 1, 1), np.nan), one, one, one) == 0


def test_crossfade_keeps_the_fused_joint_continuous():
    # sensor 1 is 10 cm from sensor 0 and drops out at frame 50: without the fade the fused
    # joint jumps by 5 cm there, with it the largest step is a fraction of that
    T = 100
    P = np.zeros((2, T, 1, 3))
    P[1, :, 0, 0] = 0.1
    P[1, 50:] = np.nan
    w = np.where(np.isfinite(P).all(-1), 1.0, 0.0)
    raw, *_ = robust_average(P, w, scale_m=1.0, reject_m=1.0)
    faded, *_ = robust_average(P, crossfade(w, 5), scale_m=1.0, reject_m=1.0)
    step = lambda p: np.abs(np.diff(p[:, 0, 0])).max()      # noqa: E731
    assert step(raw) == pytest.approx(0.05, abs=1e-4)
    assert step(faded) < 0.3 * step(raw)
    assert np.allclose(faded[:40, 0, 0], 0.05, atol=1e-4) and np.allclose(faded[50:, 0, 0], 0.0)
    # the ramp is symmetric (no lag): it rises after a gap as it falls before one
    w2 = np.ones((2, 21, 1))
    w2[0, 10] = 0
    r = crossfade(w2, 3)[0, :, 0]
    assert np.allclose(r[:10], r[20:10:-1]) and r[9] < 0.5 and r[0] == 1


def test_crossfade_does_not_fade_in_over_a_poor_estimate():
    # sensor 0 (sure) starts at frame 10; before it only a weak view (weight 0.3) has the
    # joint: sensor 0 enters at 0.7 of its weight at once, not from 0
    w = np.zeros((2, 30, 1))
    w[0, 10:] = 1.0
    w[1] = 0.3
    r = crossfade(w, 5)
    assert r[0, 10, 0] == pytest.approx(0.7) and r[0, 20, 0] == 1.0
    # with a sure other sensor it fades in from near 0 (the cross-fade proper)
    w[1] = 1.0
    assert crossfade(w, 5)[0, 10, 0] == pytest.approx(1 / 6)
    # a lone sensor back from a gap is not faded: the gap was filled from its own data
    lone = np.ones((1, 30, 1))
    lone[0, 10:12] = 0
    assert np.array_equal(crossfade(lone, 5), lone)


def test_resample_interpolates_to_the_output_time():
    fps = 30.0
    out_us = np.arange(10) * 1e6 / fps
    # a joint moving 1 m/s along x, sampled 10 ms late
    s_us = out_us + 10_000
    P = np.zeros((1, 10, 1, 3))
    P[0, :, 0, 0] = s_us / 1e6
    R = resample(P, s_us[None], out_us, fps)
    assert np.allclose(R[0, 1:, 0, 0], out_us[1:] / 1e6, atol=1e-9)
    assert R[0, 0, 0, 0] == P[0, 0, 0, 0]          # no frame before: nearest kept


# ------------------------------------------------------------------ gaps

def test_gap_filling_short_and_long():
    T = 60
    truth = walking_turn(T, turn=0.0)
    pos = truth.copy()
    pos[10:15, 6] = np.nan                         # short: interpolated
    pos[20:50, 13] = np.nan                        # long: from the parent, bone length kept
    pos[:5, 19] = np.nan                           # the start: held relative to the parent
    out, filled, never = G.fill_gaps(pos, JS.parents, max_interp_frames=10)
    assert np.isfinite(out).all() and not never.any()
    assert filled[10:15, 6].all() and filled[20:50, 13].all() and filled[:5, 19].all()
    assert filled.sum() == 5 + 30 + 5
    assert np.abs(out[10:15, 6] - truth[10:15, 6]).max() < 1e-9      # linear motion
    L = np.linalg.norm(truth[0, 13] - truth[0, 12])
    Lf = np.linalg.norm(out[20:50, 13] - out[20:50, 12], axis=-1)
    assert np.allclose(Lf, L, atol=1e-9)
    assert np.abs(out[20:50, 13] - truth[20:50, 13]).max() < 1e-6


def test_short_guesses_are_filled_from_the_tracked_frames():
    T, J = 40, 2
    measured = np.ones((T, J), bool)
    tracked = np.ones((T, J), bool)
    tracked[:3, 0] = False          # guessed at the take's start, tracked after: dropped
    tracked[10:14, 0] = False       # a short guess between tracked frames: dropped
    tracked[20:35, 0] = False       # longer than the interpolated gap: kept
    tracked[:, 1] = False           # never tracked: nothing better, kept
    measured[36, 0] = False         # no value at all: not this function's business
    drop = G.short_guesses(measured, tracked, 10)
    assert drop[:3, 0].all() and drop[10:14, 0].all()
    assert not drop[20:35, 0].any() and not drop[:, 1].any() and not drop[36, 0]
    assert drop.sum() == 7
    assert not G.short_guesses(measured, tracked, 0).any()


def test_a_guessed_stretch_is_replaced_by_interpolation_end_to_end():
    # one sensor; the wrist is inferred 15 cm off for 5 frames: the robust result
    # interpolates over them instead of following the guess
    from fusion.engine.robust.pipeline import run
    from fusion.params import FusionParams
    T = 60
    truth = walking_turn(T, turn=0.0)
    Pw = truth[None].copy()
    w = JS.index["WristLeft"]
    Pw[0, 20:25, w] += np.array([0.15, 0.0, 0.0])
    valid = np.ones((1, T, len(JS)), bool)
    R = np.ones((1, T, len(JS)))
    R[0, 20:25, w] = 0.5
    states = np.where(R >= 0.75, 2, 1)
    terms = dict(R=R, O=np.ones_like(R), D=np.ones_like(R), F=np.full_like(R, np.nan))
    kw = dict(filter="none", bone_lengths=False, foot_lock=False, robust_relabel=False)
    out = run(Pw, valid, states, terms, JS, 30.0, FusionParams(**kw))
    err = np.linalg.norm(out["positions"][20:25, w] - truth[20:25, w], axis=-1)
    assert err.max() < 0.01 and out["filled"][20:25, w].all()
    raw = run(Pw, valid, states, terms, JS, 30.0, FusionParams(gap_guesses=False, **kw))
    assert np.linalg.norm(raw["positions"][20:25, w] - truth[20:25, w], axis=-1).min() > 0.1


def test_the_guess_span_is_in_seconds():
    # the wrist inferred 15 cm off for 0.8 s: filled at 30 and at 60 fps (24 / 48 frames,
    # both beyond the 10-frame interpolated gap); with a 0.5 s span the guess is kept
    from fusion.engine.robust.pipeline import run
    from fusion.params import FusionParams
    kw = dict(filter="none", bone_lengths=False, foot_lock=False, robust_relabel=False)
    for fps in (30.0, 60.0):
        T = int(4 * fps)
        truth = walking_turn(T, turn=0.0)
        Pw = truth[None].copy()
        w = JS.index["WristLeft"]
        a, b = int(1.5 * fps), int(2.3 * fps)
        Pw[0, a:b, w] += np.array([0.15, 0.0, 0.0])
        valid = np.ones((1, T, len(JS)), bool)
        R = np.ones((1, T, len(JS)))
        R[0, a:b, w] = 0.5
        states = np.where(R >= 0.75, 2, 1)
        terms = dict(R=R, O=np.ones_like(R), D=np.ones_like(R), F=np.full_like(R, np.nan))
        out = run(Pw, valid, states, terms, JS, fps, FusionParams(**kw))
        assert out["filled"][a:b, w].all(), fps
        e = np.linalg.norm(out["positions"][a:b, w] - truth[a:b, w], axis=-1)
        assert e.max() < 0.1 and e.mean() < 0.05, fps
        kept = run(Pw, valid, states, terms, JS, fps, FusionParams(gap_guess_s=0.5, **kw))
        assert not kept["filled"][a:b, w].any(), fps


# ------------------------------------------------------------------ filters

def test_butterworth_zero_phase_and_cutoff():
    fs = 30.0
    t = np.arange(600) / fs

    def gain(f):
        x = np.sin(2 * np.pi * f * t)
        y = FL.filtfilt(x, 4.0, fs, order=2)
        mid = slice(100, 500)
        a = np.sqrt(2 * np.mean(y[mid] ** 2))
        # phase: the cross-correlation peaks at lag 0
        lags = range(-5, 6)
        cc = [np.dot(x[mid], np.roll(y, k)[mid]) for k in lags]
        return a, list(lags)[int(np.argmax(cc))]
    g1, lag1 = gain(1.0)
    gc, lagc = gain(4.0)
    g10, _ = gain(10.0)
    assert g1 == pytest.approx(1.0, abs=0.01) and lag1 == 0
    # forward-backward: the Butterworth's -3 dB twice, -6 dB (0.5) at the cutoff
    assert gc == pytest.approx(0.5, abs=0.02) and lagc == 0
    assert g10 < 0.05


def test_filtfilt_edges_and_per_channel_cutoffs():
    fs = 30.0
    t = np.arange(90) / fs
    ramp = np.stack([2 * t + 1, 2 * t + 1], axis=1)   # a straight line passes unchanged
    y = FL.filtfilt(ramp, [3.0, 8.0], fs)
    assert np.abs(y - ramp).max() < 1e-4         # 0.1 mm on a 2 m/s ramp
    sos = FL.butterworth_sos(4.0, fs, 4)
    assert sos.shape == (2, 6)
    # DC gain 1 for every section
    assert np.allclose(sos[:, :3].sum(1), sos[:, 3:].sum(1))
    with pytest.raises(ValueError):
        FL.butterworth_sos(20.0, fs)


def test_one_euro_smooths_noise_and_follows_a_step():
    rng = np.random.default_rng(3)
    x = np.concatenate([np.zeros(60), np.ones(60)]) + rng.normal(0, 0.01, 120)
    y = FL.one_euro(x, 30.0, min_cutoff=1.0, beta=5.0)
    assert np.std(np.diff(y[10:55])) < 0.5 * np.std(np.diff(x[10:55]))
    assert abs(y[-1] - 1.0) < 0.02


# ------------------------------------------------------------------ bones

def test_bone_length_projection_keeps_directions():
    rng = np.random.default_rng(4)
    T = 80
    truth = walking_turn(T)
    noisy = truth + rng.normal(0, 0.01, truth.shape)
    L = B.bone_lengths(truth, JS.parents)
    for fit in (B.enforce_lengths, B.fit_lengths):
        out = fit(noisy, JS.parents, L)
        std = B.length_std_mm(out, JS.parents)
        assert np.nanmax(std) < 1e-6
        # the fit stays close to its input
        assert np.linalg.norm(out - noisy, axis=-1).mean() < 0.02
    out = B.enforce_lengths(noisy, JS.parents, L)
    for j, p in enumerate(JS.parents):
        if p < 0:
            continue
        a = noisy[:, j] - noisy[:, p]
        b = out[:, j] - out[:, p]
        cos = (a * b).sum(-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        assert cos.min() > 1 - 1e-9                # same direction
    # the least-squares fit is closer to the truth than the root-outward one
    e_ls = np.linalg.norm(B.fit_lengths(noisy, JS.parents, L) - truth, axis=-1).mean()
    e_ro = np.linalg.norm(out - truth, axis=-1).mean()
    assert e_ls < e_ro


# ------------------------------------------------------------------ feet

def _step(T=90):
    """A foot that stands, steps 30 cm forward (frames 30-45) and stands again while the
    body (a little crouched, so the leg reaches) moves half as far; noisy."""
    rng = np.random.default_rng(5)
    pos = np.repeat(BASE[None], T, axis=0).copy()
    fl, al = JS.index["FootLeft"], JS.index["AnkleLeft"]
    x = np.clip((np.arange(T) - 30) / 15, 0, 1)
    lift = np.sin(np.pi * x) * 0.1
    body = [j for j in range(len(JS)) if j not in (fl, al, JS.index["FootRight"],
                                                   JS.index["AnkleRight"])]
    pos[:, body, 1] -= 0.06
    pos[:, body, 2] += 0.15 * x[:, None]
    for j in (fl, al):
        pos[:, j, 2] += 0.3 * x
        pos[:, j, 1] += lift
    truth = pos.copy()
    pos[:, [fl, al]] += rng.normal(0, 0.004, (T, 2, 3))
    return truth, pos


def test_foot_lock_on_a_synthetic_step():
    truth, pos = _step()
    up = np.array([0, 1.0, 0])
    contact, floor = FT.detect_contacts(pos, JS, 30.0, up)
    assert contact[:25, 0].all() and contact[52:, 0].all()
    assert not contact[34:42, 0].any()
    L = B.bone_lengths(BASE[None], JS.parents)      # the uncrouched leg's lengths
    out = FT.lock_feet(pos, JS, contact, up, floor, L)
    before = FT.foot_slide_mm(pos, JS, contact, up)[:, 0]
    after = FT.foot_slide_mm(out, JS, contact, up)[:, 0]
    assert before[contact[:, 0]].mean() > 2.0
    assert after[contact[:, 0]].max() < 1e-6      # held still
    fl = JS.index["FootLeft"]
    assert (out[:, fl, 1] >= floor - 1e-9).all()  # not below the floor
    # thigh and shin get the given lengths where the IK moved the leg
    k, a, h = JS.index["KneeLeft"], JS.index["AnkleLeft"], JS.index["HipLeft"]
    c = contact[:, 0]
    assert np.allclose(np.linalg.norm(out[c, k] - out[c, h], axis=-1), L[k], atol=1e-6)
    assert np.allclose(np.linalg.norm(out[c, a] - out[c, k], axis=-1), L[a], atol=1e-6)
    # the held foot stays near where it really was
    assert np.abs(out[:20, fl] - truth[:20, fl]).max() < 0.02


def test_a_jittery_planted_foot_is_still_a_contact():
    # a noisy sensor's planted foot: 1 cm of independent jitter per frame reads as about
    # 0.3 m/s from one frame to the next, above the contact speed; over 0.1 s either side
    # it is still, so the contact is found; the step in between is still not one
    truth, _ = _step()
    rng = np.random.default_rng(3)
    pos = truth.copy()
    fl, al = JS.index["FootLeft"], JS.index["AnkleLeft"]
    pos[:, [fl, al]] += rng.normal(0, 0.01, (len(pos), 2, 3)) * np.array([1.0, 0.2, 1.0])
    up = np.array([0, 1.0, 0])
    p = 0.5 * (pos[:, fl] + pos[:, al])
    one_frame = np.linalg.norm(p[2:] - p[:-2], axis=-1) * 30.0 / 2
    assert np.mean(one_frame[:25] > 0.25) > 0.2           # frame to frame: often "moving"
    contact, _ = FT.detect_contacts(pos, JS, 30.0, up, speed_mps=0.25)
    assert contact[:25, 0].mean() > 0.9 and contact[55:, 0].mean() > 0.9
    assert not contact[34:42, 0].any()


def test_a_gliding_foot_is_not_held_and_a_guessed_frame_does_not_move_a_plant():
    rng = np.random.default_rng(8)
    T = 60
    up = np.array([0, 1.0, 0])
    fl, al = JS.index["FootLeft"], JS.index["AnkleLeft"]
    pos = np.repeat(BASE[None], T, axis=0).copy()
    pos[:, [fl, al], 0] += (0.15 / 30.0 * np.arange(T))[:, None]     # left foot: 0.15 m/s
    pos[:, [fl, al]] += rng.normal(0, 0.003, (T, 2, 3))
    contact = np.zeros((T, 2), bool)
    contact[:, 0] = True               # in contact (slow, on the floor) all along
    held = FT.lock_feet(pos, JS, contact, up, 0.0, radius_m=0.03)
    kept, was_held = FT.lock_feet(pos, JS, contact, up, 0.0, radius_m=0.03, fps=30.0,
                                  glide_mps=0.05, return_held=True)
    # (only a last piece too short to leave its anchor may be held)
    assert was_held[:, 0].sum() <= 10 and not was_held[:-10, 0].any()
    # holding the shuffle drags the foot up to the radius behind; not holding it keeps it
    assert np.abs(held[:, fl] - pos[:, fl]).max() > 0.01
    assert np.abs(kept[:-15, fl] - pos[:-15, fl]).max() < 1e-9
    # a planted foot whose first frame is a 10 cm guess (confidence 0): held at one spot,
    # where the sensors saw it, not split at the guess
    still = np.repeat(BASE[None], T, axis=0).copy()
    still[:, [fl, al]] += rng.normal(0, 0.003, (T, 2, 3))
    truth = BASE[fl]
    still[0, [fl, al], 2] += 0.1
    conf = np.ones((T, len(JS)))
    conf[0] = 0.0
    out = FT.lock_feet(still, JS, contact, up, 0.0, radius_m=0.03, confidence=conf,
                       fps=30.0, glide_mps=0.05)
    # (a fraction of a mm is the straight leg's reach clamping the held ankle)
    assert FT.foot_slide_mm(out, JS, contact, up)[:, 0].max() < 0.5
    e = np.linalg.norm(out[:, fl] - truth, axis=-1)
    assert np.median(e) < 0.001 and e.max() < 0.01
    # without the confidence the guess splits the contact (the foot jumps)
    out = FT.lock_feet(still, JS, contact, up, 0.0, radius_m=0.03, fps=30.0, glide_mps=0.05)
    assert FT.foot_slide_mm(out, JS, contact, up)[:, 0].max() > 10


def test_a_held_foot_keeps_the_ankle_it_measured():
    """A planted toe while the heel lifts (the ankle rolls up about the Foot joint): the
    hold corrects the Foot joint's noise without adding it to the ankle, which stays where
    it was measured, at the foot bone's length from the held toe."""
    rng = np.random.default_rng(11)
    T = 40
    up = np.array([0, 1.0, 0])
    fl, al = JS.index["FootLeft"], JS.index["AnkleLeft"]
    truth = np.repeat(BASE[None], T, axis=0).copy()
    bone = BASE[al] - BASE[fl]
    L = float(np.linalg.norm(bone))
    # the heel lifts: the ankle turns 40 degrees about the toe's sideways axis
    ang = np.radians(np.linspace(0.0, 40.0, T))
    b = np.stack([np.full(T, bone[0]), bone[1] * np.cos(ang) + bone[2] * np.sin(ang),
                  -bone[1] * np.sin(ang) + bone[2] * np.cos(ang)], axis=1)
    # the body rises with the ankle (every bone but the foot's keeps its length)
    rise = (truth[:, fl] + b) - BASE[al]
    others = [j for j in range(len(JS)) if j != fl]
    truth[:, others] += rise[:, None]
    pos = truth.copy()
    pos[:, [fl, al]] += rng.normal(0, 0.006, (T, 2, 3))
    contact = np.zeros((T, 2), bool)
    contact[:, 0] = True
    out = FT.lock_feet(pos, JS, contact, up, 0.0, radius_m=0.05)
    e_in = np.linalg.norm(pos[:, al] - truth[:, al], axis=-1).mean()
    e_out = np.linalg.norm(out[:, al] - truth[:, al], axis=-1).mean()
    assert np.linalg.norm(out[:, fl] - truth[:, fl], axis=-1).mean() < 0.004   # toe held
    # shifted with the toe's correction, the ankle's error would grow by about sqrt(2)
    rigid = pos[:, al] + (out[:, fl] - pos[:, fl])
    assert np.linalg.norm(rigid - truth[:, al], axis=-1).mean() > 1.2 * e_in
    assert e_out < 1.05 * e_in
    # the foot bone keeps its measured length
    assert np.allclose(np.linalg.norm(out[:, al] - out[:, fl], axis=-1),
                       np.linalg.norm(pos[:, al] - pos[:, fl], axis=-1), atol=1e-6)
    assert abs(np.linalg.norm(out[:, al] - out[:, fl], axis=-1).mean() - L) < 0.005


def test_floor_penetration_is_lifted():
    pos = np.repeat(BASE[None], 10, axis=0).copy()
    pos[5, JS.index["FootRight"], 1] = -0.05
    out = FT.lock_feet(pos, JS, np.zeros((10, 2), bool), np.array([0, 1.0, 0]), 0.03)
    assert out[:, JS.index["FootRight"], 1].min() >= 0.03 - 1e-9


# ------------------------------------------------------------------ quality

def test_quality_figures():
    rng = np.random.default_rng(6)
    T = 60
    truth = walking_turn(T)
    shaky = truth + rng.normal(0, 0.01, truth.shape)
    q0 = Q.quality(truth, JS, 30.0)
    q1 = Q.quality(shaky, JS, 30.0, disagreement_m=np.full((T, len(JS)), 0.02))
    assert np.nanmean(q1["jitter_mps2"]) > 5 * np.nanmean(q0["jitter_mps2"])
    assert np.nanmax(q0["bone_dev_mm"]) < 1e-6 < np.nanmean(q1["bone_dev_mm"])
    s = Q.summarise(q1, JS)
    assert s["disagreement_mm"]["mean"] == pytest.approx(20.0)
    w = Q.worst_joints(q1, JS, 10, n=3)
    assert len(w) == 3 and all(isinstance(x[0], str) for x in w)


def test_filtfilt_fft_equals_the_forward_backward_recursion():
    rng = np.random.default_rng(8)
    x = np.cumsum(rng.normal(0, 0.01, (300, 4)), axis=0) + np.linspace(0, 2, 300)[:, None]
    a = FL.filtfilt(x, [3.0, 4.0, 6.0, 10.0], 30.0, method="fft")
    b = FL.filtfilt(x, [3.0, 4.0, 6.0, 10.0], 30.0, method="iir")
    assert np.abs(a - b)[20:-20].max() < 1e-4
    assert np.abs(a - b).max() < 2e-3
