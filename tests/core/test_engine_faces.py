"""Face gating on real photos: the astronaut test face pasted near / far from a projected head,
on real RGB-D colour frames as backgrounds; the sequence sanity checks, gap filling,
continuity and fallback on hand-built arrays."""
import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
skdata = pytest.importorskip("skimage.data")

from fusion.take import Camera, Intrinsics, SkeletonStream
from fusion.engine import faces as F
from fusion.engine import front as Fr

KC = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
# the Haar frontal rectangle of skimage's astronaut photo, (x, y, w, h)
ASTRO_FACE = (177, 67, 93, 93)


@pytest.fixture(scope="module")
def face_patch():
    img = np.ascontiguousarray(skdata.astronaut()[:, :, ::-1])
    x, y, w, h = ASTRO_FACE
    m = int(0.35 * w)                   # the head around the face rectangle
    return img[max(0, y - m):y + h + m, max(0, x - m):x + w + m]


@pytest.fixture(scope="module")
def backgrounds(shared_data):
    out = []
    for p in sorted((shared_data / "rgbd" / "color").glob("*.jpg"))[:3]:
        im = cv2.imread(str(p))
        assert im is not None
        out.append(cv2.resize(im, (640, 480)))
    return out


@pytest.fixture(scope="module")
def detector():
    return F.FaceDetector()


def _camera():
    s = SkeletonStream(np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1, np.int64),
                       np.zeros((1, 1, 20, 3)), np.zeros((1, 1, 20), np.int8),
                       np.ones((1, 1), bool))
    d2c = np.eye(4)
    d2c[0, 3] = -0.025
    return Camera("c", s, Intrinsics(640, 480, 585.0, 585.0, 319.5, 239.5), KC, d2c)


def _paste(bg, patch, centre, size):
    out = bg.copy()
    p = cv2.resize(patch, (int(size), int(size)))
    x0, y0 = int(centre[0] - size / 2), int(centre[1] - size / 2)
    out[y0:y0 + p.shape[0], x0:x0 + p.shape[1]] = p
    return out


def test_face_near_projected_head_found(face_patch, backgrounds, detector):
    cam = _camera()
    head = np.array([0.1, 0.35, 2.2])           # depth camera space
    uv, hp = F.head_in_color(cam, head)
    assert 0 < uv[0] < 640 and 0 < uv[1] < 480
    assert hp == pytest.approx(0.25 / 2.2 * 525, rel=0.01)
    hits = 0
    for bg in backgrounds:
        img = _paste(bg, face_patch, uv, 1.2 * hp)
        cand = detector.detect(img, uv, hp, 2.5)
        if np.isfinite(cand[0, 0]):
            hits += 1
            assert np.hypot(cand[0, 0], cand[0, 1]) < 0.5     # centred on the head
            assert 0.3 < cand[0, 2] < 1.6
    assert hits == len(backgrounds)
    ok = F.accept_candidates(cand[None, None], 1.0, 2.0, 0.75)
    assert ok.all()


def test_face_far_from_head_rejected(face_patch, backgrounds, detector):
    cam = _camera()
    uv, hp = F.head_in_color(cam, np.array([0.1, 0.35, 2.2]))
    img = _paste(backgrounds[0], face_patch, (uv[0] + 3.0 * hp, uv[1] + 0.5 * hp), 1.2 * hp)
    # the default region (2.5 head sizes) does not even reach it
    assert not np.isfinite(detector.detect(img, uv, hp, 2.5)).any()
    # searched in a much larger region it is found, and the distance check rejects it
    cand = detector.detect(img, uv, hp, 8.0)
    assert np.isfinite(cand[0, 0]) and np.hypot(cand[0, 0], cand[0, 1]) > 2.5
    assert not F.accept_candidates(cand[None, None], 1.0, 2.0, 0.75).any()
    # a whole-frame search finds it: the region search is what kills the false positive
    assert len(detector.detect_full(img)) >= 1


def test_no_face_on_real_background(backgrounds, detector):
    cam = _camera()
    uv, hp = F.head_in_color(cam, np.array([0.1, 0.35, 2.2]))
    for bg in backgrounds:
        assert not np.isfinite(detector.detect(bg, uv, hp, 2.5)).any()


