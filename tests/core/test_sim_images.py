"""Simulated depth and colour frames: joints land on the body, the face is where Haar finds
it when the actor faces the sensor and nowhere near the head when they face away."""
import numpy as np
import pytest

from fusion.evaluate import load_ground_truth
from fusion.readers import load_take
from fusion.sim import simulate, get_model
from fusion.take import TRACKED

cv2 = pytest.importorskip("cv2")


def _cam_points(gt, name, world):
    T = np.linalg.inv(gt.camera_to_world(name))
    return world @ T[:3, :3].T + T[:3, 3]


@pytest.fixture(scope="module")
def quiet_take(tmp_path_factory):
    out = tmp_path_factory.mktemp("img") / "take"
    model = get_model("easy", color_noise=0.0, glitch_rate=0.0)
    simulate(out, "walk360", sensors=2, frames=8, seed=11, model=model, image_scale=0.25,
             color_scale=0.5)
    return out


def test_tracked_joints_land_on_the_body_in_depth(quiet_take):
    take = load_take(quiet_take)
    js = take.joint_set
    torso = [js.index[n] for n in ("HipCenter", "Spine", "ShoulderCenter", "Head")]
    gaps, background = [], []
    for cam in take.cameras:
        s = cam.skeleton
        K = cam.depth_intrinsics
        for r in range(len(s)):
            d = cam.read_depth(int(s.frames[r])).astype(float) / 1000
            p = s.actor_positions()[r]
            st = s.actor_states()[r]
            for j in torso:
                if st[j] != TRACKED:
                    continue
                u, v = np.round(K.project(p[j])).astype(int)
                z = d[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]
                z = z[z > 0]
                if z.size:
                    gaps.append(p[j, 2] - np.median(z))
                    background.append(np.median(z) > 3.0)
    gaps = np.array(gaps)
    assert len(gaps) > 30
    # the joint sits behind the visible surface, a few cm inside the body
    assert -0.08 < np.median(gaps) < 0.2
    assert np.mean(np.abs(gaps) < 0.3) > 0.9
    assert not any(background)


def test_joints_land_on_the_body_in_colour(quiet_take):
    take = load_take(quiet_take)
    js = take.joint_set
    spine, hip = js.index["Spine"], js.index["HipCenter"]
    shirt = trousers = n = 0
    for cam in take.cameras:
        s = cam.skeleton
        K = cam.color_K
        for r in range(len(s)):
            img = cam.read_color(int(s.frames[r])).astype(int)
            p = cam.depth_to_color_points(s.actor_positions()[r])
            for j, want in ((spine, "shirt"), (hip, "trousers")):
                if s.actor_states()[r][j] != TRACKED:
                    continue
                u, v = np.round(K.project(p[j])).astype(int)
                b, g, rr = img[v, u]
                n += 1
                if want == "shirt" and b > rr + 40:        # the blue shirt
                    shirt += 1
                if want == "trousers" and max(b, g, rr) < 100:   # dark trousers
                    trousers += 1
    assert n > 10
    assert (shirt + trousers) / n > 0.85


def test_haar_finds_the_face_only_when_facing(tmp_path):
    pytest.importorskip("skimage")
    out = tmp_path / "faces"
    # a quick full turn seen by 4 sensors gives every facing angle in a few frames
    simulate(out, "walk360", sensors=4, frames=10, seed=2, depth=False,
             model=get_model("easy", glitch_rate=0.0))
    gt = load_ground_truth(out)
    take = load_take(out)
    casc = cv2.CascadeClassifier(cv2.data.haarcascades +
                                 "haarcascade_frontalface_default.xml")
    head = gt.joint_set.index["Head"]
    front, back = [], []
    for cam in take.cameras:
        rec = gt.frames(cam.name)
        truth = gt.at(rec["timestamp_us"])
        p = cam.depth_to_color_points(_cam_points(gt, cam.name, truth[:, head]))
        uv = cam.color_K.project(p)
        for k, fr in enumerate(rec["frame"].astype(int)):
            img = cv2.cvtColor(cam.read_color(fr), cv2.COLOR_BGR2GRAY)
            u, v = uv[k].astype(int)
            roi = img[max(v - 50, 0):v + 50, max(u - 50, 0):u + 50]
            roi = cv2.resize(roi, None, fx=2, fy=2)
            found = len(casc.detectMultiScale(roi, 1.1, 3)) > 0
            a = rec["facing_deg"][k]
            if a < 20:
                front.append(found)
            elif a > 110:
                back.append(found)
    assert len(front) >= 3 and len(back) >= 8
    assert np.mean(front) >= 0.7
    assert not any(back)


def test_inferred_joints_are_behind_the_rendered_surface(quiet_take):
    from fusion.take import INFERRED
    take, gt = load_take(quiet_take), load_ground_truth(quiet_take)
    inf_gap, trk_gap = [], []
    for cam in take.cameras:
        s = cam.skeleton
        s.pick_actor()
        rec = gt.frames(cam.name)
        truth = _cam_points(gt, cam.name, gt.at(s.timestamps_us))
        K = cam.depth_intrinsics
        for r in range(len(s)):
            if rec["mirrored"][r]:
                continue
            d = cam.read_depth(int(s.frames[r])).astype(float) / 1000
            for j, st in enumerate(s.actor_states()[r]):
                u, v = np.round(K.project(truth[r, j])).astype(int)
                if not (0 <= u < K.width and 0 <= v < K.height):
                    continue
                z = d[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]
                z = z[z > 0]
                if not z.size:
                    continue
                gap = truth[r, j, 2] - np.median(z)     # > 0: the surface is in front
                (inf_gap if st == INFERRED else trk_gap if st == TRACKED else []).append(gap)
    inf_gap, trk_gap = np.array(inf_gap), np.array(trk_gap)
    assert len(inf_gap) >= 5 and len(trk_gap) > 50
    # hidden joints: something else of the body is well in front of them in the depth frame
    assert np.mean(inf_gap > 0.08) > 0.8
    # tracked joints: the visible surface is the joint's own body part, just in front
    assert np.mean(trk_gap < 0.15) > 0.9
