"""Selection: argmax over faced sensors, tie hysteresis, overrides force/exclude, bad names."""
import numpy as np
import pytest

from fusion.errors import TakeError
from fusion.joints import KINECT_V1 as js
from fusion.params import Override
from fusion.result import SOURCE_NONE
from fusion.engine import select as L


def test_argmax_over_candidates():
    S = np.array([[[3.0, 1.0]], [[2.0, 2.5]], [[4.0, 4.0]]])     # (C=3, T=1, J=2)
    cand = np.ones_like(S, bool)
    cand[2] = False                                              # sensor 2 not faced
    assert L.select(S, cand, 1e-6).tolist() == [[0, 1]]
    assert L.select(S, np.zeros_like(cand), 1e-6).tolist() == [[SOURCE_NONE, SOURCE_NONE]]


def test_tie_hysteresis():
    # two sensors alternate by tiny amounts: with tie_eps they do not flicker
    T = 6
    S = np.zeros((2, T, 1))
    S[0, :, 0] = [3.0, 3.0, 3.00001, 3.0, 3.00001, 3.5]
    S[1, :, 0] = [3.1, 3.0, 3.0, 3.00001, 3.0, 3.0]
    cand = np.ones_like(S, bool)
    flick = L.select(S, cand, 0.0)[:, 0].tolist()
    calm = L.select(S, cand, 0.001)[:, 0].tolist()
    assert flick == [1, 1, 0, 1, 0, 0]                          # exact ties keep, else flicker
    assert calm == [1, 1, 1, 1, 1, 0]                           # switches only on a real gap
    assert L.switches(np.array(calm)[:, None]).tolist() == [1]


def test_previous_sensor_not_candidate_any_more():
    S = np.full((2, 2, 1), 3.0)
    cand = np.ones_like(S, bool)
    cand[0, 1] = False
    assert L.select(S, cand, 1.0)[:, 0].tolist() == [0, 1]


def test_overrides_force_and_exclude():
    names = ["a", "b", "c"]
    T = 5
    S = np.zeros((3, T, len(js)))
    S[0] = 4.0; S[1] = 3.0; S[2] = 2.0
    cand = np.ones_like(S, bool)
    rules = (Override(1, 2, "c", "force", "left_arm"),
             Override(0, 4, "a", "exclude", "all"),
             Override(3, 3, "c", "force", "Head"))
    force, exclude = L.override_masks(rules, names, js, T)
    src = L.select(S, cand, 1e-6, force, exclude)
    la = list(js.groups["left_arm"])
    head = js.joint("Head")
    assert (src[1:3, la] == 2).all()                 # forced
    assert (src[0, la] == 1).all()                   # a excluded -> b
    assert src[3, head] == 2 and src[4, head] == 1
    other = [j for j in range(len(js)) if j not in la and j != head]
    assert (src[:, other] == 1).all()


def test_force_without_data_is_ignored():
    names = ["a", "b"]
    S = np.full((2, 1, len(js)), 3.0)
    S[1] = np.nan
    force, exclude = L.override_masks((Override(0, 0, "b"),), names, js, 1)
    src = L.select(S, np.isfinite(S), 1e-6, force, exclude, usable=np.isfinite(S))
    assert (src == 0).all()


def test_later_force_wins():
    force, _ = L.override_masks((Override(0, 3, "a"), Override(2, 3, "b")), ["a", "b"], js, 4)
    assert force[0, :2].all() and not force[0, 2:].any() and force[1, 2:].all()


@pytest.mark.parametrize("rule,msg", [
    (Override(0, 1, "nosuch"), "unknown sensor 'nosuch'"),
    (Override(0, 1, "a", "force", "Tail"), "unknown joint 'Tail'"),
])
def test_bad_override_names(rule, msg):
    with pytest.raises(TakeError, match=msg):
        L.override_masks((rule,), ["a", "b"], js, 3)


def test_bad_mode():
    with pytest.raises(TakeError):
        Override(0, 1, "a", "maybe")