def _cand(C, T, found, size=0.7):
    c = np.full((C, T, F.MAX_CANDIDATES, 4), np.nan, np.float32)
    for (ci, t) in found:
        c[ci, t, 0] = (0.05, -0.1, size, 0)
    return c


def test_size_and_position_statistics():
    c = _cand(1, 20, [(0, t) for t in range(20)])
    c[0, 5, 0, 2] = 0.1             # far too small for this sequence
    c[0, 6, 0, 2] = 3.0             # far too large (and beyond max_dist it is not)
    c[0, 7, 0, :2] = (0.6, 0.6)     # within max_dist 1.0 but far from the typical offset
    ok = F.accept_candidates(c, 1.0, 2.0, 0.5)[0]
    assert not ok[5] and not ok[6] and not ok[7] and ok[[0, 4, 8, 19]].all()


def test_gap_filling():
    found = np.zeros((2, 12), bool)
    found[0, [0, 1, 4, 5, 9]] = True      # gap of 2 (filled), gap of 3 (not)
    found[1, [3]] = True                  # nothing before: no fill
    g = F.fill_gaps(found, 2)
    assert g[0].tolist() == [False, False, True, True] + [False] * 8
    assert not g[1].any()
    assert not F.fill_gaps(found, 0).any()
    assert F.fill_gaps(found, 3)[0, 6:9].all()


def _views():
    # sensor 0 at -z, 1 at +x, 2 at +z (seen from the actor's root)
    view = np.zeros((3, 6, 3))
    view[0] = [0, 0, -1.0]
    view[1] = [1.0, 0, 0]
    view[2] = [0, 0, 1.0]
    return view


def test_continuity():
    C, T = 3, 6
    faced = np.zeros((C, T), bool)
    faced[0, :2] = True                   # face of sensor 0 lost after frame 1
    faced[1, 4] = True                    # the actor has turned to sensor 1 by frame 4
    reasons = np.where(faced, F.FACE, F.NONE).astype(np.int8)
    front = np.zeros((T, 3))
    front[:] = [0, 0, -1.0]               # the actor faces sensor 0 ...
    front[4:] = [1.0, 0, 0]               # ... and sensor 1 from frame 4
    out, fr = Fr.continuity_and_fallback(faced, reasons, front, np.ones(T, bool), _views(),
                                        np.ones((C, T), bool), 0.0, 0.05)
    assert out[0].tolist() == [True, True, True, True, False, False]
    assert reasons[0, 2] == F.CONTINUITY and reasons[0, 3] == F.CONTINUITY
    assert reasons[1, 4] == F.FACE and reasons[1, 5] == F.CONTINUITY and not out[2].any()
    assert np.allclose(fr, front)


def test_continuity_limit_then_fallback():
    C, T = 3, 6
    faced = np.zeros((C, T), bool)
    faced[1, 0] = True
    reasons = np.where(faced, F.FACE, F.NONE).astype(np.int8)
    front = np.full((T, 3), np.nan)
    front[0] = [0.6, 0, -0.8]             # the actor faces between sensors 0 and 1 (nearer 0)
    fresh = np.zeros(T, bool)
    fresh[0] = True                       # ... measured in frame 0 only: later it is stale
    out, _ = Fr.continuity_and_fallback(faced, reasons, front, fresh, _views(),
                                       np.ones((C, T), bool), 0.0, 0.05, max_frames=2)
    assert reasons[1, 1:3].tolist() == [F.CONTINUITY] * 2
    # continuity ends after 2 frames; then the sensor best facing the front is the fallback
    assert reasons[0, 3] == F.FALLBACK and not out[1, 3:].any() and not out[2].any()
    # ... and, faced in the previous frame, it stays by continuity (up to the limit again)
    assert out[0, 3:].all() and reasons[0, 4] == F.CONTINUITY


