"""Lean keys (fusion/keyreduce.py): the reduced keys play back within the tolerance of the
full bake (checked here with an independent playback: np.interp per F-curve, Blender's
quaternion normalisation, forward kinematics), still and linear stretches lose their keys,
noise above the tolerance keeps them."""
import numpy as np
import pytest

from fusion import armature as A
from fusion import keyreduce as K
from fusion.errors import TakeError
from fusion.joints import KINECT_V1, KINECT_V2
from fusion.sim.motion import walk360


def _independent_points(b, plan):
    """Heads and tails as Blender plays the reduced keys back, computed without keyreduce's
    own interpolation: one np.interp per F-curve component."""
    T, J = b.n_frames, len(b.rig.names)
    t = np.arange(T)
    q = np.zeros_like(b.quaternions)
    loc = b.locations.copy()
    for j in range(J):
        for k in range(4):
            fr = plan.rotation[j]
            q[:, j, k] = np.interp(t, fr, b.quaternions[fr, j, k])
        if len(plan.location[j]):
            for k in range(3):
                fr = plan.location[j]
                loc[:, j, k] = np.interp(t, fr, b.locations[fr, j, k])
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    M = A.forward_kinematics(b.rig, q, loc)
    L = np.linalg.norm(b.rig.tails - b.rig.heads, axis=-1)
    heads = M[..., :3, 3]
    return np.concatenate([heads, heads + M[..., :3, 1] * L[None, :, None]], axis=1)


def _max_err(b, plan):
    full = _independent_points(b, K.KeyPlan(
        [np.arange(b.n_frames)] * len(b.rig.names),
        [np.arange(b.n_frames) if len(x) else x for x in plan.location], 0, 0, b.n_frames, 0))
    return float(np.linalg.norm(_independent_points(b, plan) - full, axis=-1).max())


def _walk_positions(js, n=240, fps=30.0):
    m = walk360(n, fps=fps)
    return m.joints(js)


@pytest.fixture(scope="module")
def walk_bake():
    return A.bake(_walk_positions(KINECT_V2), KINECT_V2)


def _check_plan(b, plan, tol):
    T = b.n_frames
    for fr in list(plan.rotation) + [x for x in plan.location if len(x)]:
        assert fr[0] == 0 and fr[-1] == T - 1 and (np.diff(fr) > 0).all()
    keyed = set(b.keyed_locations())
    assert all(bool(len(plan.location[j])) == (j in keyed) for j in range(len(b.rig.names)))
    err = _max_err(b, plan)
    assert err <= tol * (1 + 1e-9), f"reduced keys are {err * 1000:.3f} mm off (tol {tol})"
    assert abs(err - plan.max_error) < 1e-9, (err, plan.max_error)
    return err


@pytest.mark.parametrize("tol", [0.001, 0.005])
def test_noise_free_walk_within_tolerance_and_fewer_keys(walk_bake, tol):
    plan = K.reduce_keys(walk_bake, tol)
    _check_plan(walk_bake, plan, tol)
    frac = plan.n_keys / plan.n_keys_full(walk_bake)
    print(f"walk360 noise-free, {tol * 1000:.0f} mm: {frac:.1%} of the keys")
    assert frac < (0.6 if tol == 0.001 else 0.35), frac


def test_whatever_the_budget_split_the_bound_holds(walk_bake):
    """share only moves work between the two steps: the exact check repairs the rest."""
    for share in (1.0, 0.3):
        plan = K.reduce_keys(walk_bake, 0.001, share=share)
        _check_plan(walk_bake, plan, 0.001)


def test_still_and_linear_stretches_lose_their_keys():
    """A pose held for 40 frames, then a constant-speed glide: no key inside either, except
    where one stretch turns into the next."""
    js = KINECT_V1
    rest = _walk_positions(js, n=2)[0]
    T = 80
    P = np.repeat(rest[None], T, axis=0)
    glide = np.clip(np.arange(T) - 39, 0, None) * 0.01          # 1 cm a frame along x
    P[..., 0] += glide[:, None]
    b = A.bake(P, js)
    plan = K.reduce_keys(b, 0.001)
    _check_plan(b, plan, 0.001)
    root = js.names.index("HipCenter")
    assert list(plan.location[root]) == [0, 39, T - 1], plan.location[root]
    assert all(len(r) == 2 for r in plan.rotation), [len(r) for r in plan.rotation]
    assert plan.n_keys < 0.05 * plan.n_keys_full(b)


def test_noise_above_tolerance_keeps_the_keys():
    """Jitter of 5 mm on every joint cannot be interpolated within 1 mm: nearly every key
    stays, and the bound still holds."""
    js = KINECT_V1
    rng = np.random.default_rng(0)
    P = _walk_positions(js, n=90) + rng.normal(scale=0.005, size=(90, len(js), 3))
    b = A.bake(P, js)
    plan = K.reduce_keys(b, 0.001)
    _check_plan(b, plan, 0.001)
    assert plan.n_keys > 0.8 * plan.n_keys_full(b)


def test_rotations_only_bake():
    """residuals=False keys the root's location only; the plan follows."""
    js = KINECT_V1
    b = A.bake(_walk_positions(js, n=120), js, residuals=False)
    plan = K.reduce_keys(b, 0.001)
    _check_plan(b, plan, 0.001)
    assert sum(1 for x in plan.location if len(x)) == 1


def test_interpolate_matches_np_interp():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(50, 3))
    fr = np.array([0, 3, 4, 17, 30, 49])
    got = K.interpolate(fr, v)
    want = np.stack([np.interp(np.arange(50), fr, v[fr, k]) for k in range(3)], axis=1)
    assert np.allclose(got, want, atol=1e-12)


def test_short_and_bad_input():
    js = KINECT_V1
    P = _walk_positions(js, n=2)
    b = A.bake(P, js)
    plan = K.reduce_keys(b)
    assert plan.max_error == 0 and all(list(r) == [0, 1] for r in plan.rotation)
    b1 = A.bake(P[:1], js)
    assert all(list(r) == [0] for r in K.reduce_keys(b1).rotation)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(TakeError, match="tolerance"):
            K.reduce_keys(b, bad)
    with pytest.raises(TakeError, match="share"):
        K.reduce_keys(b, 0.001, share=0.0)
