"""The early (registration) stages' fast paths give the numbers of the plain code."""
import numpy as np

from fusion.engine import pairwise as PW
from fusion.engine.registration import debiased


def _skeletons(seed=3, C=4, T=300, J=25):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(C, T, J, 3)) + np.array([0.0, 0.0, 2.5])
    P[:, ::7, 3] = np.nan                     # missing joints
    P[1, 5, 4] = 0.0                          # a masked point zeroed: ray norm NaN
    return P


def _plain(P, bias):
    out = P.copy()
    for c in np.flatnonzero(bias):
        out[c] = PW.unbias(P[c], float(bias[c]))
    return out


def test_debiased_is_unbias_per_sensor_bit_for_bit():
    P = _skeletons()
    bias = np.array([0.0, 0.013, -0.004, 0.021])
    want = _plain(P, bias)
    norms = PW.ray_norms(P)
    for got in (debiased(P, bias), debiased(P, bias, norms), debiased(P, bias, lambda: norms)):
        assert got.shape == P.shape and got is not P
        np.testing.assert_array_equal(got, want)      # NaN where the plain code has NaN
        assert got.tobytes() == want.tobytes()


def test_debiased_without_bias_is_none_and_leaves_the_positions():
    P = _skeletons(T=20)
    keep = P.copy()
    assert debiased(P, np.zeros(4)) is None
    got = debiased(P, np.array([0.0, 0.0, 0.01, 0.0]))
    assert got[[0, 1, 3]].tobytes() == keep[[0, 1, 3]].tobytes()
    assert P.tobytes() == keep.tobytes()