def test_fallback_prefers_sensors_that_agree_with_the_front():
    C, T = 3, 2
    faced = np.zeros((C, T), bool)
    reasons = np.zeros((C, T), np.int8)
    front = np.tile([0.6, 0, -0.8], (T, 1))   # sensor 0 matches best
    prefer = np.ones((C, T), bool)
    prefer[0, 1] = False                      # ... but its skeleton is mirrored in frame 1
    out, _ = Fr.continuity_and_fallback(faced, reasons, front, np.zeros(T, bool),
                                       _views()[:, :T], np.ones((C, T), bool), 0.0, 0.05,
                                       max_frames=0, prefer=prefer)
    assert out[:, 0].tolist() == [True, False, False]
    assert out[:, 1].tolist() == [False, True, False] and reasons[1, 1] == F.FALLBACK
    # when no preferred sensor is available, any available one is still taken (no hole)
    prefer[:, 1] = False
    reasons[:] = 0
    out, _ = Fr.continuity_and_fallback(faced, reasons, front, np.zeros(T, bool),
                                       _views()[:, :T], np.ones((C, T), bool), 0.0, 0.05,
                                       max_frames=0, prefer=prefer)
    assert out[:, 1].tolist() == [True, False, False]


def test_fallback_without_any_front():
    faced = np.zeros((2, 3), bool)
    reasons = np.zeros((2, 3), np.int8)
    out, _ = Fr.continuity_and_fallback(faced, reasons, np.full((3, 3), np.nan),
                                       np.zeros(3, bool), np.zeros((2, 3, 3)),
                                       np.ones((2, 3), bool), 0.0, 0.05)
    assert out.all() and (reasons == F.FALLBACK).all()


def _turn(T, deg_per_frame, start_deg=0.0):
    """Unit fronts in the x-z plane turning by deg_per_frame (0 deg: -z, towards sensor 0)."""
    a = np.radians(start_deg + deg_per_frame * np.arange(T))
    return np.stack([np.sin(a), np.zeros(T), -np.cos(a)], -1)


def test_track_front_follows_a_turn_through_mirrored_skeletons():
    # The actor turns 360 degrees in 72 frames; sensor 0 at -z sees the face in frames 0-9
    # only. Each sensor's torso line is right but its sign is flipped (mirrored fit) on the
    # frames the actor shows it their back: the tracked front ignores the sign and follows.
    C, T = 3, 72
    truth = _turn(T, 5.0)
    views = np.zeros((C, T, 3))
    views[0], views[1], views[2] = [0, 0, -1.0], [1.0, 0, 0], [0, 0, 1.0]
    axes = np.repeat(truth[None], C, axis=0)
    back = np.einsum("ctk,tk->ct", views, truth) < 0
    axes[back] *= -1                                     # mirrored: torso normal flipped
    found = np.zeros((C, T), bool)
    found[0, :10] = True
    front, fresh = Fr.track_front(axes, np.ones((C, T), bool), found, views)
    assert fresh.all()
    assert np.allclose(front, truth)
    # the voted front (front_tracking off) knows the front only where a face is found
    voted, vfresh = Fr.voted_front(found, np.ones((C, T), bool), axes)
    assert vfresh.sum() == 10 and np.isnan(voted[10:]).all()


def test_track_front_sign_from_faces_and_backwards_before_the_first():
    C, T = 2, 8
    truth = _turn(T, 4.0, start_deg=100.0)   # facing away from sensor 0, towards sensor 1
    views = np.zeros((C, T, 3))
    views[0], views[1] = [0, 0, -1.0], [1.0, 0, 0]
    axes = -np.repeat(truth[None], C, axis=0)           # every sign wrong: only the line counts
    found = np.zeros((C, T), bool)
    found[1, 5] = True                                  # one face, late in the take
    front, fresh = Fr.track_front(axes, np.ones((C, T), bool), found, views)
    assert np.allclose(front, truth) and fresh.all()    # frames 0-4 tracked backwards
    # no face at all: the sign is unknown, nothing is claimed
    front, fresh = Fr.track_front(axes, np.ones((C, T), bool), np.zeros((C, T), bool), views)
    assert np.isnan(front).all() and not fresh.any()


