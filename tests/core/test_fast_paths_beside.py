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
    monkeypatch.setattr(PL, "_beside", lambda *fns: [f() for f in fns])
    b = go()
    for k in ("positions", "source", "filled", "contact", "lengths"):
        assert np.asarray(a[k]).tobytes() == np.asarray(b[k]).tobytes(), k
    for k in a["quality"]:
        assert np.asarray(a["quality"][k]).tobytes() == np.asarray(b["quality"][k]).tobytes()
    assert a["warnings"] == b["warnings"]
    assert repr(a["summary_ahead"]) == repr(b["summary_ahead"])
    assert repr(a["summary_ahead"]) == repr(Q.summarise_disagreement(
        a["quality"]["disagreement_mm"], JS))
