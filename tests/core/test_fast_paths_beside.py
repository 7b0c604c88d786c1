"""The robust method's late stages run side by side where one does not read the other:
the disagreement's quality and summary figures beside the gap filling. Each is checked
against the figures computed the plain way, after the cleanup, bit for bit."""
import numpy as np
import pytest

from fusion.cleanup import quality as Q
from fusion.joints import KINECT_V1
from fusion.params import FusionParams
from fusion.engine.robust import pipeline as PL

JS = KINECT_V1


def _case(rng, T=700, nan=True):
    J = len(JS)
    t = np.arange(T)[:, None, None] / 30.0
    pos = (rng.normal(size=(1, J, 3)) + 0.1 * np.sin(2 * t + rng.normal(size=(1, J, 3)))
           + 0.003 * rng.normal(size=(T, J, 3)))
    dis = np.abs(rng.normal(0, 0.02, (T, J))).astype(np.float32)
    if nan:
        dis[rng.random((T, J)) < 0.05] = np.nan
        dis[:, 3] = np.nan                       # a joint no sensor pair ever compared
    contact = rng.random((T, 2)) < 0.4
    return pos, dis, contact


@pytest.mark.parametrize("nan", [False, True])
def test_the_disagreement_summary_ahead_is_summarise_s(nan):
    rng = np.random.default_rng(3 + nan)
    pos, dis, contact = _case(rng, nan=nan)
    up = np.array([0.0, 1.0, 0.0])
    plain = Q.quality(pos, JS, 30.0, disagreement_m=dis, contact=contact, up=up)
    dmm = Q.disagreement_in_mm(dis)
    early = Q.quality(pos, JS, 30.0, disagreement_mm=dmm, contact=contact, up=up)
    assert sorted(plain) == sorted(early)
    for k in plain:
        assert np.asarray(plain[k]).tobytes() == np.asarray(early[k]).tobytes(), k
    names = ["a", "b"]
    s0 = Q.summarise(plain, JS, names, contact)
    s1 = Q.summarise(early, JS, names, contact, ahead=Q.summarise_disagreement(dmm, JS))
    # the same figures in the same order (the summary is written out as JSON)
    assert repr(s0) == repr(s1)
    assert list(s0) == list(s1)


def test_the_pipeline_with_the_gaps_beside_the_disagreement_is_the_serial_one(monkeypatch):
    rng = np.random.default_rng(11)
    C, T, J = 3, 240, len(JS)
    pos, _, _ = _case(rng, T=T, nan=False)
    Pw = pos[None] + rng.normal(0, 0.01, (C, T, J, 3))
    valid = rng.random((C, T, J)) > 0.1
    valid[:, 100:130, 7] = False                 # a gap every sensor shares
    Pw[~valid] = np.nan
    states = np.where(valid, 2, 0).astype(np.int8)
    terms = {k: np.where(valid, rng.uniform(0.3, 1.0, (C, T, J)), np.nan)
             for k in ("R", "O", "D", "F")}
    terms["R"] = np.where(valid, 1.0, np.nan)
    p = FusionParams(method="robust", robust_relabel=False)

    def go():
        return PL.run(Pw, valid, states, terms, JS, 30.0, p,
                      registration_mm=np.array([5.0, 8.0, 12.0]))
    a = go()
    monkeypatch.setattr(PL, "run_beside", lambda *fns: [f() for f in fns])
    b = go()
    for k in ("positions", "source", "filled", "contact", "lengths"):
        assert np.asarray(a[k]).tobytes() == np.asarray(b[k]).tobytes(), k
    for k in a["quality"]:
        assert np.asarray(a["quality"][k]).tobytes() == np.asarray(b["quality"][k]).tobytes()
    assert a["warnings"] == b["warnings"]
    assert repr(a["summary_ahead"]) == repr(b["summary_ahead"])
    assert repr(a["summary_ahead"]) == repr(Q.summarise_disagreement(
        a["quality"]["disagreement_mm"], JS))


@pytest.mark.parametrize("mw", [0.4, "per_sensor", "per_frame"])
def test_sensor_weights_from_the_base_weights_are_the_plain_ones(mw):
    from fusion.engine.robust import weighted as W
    rng = np.random.default_rng(7)
    C, T, J = 3, 500, len(JS)
    R = rng.choice([1.0, 0.5, 0.1, np.nan], (C, T, J))
    O = rng.choice([0.0, 1.0, np.nan], (C, T, J))
    D = np.where(rng.random((C, T, J)) < 0.1, np.nan, rng.random((C, T, J)))
    F = np.where(rng.random((C, T, J)) < 0.1, np.nan, rng.uniform(-0.2, 1.2, (C, T, J)))
    mir = rng.random((C, T)) < 0.3
    m = {0.4: 0.4, "per_sensor": np.array([0.3, 0.5, 0.7]),
         "per_frame": rng.uniform(0.1, 0.6, (C, T, J)).astype(np.float32)}[mw]
    kw = dict(mirrored=mir, registration_mm=np.array([5.0, np.nan, 30.0]),
              inferred_weight=0.15, mirrored_weight=m)
    plain = W.sensor_weights(R, O, D, F, **kw)
    base = W.base_weights(R, O, D, F, inferred_weight=0.15)
    assert plain.tobytes() == W.sensor_weights(R, O, D, F, base=base, **kw).tobytes()
    # a stretch of joints of the base (a view, as the average's joint stretches pass it)
    base = W.base_weights(R, O, D, F, inferred_weight=0.15)
    j = (slice(None), slice(None), slice(4, 11))
    kw_j = dict(kw, mirrored_weight=m[j] if np.ndim(m) == 3 else m)
    part = W.sensor_weights(R[j], O[j], D[j], F[j], base=base[j], **kw_j)
    assert part.tobytes() == np.ascontiguousarray(plain[j]).tobytes()


def test_the_pipeline_with_the_base_weights_beside_the_measure_is_the_serial_one(
        monkeypatch):
    from fusion.engine.robust import orientation as O_
    rng = np.random.default_rng(12)
    C, T, J = 3, 300, len(JS)
    pos, _, _ = _case(rng, T=T, nan=False)
    Pw = pos[None] + rng.normal(0, 0.01, (C, T, J, 3))
    valid = rng.random((C, T, J)) > 0.1
    Pw[~valid] = np.nan
    states = np.where(valid, 2, 0).astype(np.int8)
    terms = {k: np.where(valid, rng.uniform(0.3, 1.0, (C, T, J)), np.nan)
             for k in ("R", "O", "D", "F")}
    terms["R"] = np.where(valid, rng.choice([1.0, 0.5], (C, T, J)), np.nan)
    pre = np.zeros((C, T), bool)
    pre[2, 50:200] = True                        # back views (swapped in camera space)
    p = FusionParams(method="robust", robust_relabel=False)

    def go(cache):
        return PL.run(Pw, valid, states, terms, JS, 30.0, p, pre_mirrored=pre,
                      registration_mm=np.array([5.0, 8.0, 12.0]), cache=cache)
    calls = []
    bw = PL._base_weights
    monkeypatch.setattr(PL, "_base_weights", lambda *a: calls.append(1) or bw(*a))
    a, a2 = go(None), go({})
    assert len(calls) == 2 and a["backviews"] is not None
    monkeypatch.setattr(PL, "run_aside", lambda f, t: (f(), t()))
    b = go(None)
    for r in (a2, b):
        for k in ("positions", "source", "share", "mirrored_weights"):
            assert np.asarray(a[k]).tobytes() == np.asarray(r[k]).tobytes(), k
        assert a["warnings"] == r["warnings"]