def test_track_front_holds_through_glitches_and_gaps():
    C, T = 1, 6
    truth = _turn(T, 2.0)
    views = np.zeros((C, T, 3))
    views[0] = [0, 0, -1.0]
    axes = truth[None].copy()
    axes[0, 2] = [1.0, 0, 0]                 # a glitched torso: 86 degrees off, not believed
    avail = np.ones((C, T), bool)
    avail[0, 4] = False                      # a dropped frame: nothing measured
    found = np.zeros((C, T), bool)
    found[0, 0] = True
    front, fresh = Fr.track_front(axes, avail, found, views, max_turn_deg=60.0)
    assert fresh.tolist() == [True, True, False, True, False, True]
    assert np.allclose(front[2], front[1]) and np.allclose(front[4], front[3])
    assert np.allclose(front[[0, 1, 3, 5]], truth[[0, 1, 3, 5]])


def test_drop_isolated():
    found = np.zeros((2, 12), bool)
    found[0, [1, 6, 8]] = True            # 1 alone; 6 and 8 support each other (window 3)
    found[1, [0]] = True
    out = F.drop_isolated(found, 3, 2)
    assert np.flatnonzero(out[0]).tolist() == [6, 8] and not out[1].any()
    assert (F.drop_isolated(found, 3, 1) == found).all()
    short = np.array([[True, True, False]])  # a take shorter than the window
    assert F.drop_isolated(short, 3, 2).tolist() == [[True, True, False]]


def test_continuity_cap_counts_only_stale_frames():
    # Sensor 0 loses its face for 4 frames while the front is still measured every frame:
    # the cap of 2 stale frames does not cut its continuity.
    C, T = 2, 6
    faced = np.zeros((C, T), bool)
    faced[0, 0] = True
    reasons = np.where(faced, F.FACE, F.NONE).astype(np.int8)
    front = np.tile([0.3, 0, -0.95], (T, 1))   # the actor faces sensor 0 (at -z), a bit towards 1
    view = _views()[:2]
    out, _ = Fr.continuity_and_fallback(faced, reasons, front, np.ones(T, bool), view,
                                       np.ones((C, T), bool), 0.0, 0.05, max_frames=2)
    assert out[0].all() and (reasons[0, 1:] == F.CONTINUITY).all()
    # with the front held (stale) after frame 0 the same cap ends continuity after 2 frames
    reasons = np.where(faced, F.FACE, F.NONE).astype(np.int8)
    fresh = np.zeros(T, bool)
    fresh[0] = True
    out, _ = Fr.continuity_and_fallback(faced, reasons, front, fresh, view,
                                       np.ones((C, T), bool), 0.0, 0.05, max_frames=2)
    assert reasons[0, 1:3].tolist() == [F.CONTINUITY] * 2 and reasons[0, 3] != F.CONTINUITY


def test_mirror_check():
    C, T = 3, 4
    faced = np.ones((C, T), bool)
    faced[2] = False                               # not a candidate: never flagged
    torso = np.zeros((C, T, 3))
    torso[0] = [0, 0, -1.0]                        # agrees with the actor's front
    torso[1] = [0, 0, -1.0]
    torso[1, 2] = [0, 0, 1.0]                      # sensor 1 flipped in frame 2
    torso[2] = [0, 0, 1.0]
    front = np.full((T, 3), np.nan)
    front[0] = [0, 0, -1.0]                        # later frames: the last known front stands in
    flip = Fr.mirrored_candidates(faced, torso, front)
    assert np.argwhere(flip).tolist() == [[1, 2]]
    # a frame whose every candidate looks mirrored keeps them (the front is the doubtful part)
    torso[0, 3] = torso[1, 3] = [0, 0, 1.0]
    assert not Fr.mirrored_candidates(faced, torso, front)[:, 3].any()
    # ... unless asked for every mirrored one (the fallback's and the un-mirroring's view)
    assert Fr.mirrored_candidates(faced, torso, front, keep_all=False)[:, 3].tolist() == \
        [True, True, False]
    # no front ever known: nothing is flagged
    assert not Fr.mirrored_candidates(faced, torso, np.full((T, 3), np.nan)).any()


