"""Hand-built cases for the score terms R, O, D, F (spec section 2)."""
import numpy as np
import pytest

from fusion.engine import scores as S


def _track(displacements, start=(0.0, 0.0, 2.0)):
    """One joint moving along x by the given per-frame displacements: (T, 1, 3)."""
    x = np.concatenate([[0.0], np.cumsum(displacements)])
    p = np.zeros((len(x), 1, 3))
    p[:, 0] = start
    p[:, 0, 0] += x
    return p


def _d(disp, fps=30.0, sigma=1.2, rho=2.0, m=0.005):
    p = _track(disp)
    return S.score_d(p, sigma, rho, m, fps, np.ones(p.shape[:2], bool))[:, 0]


def test_r_states():
    r = S.score_r(np.array([0, 1, 2, 2]), np.array([True, True, True, False]))
    assert r[:3].tolist() == [0.0, 0.5, 1.0] and np.isnan(r[3])


def test_d_rest_branch():
    # below the 5 mm floor: at rest, D = 1 even when far more than rho x the previous step
    d = _d([0.0001, 0.004])
    assert d.tolist() == [1.0, 1.0, 1.0]


def test_d_within_sigma():
    d = _d([0.02, 0.024])          # 0.024 <= 1.2 * 0.02
    assert d[2] == 1.0


def test_d_between_sigma_and_rho():
    d = _d([0.02, 0.03, 0.059])    # 0.03 = 1.5 x; 0.059 < 2 x 0.03
    assert d[2] == 0.5 and d[3] == 0.5


def test_d_beyond_rho():
    d = _d([0.02, 0.05])           # 2.5 x
    assert d[2] == 0.0


def test_d_floor_for_jump_from_rest():
    # previous step 0.1 mm: compared with max(d_prev, 5 mm), so an 8 mm step is 1.6 x -> 0.5
    # and a 3 cm jump from rest is 6 x -> 0 (not 1, as a ratio to 0.1 mm would not be either)
    assert _d([0.0001, 0.008])[2] == 0.5
    assert _d([0.0001, 0.03])[2] == 0.0


def test_d_fps_scaling():
    # at 60 fps the floor is 2.5 mm per frame: a 4 mm step after rest is no longer "rest"
    assert _d([0.0, 0.004], fps=30)[2] == 1.0
    assert _d([0.0, 0.004], fps=60)[2] == 0.5      # 4 mm vs max(0, 2.5 mm): 1.6 x
    assert _d([0.0, 0.006], fps=60)[2] == 0.0      # 2.4 x


def test_d_sigma_rho_parameters():
    disp = [0.02, 0.035]           # 1.75 x
    assert _d(disp)[2] == 0.5
    assert _d(disp, sigma=1.8, rho=3.0)[2] == 1.0
    assert _d(disp, sigma=1.1, rho=1.5)[2] == 0.0


def test_d_missing_previous():
    p = _track([0.02, 0.02, 0.5])
    p[1] = np.nan
    d = S.score_d(p, 1.2, 2.0, 0.005, 30, np.isfinite(p).all(-1))[:, 0]
    assert d[0] == 1.0 and np.isnan(d[1]) and d[2] == 1.0   # no d_t: cannot judge
    assert d[3] == 0.0                                       # 0.5 m vs floor


def test_o_occlusion_tolerance_and_missing():
    z = np.array([2.0, 2.0, 2.0, 2.0])
    surf = np.array([1.80, 1.90, np.nan, 2.5])   # 20 cm in front, 10 cm, no reading, behind
    o = S.score_o(z, surf, 0.15, np.ones(4, bool))
    assert o.tolist() == [0.0, 1.0, 1.0, 1.0]
    assert S.score_o(z, surf, 0.25, np.ones(4, bool))[0] == 1.0


@pytest.mark.parametrize("deg,expect", [(0, 1.0), (60, 0.5), (90, 0.0), (180, 0.0)])
def test_f_angles(deg, expect):
    a = np.radians(deg)
    n = np.array([np.sin(a), 0.0, -np.cos(a)])      # at 0 deg facing the camera at origin
    f = S.score_f(n, np.array([0.0, 0.0, 2.0]), np.zeros(3), np.array(True))
    assert f == pytest.approx(expect, abs=1e-9)


def test_f_without_normal_is_half():
    f = S.score_f(np.full(3, np.nan), np.array([0.0, 0.0, 2.0]), np.zeros(3), np.array(True))
    assert f == 0.5


def test_combine_sums():
    t = S.combine(np.array(1.0), np.array(1.0), np.array(0.5), np.array(0.25))
    assert t["S1"] == 2.5 and t["S"] == 2.75
