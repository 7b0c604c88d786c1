"""Simulator: takes read back through the take reader, are deterministic, and their
skeleton streams relate to the ground truth the way the sensor model says."""
import os

import numpy as np
import pytest

from fusion.errors import TakeError
from fusion.readers import load_take
from fusion.sim import simulate
from fusion.take import TRACKED


@pytest.fixture(scope="module")
def small_take(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "take"
    info = simulate(out, "walk360", sensors=2, frames=20, seed=3, color=False,
                    image_scale=0.25)
    return out, info


def test_take_reads_back(small_take):
    out, info = small_take
    take = load_take(out)
    assert take.joint_set.name == "kinect_v1"
    assert [c.name for c in take.cameras] == ["cam1", "cam2"]
    for c in take.cameras:
        assert "depth" in c.streams
        assert c.extrinsics is None          # the fusion must register the rig itself
        assert 15 <= len(c.skeleton) <= 20
        d = c.read_depth(int(c.skeleton.frames[0]))
        assert d.dtype == np.uint16 and d.shape == (120, 160)
        assert (d > 0).mean() > 0.2
    for f in ("joints.csv", "rig.json", "cam1_frames.csv"):
        assert os.path.isfile(out / "ground_truth" / f)


def test_deterministic_per_seed(tmp_path):
    a = simulate(tmp_path / "a", "boxing", sensors=2, frames=12, seed=5, depth=False,
                 color=False)
    b = simulate(tmp_path / "b", "boxing", sensors=2, frames=12, seed=5, depth=False,
                 color=False)
    c = simulate(tmp_path / "c", "boxing", sensors=2, frames=12, seed=6, depth=False,
                 color=False)
    read = lambda p: (p / "cam1" / "skeleton.csv").read_text()
    assert read(tmp_path / "a") == read(tmp_path / "b")
    assert read(tmp_path / "a") != read(tmp_path / "c")


def test_refuses_non_empty_output(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(TakeError, match="not empty"):
        simulate(tmp_path / "x", "walk360", sensors=1, frames=5, depth=False, color=False)
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"
    # --force replaces an earlier take, but never deletes a folder that is not one
    with pytest.raises(TakeError, match="holds no take"):
        simulate(tmp_path / "x", "walk360", sensors=1, frames=5, depth=False, color=False,
                 force=True)
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"
    # a failed run leaves nothing behind
    with pytest.raises(TakeError):
        simulate(tmp_path / "y", "walk360", sensors=9, frames=5)
    assert not (tmp_path / "y").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["x"]


def _world_stream(take, gt, c):
    """Camera c's actor skeleton at its own frames, mapped to the world with the TRUE rig,
    and the truth at the same timestamps."""
    cam = take.cameras[c]
    s = cam.skeleton
    s.pick_actor()
    T = gt.camera_to_world(cam.name)
    w = s.actor_positions() @ T[:3, :3].T + T[:3, 3]
    return w, s.actor_states(), gt.at(s.timestamps_us), s


def test_back_facing_streams_are_mirrored_and_front_facing_are_not(tmp_path):
    from fusion.evaluate import load_ground_truth
    from fusion.sim import get_model
    out = tmp_path / "mirror"
    model = get_model("easy", glitch_rate=0.0, side_band_deg=0.0, drop_rate=0.0)
    simulate(out, "walk360", sensors=4, frames=30, seed=4, model=model, depth=False,
             color=False)
    take, gt = load_take(out), load_ground_truth(out)
    js = take.joint_set
    L = [js.index[n] for n in ("ShoulderLeft", "ElbowLeft", "HipLeft", "KneeLeft")]
    R = [js.mirror[i] for i in L]
    n_back = n_front = 0
    for c, cam in enumerate(take.cameras):
        w, st, truth, s = _world_stream(take, gt, c)
        rec = gt.frames(cam.name)
        assert np.array_equal(rec["frame"].astype(int), s.frames)
        for k in range(len(s)):
            if not np.isfinite(w[k, L]).all():
                continue
            d_same = np.linalg.norm(w[k, L] - truth[k, L], axis=1).mean()
            d_swap = np.linalg.norm(w[k, L] - truth[k, R], axis=1).mean()
            if rec["facing_deg"][k] > 120:
                n_back += 1
                assert rec["mirrored"][k] == 1
                assert d_swap < d_same            # actor's right labelled left
                assert (st[k, L] == TRACKED).mean() >= 0.5   # still reported TRACKED
            elif rec["facing_deg"][k] < 60:
                n_front += 1
                assert rec["mirrored"][k] == 0
                assert d_same < d_swap
    assert n_back >= 10 and n_front >= 10


def test_front_facing_noise_and_bias_match_the_model(tmp_path):
    from fusion.evaluate import load_ground_truth
    from fusion.sim import get_model
    out = tmp_path / "noise"
    model = get_model("normal", glitch_rate=0.0, noise_m=0.01, bias_towards_sensor_m=0.03)
    simulate(out, "walk360", sensors=4, frames=30, seed=8, model=model, depth=False,
             color=False)
    take, gt = load_take(out), load_ground_truth(out)
    res, along = [], []
    for c, cam in enumerate(take.cameras):
        w, st, truth, s = _world_stream(take, gt, c)
        rec = gt.frames(cam.name)
        pos = gt.camera_to_world(cam.name)[:3, 3]
        ok = (st == TRACKED) & (rec["facing_deg"] < 60)[:, None]
        d = (w - truth)[ok]
        ray = pos - truth[ok]
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        res.append(d)
        along.append((d * ray).sum(1))
    d, a = np.concatenate(res), np.concatenate(along)
    assert len(d) > 200
    assert 0.02 < np.median(a) < 0.04                   # pulled towards the sensor by ~3 cm
    assert 0.006 < np.std(a) < 0.02


def test_hidden_joints_are_inferred_with_larger_error(tmp_path):
    from fusion.evaluate import load_ground_truth
    from fusion.sim import get_model
    from fusion.take import INFERRED
    out = tmp_path / "hidden"
    simulate(out, "walk360", sensors=4, frames=40, seed=9, depth=False, color=False,
             model=get_model("normal", glitch_rate=0.0, side_band_deg=0.0))
    take, gt = load_take(out), load_ground_truth(out)
    e_t, e_i = [], []
    for c, cam in enumerate(take.cameras):
        w, st, truth, s = _world_stream(take, gt, c)
        rec = gt.frames(cam.name)
        front = (rec["mirrored"] == 0)[:, None]
        e = np.linalg.norm(w - truth, axis=-1)
        e_t.append(e[(st == TRACKED) & front])
        e_i.append(e[(st == INFERRED) & front])
    e_t, e_i = np.concatenate(e_t), np.concatenate(e_i)
    assert len(e_i) > 20
    assert np.median(e_i) > 2 * np.median(e_t)


def test_glitches_timing_and_fov(tmp_path):
    from fusion.sim import get_model
    out = tmp_path / "glitch"
    model = get_model("hard", glitch_rate=0.2, drop_rate=0.1, start_offset_max_s=0.5)
    simulate(out, "boxing", sensors=3, frames=40, seed=1, depth=False, color=False,
             model=model, radius=1.6)
    from fusion.evaluate import load_ground_truth
    take, gt = load_take(out), load_ground_truth(out)
    glitched = sum(gt.frames(c.name)["glitched_joints"].sum() for c in take.cameras)
    assert glitched > 0
    starts = [c.skeleton.timestamps_us[0] for c in take.cameras]
    assert max(starts) - min(starts) > 10_000              # cameras start apart
    assert any(len(c.skeleton) < 40 for c in take.cameras)  # dropped frames
    assert sum(t.dropped for t in take.timeline.timing) > 0
    # 1.6 m away a Kinect v1 cannot see the feet and head at once: NOT_TRACKED joints
    st = np.concatenate([c.skeleton.actor_states() for c in take.cameras])
    assert (st == 0).any()


def test_second_person_is_another_body_and_not_the_actor(tmp_path):
    from fusion.evaluate import load_ground_truth
    out = tmp_path / "two"
    simulate(out, "walk360", sensors=2, frames=40, seed=2, depth=False, color=False,
             second_person=True)
    take, gt = load_take(out), load_ground_truth(out)
    multi = 0
    for c, cam in enumerate(take.cameras):
        s = cam.skeleton
        if len(s.body_ids) > 1:
            multi += 1
            w, st, truth, _ = _world_stream(take, gt, c)
            e = np.nanmedian(np.linalg.norm(w - truth, axis=-1))
            assert e < 0.3         # pick_actor chose the actor, not the passer-by
    assert multi >= 1