class _FakeCascade:
    """detectMultiScale answering a fixed rectangle in the coordinates of the image it is
    given (its centre, side ``frac`` of the width), once per image orientation asked."""

    def __init__(self, frac, answer=True):
        self.frac, self.answer, self.calls = frac, answer, []

    def detectMultiScale(self, img, **kw):
        self.calls.append((img.shape, kw["minSize"], kw["maxSize"]))
        if not self.answer or len(self.calls) > 1:
            return ()
        H, W = img.shape[:2]
        w = int(round(self.frac * W))
        return np.array([[(W - w) // 2, (H - w) // 2, w, w]])


def test_profile_search_on_the_shrunk_crop_maps_back(detector, monkeypatch):
    # The profile cascades see the crop shrunk by 20/24; a rectangle they find must come
    # back in full-crop terms: centred on the head, the same fraction of the crop.
    import copy
    det = copy.copy(detector)
    det.frontal = _FakeCascade(0.0, answer=False)
    det.profile = _FakeCascade(0.2)
    img = np.full((480, 640, 3), 128, np.uint8)
    uv, hp = np.array([320.0, 200.0]), 56.0            # no resampling: head = HEAD_PX
    cand = det.detect(img, uv, hp, 2.5)
    assert cand[0, 3] == F.KIND_PROFILE and np.isnan(cand[1]).all()
    crop_side = 2 * int(0.5 * 2.5 * hp) + 1            # the crop the detector cut
    assert abs(cand[0, 0]) < 0.05 and abs(cand[0, 1]) < 0.05
    assert cand[0, 2] == pytest.approx(0.2 * crop_side / hp, rel=0.06)
    (shape1, mn1, mx1), (shape2, mn2, mx2) = det.profile.calls
    assert shape1 == shape2 and shape1[1] == round(crop_side * F.PROFILE_RESAMPLE)
    assert mn1[0] >= 20 and mx1[0] == round(F.MAX_SIZE * F.HEAD_PX * shape1[1] / crop_side)
    # the flipped pass maps x back mirrored: a rectangle left of centre comes back right
    det.profile = _FakeCascade(0.2)
    det.profile.detectMultiScale = lambda im, **kw: (
        () if not hasattr(det, "_n") and not setattr(det, "_n", 1) else
        np.array([[2, (im.shape[0] - 20) // 2, 20, 20]]))
    cand = det.detect(img, uv, hp, 2.5)
    assert cand[0, 3] == F.KIND_PROFILE_FLIPPED and cand[0, 0] > 0.5


def test_track_front_profile_face_does_not_flip_the_sign():
    # The actor faces sensor 0 (-z) throughout; sensor 1 (+x) finds a profile face in frame 3.
    # Its view is at right angles to the front, and with a little noise on the torso line
    # front . view is slightly negative: that must not turn the front around.
    C, T = 2, 6
    truth = np.tile([0.0, 0, -1.0], (T, 1))
    views = np.zeros((C, T, 3))
    views[0], views[1] = [0, 0, -1.0], [1.0, 0, 0]
    axes = np.repeat(truth[None], C, axis=0)
    axes[:, 3] = [-0.05, 0, -0.9987]                   # noise: tilted away from sensor 1
    found = np.zeros((C, T), bool)
    found[0, 0] = True
    found[1, 3] = True
    front, fresh = Fr.track_front(axes, np.ones((C, T), bool), found, views)
    assert (front[:, 2] < -0.99).all() and fresh.all()
    # a profile face alone cannot start the tracking; the later frontal face does, and the
    # frames before it are tracked backwards
    found[0, 0] = False
    found[0, 4] = True
    front, _ = Fr.track_front(axes, np.ones((C, T), bool), found, views)
    assert (front[:, 2] < -0.99).all()
    # a clear contradiction (a face on the sensor behind the tracked front) does override
    found[:] = False
    found[0, 0] = True
    views3 = np.concatenate([views, np.zeros((1, T, 3))])
    views3[2] = [0, 0, 1.0]                             # sensor 2 behind the actor
    axes3 = np.repeat(truth[None], 3, axis=0)
    f3 = np.zeros((3, T), bool)
    f3[0, 0] = True
    f3[2, 4] = True                                     # the actor has turned to sensor 2
    front, _ = Fr.track_front(axes3, np.ones((3, T), bool), f3, views3)
    assert front[3, 2] < -0.99 and front[4, 2] > 0.99
