"""The back-facing (mirrored) views' weight measured from the take (robust.backviews).

Unit tests on synthetic streams (frontal and back views around a known motion, with known
errors), then end to end on simulated takes with the default and with much noisier back
views."""
import numpy as np
import pytest

from fusion.engine.robust import backviews as BV

FPS = 30.0
CUT = 6.0


def _motion(T, J, rng):
    t = np.arange(T) / FPS
    base = rng.uniform(-0.5, 0.5, (J, 3))
    return base[None] + 0.3 * np.sin(2 * np.pi * 0.7 * t)[:, None, None] * rng.uniform(
        0.5, 1.0, (J, 3))[None]


def _ar1(rng, shape, tau):
    a = np.exp(-1.0 / tau)
    x = rng.standard_normal(shape)
    for t in range(1, shape[0]):
        x[t] = a * x[t - 1] + np.sqrt(1 - a * a) * x[t]
    return x


def _stream(back_white_m, back_slow_m=0.0, T=600, J=12, C=3, seed=0, pair=False,
            alternate=False):
    """C sensors around a motion: every sensor frontal with 8 mm correlated noise; sensor
    C-1 back-facing (mirrored) in its middle third ... two thirds of the take, with extra
    white noise and a slowly drifting error there. pair: sensor 0 is back-facing wherever
    sensor 1 is frontal and the other way round (never two frontal views together);
    alternate: sensor C-1 back-facing in every other 200 frames instead."""
    rng = np.random.default_rng(seed)
    truth = _motion(T, J, rng)
    P = truth[None] + 0.008 * np.stack([_ar1(rng, (T, J, 3), 2.0) for _ in range(C)])
    mir = np.zeros((C, T), bool)
    if pair:
        mir[0, : T // 2] = True
        mir[1, T // 2:] = True
    elif alternate:
        mir[C - 1] = (np.arange(T) // 200) % 2 == 1
    else:
        mir[C - 1, T // 3: 2 * T // 3] = True
    for c in range(C):
        m = mir[c][:, None, None]
        P[c] += m * (back_white_m * rng.standard_normal((T, J, 3))
                     + back_slow_m * _ar1(rng, (T, J, 3), 15.0))
    valid = np.ones((C, T, J), bool)
    R = np.ones((C, T, J))
    return P, valid, R, mir


def _measure(P, valid, R, mir, cut=CUT):
    fc = None if cut is None else np.full(P.shape[2], cut)
    return BV.measure(P, valid, R, mir, FPS, cutoffs=fc)


def test_noisy_back_views_get_a_low_weight_and_a_warning():
    m = _measure(*_stream(0.06, 0.02))
    assert m["status"][2] == "measured" and m["status"][0] == "no back views"
    w = BV.weights(m, 0.5, 0.02)
    assert w[2] < 0.2
    assert w[0] == w[1] == 0.5                     # no back views: the factor is unused
    s = BV.summary(m, w, ["a", "b", "c"], 0.5, 0.02)
    assert s["sensors"]["c"]["back_mm"] > 3 * s["sensors"]["c"]["front_mm"]
    msg = BV.messages(s)
    assert len(msg) == 1 and msg[0].startswith("c: its back-facing (mirrored) views are poor")


def test_clean_back_views_keep_the_cap():
    m = _measure(*_stream(0.0))
    assert m["status"][2] == "measured"
    # as good as the frontal ones: the ratio is about 1, above the cap
    assert 0.6 < m["ratio"][2] < 1.6
    assert BV.weights(m, 0.5, 0.1)[2] == 0.5
    assert BV.messages(BV.summary(m, BV.weights(m, 0.5, 0.1), list("abc"), 0.5, 0.1)) == []


def test_the_measure_follows_the_back_views_noise():
    r = [_measure(*_stream(s, s / 3, seed=3))["ratio"][2] for s in (0.01, 0.03, 0.06)]
    assert r[0] > r[1] > r[2]


def test_jitter_the_filter_removes_counts_less_than_a_slow_error():
    """White noise is mostly filtered out; a drift of the same size is not: the low-passed
    measure tells them apart, the raw scatter would not."""
    white = _stream(0.03, 0.0, seed=5)
    slow = _stream(0.0, 0.03, seed=5)
    rw, rs = _measure(*white)["ratio"][2], _measure(*slow)["ratio"][2]
    assert rw > 2 * rs
    # unfiltered (filter none) the white noise is all kept: a lower factor than filtered
    assert _measure(*white, cut=None)["ratio"][2] < 0.7 * rw


def test_no_frontal_overlap_falls_back_to_the_fixed_weight_and_says_so():
    m = _measure(*_stream(0.06, 0.02, C=2, pair=True))
    assert m["status"] == ["no frontal overlap"] * 2
    assert np.isnan(m["ratio"]).all()
    w = BV.weights(m, 0.5, 0.1)
    assert (w == 0.5).all()
    msg = BV.messages(BV.summary(m, w, ["cam1", "cam2"], 0.5, 0.1))
    assert len(msg) == 1 and "could not be measured" in msg[0] and "cam1, cam2" in msg[0]


def test_weights_between_the_floor_and_the_cap():
    m = dict(ratio=np.array([0.01, 0.3, 0.9, np.nan]))
    assert BV.weights(m, 0.5, 0.1).tolist() == [0.1, 0.3, 0.5, 0.5]
    assert BV.weights(m, 0.05, 0.1).tolist() == [0.05] * 4     # the cap wins


def test_only_tracked_joint_frames_count():
    """A back view's INFERRED joints (guesses, weighted apart) do not enter its measure."""
    P, valid, R, mir = _stream(0.0, seed=7)
    P[2, mir[2], :6] += 0.3                                     # far off, but inferred
    R[2, mir[2], :6] = 0.5
    assert BV.weights(_measure(P, valid, R, mir), 0.5, 0.1)[2] == 0.5


# -- end to end on simulated takes ------------------------------------------------------

def _take(tmp_path_factory, name, motion, sensors, seed, frames, **model):
    from fusion.sim import simulate
    from fusion.sim.sensor_model import get_model
    d = tmp_path_factory.mktemp(name)
    simulate(str(d), motion, sensors=sensors, frames=frames, seed=seed, depth=False,
             color=False, model=get_model("normal", **model))
    return d


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    """A walk on a 4-ring with the default sensor model, and a boxer on a 3-ring whose back
    views are 6 cm noisier (the stress take boxing-ring3-back_noise_m=0.06-s31)."""
    from fusion.engine import fuse
    from fusion.readers import load_take
    out = {}
    for name, args, model in (("default", ("walk360", 4, 4, 300), {}),
                              ("noisy", ("boxing", 3, 31, 200), dict(back_noise_m=0.06))):
        d = _take(tmp_path_factory, name, *args, **model)
        out[name] = (d, fuse(load_take(str(d))))
    return out


def _measured(res):
    mw = res.quality_summary["mirrored_weights"]
    assert mw["mode"] == "measured"
    return {n: s["weight"] for n, s in mw["sensors"].items() if s["status"] == "measured"}


def test_end_to_end_noisy_back_views_are_down_weighted(takes):
    from fusion.engine import refuse
    from fusion.engine.report import build_report
    from fusion.evaluate import evaluate_take
    from fusion.params import FusionParams
    d, res = takes["noisy"]
    w = _measured(res)
    assert len(w) >= 1 and max(w.values()) < 0.2
    assert any("back-facing (mirrored) views are poor" in x for x in res.warnings)
    rep = build_report(res)
    for n, x in w.items():
        assert rep["sensors"][n]["mirrored_weight"] == x
        assert rep["sensors"][n]["mirrored_weight_status"] == "measured"
    assert rep["quality"]["mirrored_weights"]["sensors"].keys() == rep["sensors"].keys()
    fixed = refuse(res, FusionParams(robust_mirrored_auto=False))
    assert fixed.quality_summary["mirrored_weights"]["mode"] == "fixed"
    a = evaluate_take(res, str(d), sensors=False)["fused"]["mpjpe_mm"]
    b = evaluate_take(fixed, str(d), sensors=False)["fused"]["mpjpe_mm"]
    assert a < b - 0.5, (a, b)          # measured: 14.7 mm, fixed 0.5: 16.4 mm


def test_end_to_end_default_back_views_stay_near_the_cap(takes):
    wd = _measured(takes["default"][1])
    wn = _measured(takes["noisy"][1])
    assert len(wd) >= 2 and np.mean(list(wd.values())) >= 0.35
    assert np.mean(list(wd.values())) > 2 * np.mean(list(wn.values()))
    assert not any("views are poor" in x for x in takes["default"][1].warnings)


def test_a_long_take_is_measured_on_evenly_spaced_stretches():
    """Over MAX_FRAMES frames the measure reads WINDOWS stretches (the low-pass never
    runs across their joins) and finds what the whole take shows."""
    T = 3 * BV.MAX_FRAMES
    m = _measure(*_stream(0.06, 0.02, T=T, J=6, seed=11, alternate=True))
    assert m["status"][2] == "measured" and m["ratio"][2] < 0.2
    assert m["front_frames"] <= BV.MAX_FRAMES
    clean = _measure(*_stream(0.0, T=T, J=6, seed=11, alternate=True))
    assert clean["ratio"][2] > 0.6


def test_the_factor_is_the_measures_upper_bound():
    """The factor used is one standard error above the measured ratio (a bootstrap of
    one-second blocks), so a few frames of back views do not pull a sensor below the cap
    on chance alone."""
    short = _measure(*_stream(0.03, 0.01, T=150, seed=2))
    long = _measure(*_stream(0.03, 0.01, T=1500, seed=2))
    for m in (short, long):
        assert m["status"][2] == "measured"
        assert m["ratio"][2] >= m["ratio_point"][2]
    # on a long take the bound is close to the measure
    assert long["ratio"][2] < 1.1 * long["ratio_point"][2]
    # deterministic: the bootstrap has a fixed seed
    assert _measure(*_stream(0.03, 0.01, T=150, seed=2))["ratio"][2] == short["ratio"][2]


def test_the_measured_factor_applies_where_a_frontal_view_tracks_the_joint():
    """Where no frontal view tracks a joint-frame, the back view's alternatives are guesses
    (inferred joints) the measure never compared it with: the fixed factor there."""
    C, T, J = 2, 4, 3
    valid = np.ones((C, T, J), bool)
    R = np.ones((C, T, J))
    mir = np.zeros((C, T), bool)
    mir[1] = True                                   # sensor 1 back-facing throughout
    R[0, 2:, 0] = 0.5                               # sensor 0 only guesses joint 0 there
    valid[0, 3] = False                             # and has nothing in frame 3
    f = BV.where_measured(np.array([0.5, 0.2]), valid, R, mir, 0.5)
    assert f.shape == (C, T, J) and f.dtype == np.float32
    assert np.allclose(f[1, :2], 0.2) and np.allclose(f[1, 2, 1:], 0.2)
    assert f[1, 2, 0] == 0.5 and np.all(f[1, 3] == 0.5)
