"""The orientation stage's take-long work in two chains side by side and its torso fronts
on coordinate planes: the numbers of the plain steps, with one worker or several, and an
error in the chain the other waits for raised (not a hang)."""
import importlib

import numpy as np
import pytest

from fusion import parallel
from fusion.engine import normals
from fusion.joints import KINECT_V1
from tests.core.test_fast_paths_late import _motion, _same

O = importlib.import_module("fusion.engine.robust.orientation")


def _take(rng, C=3, T=240):
    js = KINECT_V1
    base = _motion(rng, T=T)
    Pw = base[None] + 0.02 * rng.normal(size=(C, T, len(js), 3))
    valid = rng.random((C, T, len(js))) > 0.1
    Pw[~valid] = np.nan
    Pw[1, 20:30] = np.nan                                     # a sensor without a skeleton
    valid[1, 20:30] = False
    return js, Pw, valid


def _plain_torso_front(positions, js):
    """normals.torso_front as np.cross and np.linalg.norm of the (..., 3) vectors (the
    reference its coordinate planes reproduce)."""
    sl, sr = positions[..., js.named("shoulder_l"), :], positions[..., js.named("shoulder_r"), :]
    hl, hr = positions[..., js.named("hip_l"), :], positions[..., js.named("hip_r"), :]
    up = positions[..., js.named("neck"), :] - positions[..., js.named("root"), :]
    f = np.cross((sl - sr) + (hl - hr), up)
    with np.errstate(invalid="ignore", divide="ignore"):
        return f / np.linalg.norm(f, axis=-1, keepdims=True)


def test_torso_fronts_on_coordinate_planes_are_normals_torso_front():
    rng = np.random.default_rng(3)
    js, Pw, _ = _take(rng)
    Pw[0, 5, js.named("shoulder_l")] = Pw[0, 5, js.named("shoulder_r")]
    Pw[0, 5, js.named("hip_l")] = Pw[0, 5, js.named("hip_r")]  # no lateral: 0/0
    Pw[2, 7] = 0.0                                              # -0.0 and 0.0 products
    got, ref = normals.torso_front(Pw, js), _plain_torso_front(Pw, js)
    assert got.shape == ref.shape
    assert _same(got, ref)
    assert np.array_equal(np.signbit(got), np.signbit(ref))


@pytest.mark.parametrize("workers", [1, 2, 4])
def test_the_two_front_chains_are_the_plain_steps(monkeypatch, workers):
    monkeypatch.setattr(parallel, "WORKERS", workers)
    rng = np.random.default_rng(4)
    js, Pw, valid = _take(rng)
    fps, hold = 30.0, 4
    (up, vectors), (tf, htf, g, seg, resumed, pairs) = O._front_chains(
        Pw, valid, js, None, fps, 5, 0.3, 45.0, 15, hold)
    up0 = O.estimate_up(Pw, valid, js)
    tf0 = _plain_torso_front(Pw, js)
    e1, e2 = O._basis(up0)
    ref = O._line_front(tf0, e1, e2, 5, 0.3, 45.0, 15, hold, fps)
    assert _same(up, up0)
    for a, b in zip(vectors, O._cue_vectors(Pw, valid, js, up0, fps)):
        assert _same(a, b)
    assert _same(tf, tf0) and _same(htf, O._horizontal(tf0, up0))
    for a, b in zip((g, seg, resumed), ref):
        assert _same(a, b)
    assert _same(pairs, O._lateral_pairs(Pw, js))
    # a given up axis is used as given
    (up2, _), _ = O._front_chains(Pw, valid, js, [0.0, 1.0, 0.0], fps, 5, 0.3, 45.0, 15, hold)
    assert _same(up2, np.array([0.0, 1.0, 0.0]))


@pytest.mark.parametrize("workers", [1, 2])
def test_an_error_in_the_up_axis_is_raised_not_waited_on(monkeypatch, workers):
    monkeypatch.setattr(parallel, "WORKERS", workers)

    def boom(*a):
        raise RuntimeError("up axis")
    monkeypatch.setattr(O, "estimate_up", boom)
    rng = np.random.default_rng(5)
    js, Pw, valid = _take(rng, T=60)
    with pytest.raises(RuntimeError, match="up axis"):
        O._front_chains(Pw, valid, js, None, 30.0, 5, 0.3, 45.0, 15, 4)


def test_orientation_of_an_empty_take():
    js = KINECT_V1
    out = O.orientation(np.zeros((0, 5, len(js), 3)), np.zeros((0, 5, len(js)), bool), js)
    assert out["mirrored"].shape == (0, 5) and out["segments"] == []
    assert _same(out["up"], np.array([0.0, 1.0, 0.0]))


def _cue_vectors_reference(Pw, valid, js, up, fps):
    """The plain (C, T, 3) expressions of the legs' vectors (the rest as _cue_vectors)."""
    hz = lambda v: O._horizontal(v, up)                          # noqa: E731
    feet, knees = [], []
    for side in ("l", "r"):
        a, f = js.named("ankle_" + side), js.named("foot_" + side)
        feet.append(hz(Pw[:, :, f] - Pw[:, :, a]))
        k = js.parents[a]
        h = js.parents[k]
        knees.append(hz(Pw[:, :, k] - 0.5 * (Pw[:, :, h] + Pw[:, :, a])))
    return O._nanmean2(*feet), O._nanmean2(*knees)


def test_legs_vectors_and_up_axis_on_coordinate_planes_are_the_plain_ones():
    rng = np.random.default_rng(6)
    js, Pw, valid = _take(rng)
    up = O.estimate_up(Pw, valid, js)
    root, neck = js.named("root"), js.named("neck")
    ok = valid[..., root] & valid[..., neck]
    v = (Pw[..., neck, :] - Pw[..., root, :])[ok]
    m = (v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)).mean(axis=0)
    assert _same(up, m / np.linalg.norm(m))
    got = O._cue_vectors(Pw, valid, js, up, 30.0)
    for a, b in zip(got[:2], _cue_vectors_reference(Pw, valid, js, up, 30.0)):
        assert _same(a, b)


@pytest.mark.parametrize("js_name", ["KINECT_V1", "KINECT_V2", "AZURE_KINECT"])
def test_lateral_pairs_by_runs_of_joints_are_the_gathered_differences(js_name):
    import fusion.joints as JN
    js = getattr(JN, js_name, None)
    if js is None:
        pytest.skip(f"no joint set {js_name}")
    rng = np.random.default_rng(7)
    Pw = rng.normal(size=(3, 50, len(js), 3))
    Pw[0, 3:9] = np.nan
    mi = np.asarray(js.mirror)
    pairs = [j for j in range(len(mi)) if mi[j] > j]
    sl = js.named("shoulder_l")
    lefts = np.array([j if (j == sl or "left" in js.names[j].lower()) else mi[j]
                      for j in pairs])
    ref = Pw[:, :, lefts] - Pw[:, :, mi[lefts]]
    assert _same(O._lateral_pairs(Pw, js), ref)
    assert O._runs([1, 2, 3, 7, 8], [4, 5, 9, 10, 11]) == [(0, 2), (2, 3), (3, 5)]
