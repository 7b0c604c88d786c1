"""Foot contacts that adapt to the take's noise (fusion.cleanup.feet: adaptive_contacts,
seed_noise, foot_floor, anchor_radius): a noisier sensor's planted foot is still found and
held at one spot, and a shuffle is still left as measured."""
import numpy as np

from fusion.cleanup import feet as FT
from tests.core.standing_pose import BASE, JS

UP = np.array([0, 1.0, 0])
FPS = 30.0
FL, AL = JS.index["FootLeft"], JS.index["AnkleLeft"]
FR, AR = JS.index["FootRight"], JS.index["AnkleRight"]


def _jitter(rng, T, sigma, corr=2.0):
    """(T, 3) AR(1) noise of standard deviation sigma per axis, correlated over corr
    frames (a filtered sensor's jitter is not independent from frame to frame)."""
    a = np.exp(-1.0 / corr)
    e = rng.normal(0, 1, (T, 3))
    out = np.empty((T, 3))
    out[0] = e[0]
    for t in range(1, T):
        out[t] = a * out[t - 1] + np.sqrt(1 - a * a) * e[t]
    return sigma * out


def _plants(T=150, sigma=0.03, seed=0, vertical=0.3):
    """The left foot: planted (frames 0-59), a 30 cm step (60-79), planted again (80-),
    while the body (a little crouched, so the leg reaches) moves half as far; its Foot and
    ankle jitter by sigma per horizontal axis (vertical x ``vertical``)."""
    rng = np.random.default_rng(seed)
    pos = np.repeat(BASE[None], T, axis=0).copy()
    x = np.clip((np.arange(T) - 60) / 20, 0, 1)
    body = [j for j in range(len(JS)) if j not in (FL, AL, FR, AR)]
    pos[:, body, 1] -= 0.06
    pos[:, body, 2] += 0.15 * x[:, None]
    for j in (FL, AL):
        pos[:, j, 2] += 0.3 * x
        pos[:, j, 1] += np.sin(np.pi * x) * 0.15
    truth = pos.copy()
    n = _jitter(rng, T, sigma) * np.array([1.0, vertical, 1.0])
    pos[:, [FL, AL]] += n[:, None]
    return truth, pos


def test_a_noisy_planted_foot_is_found_and_held_at_one_spot():
    # 3 cm of jitter: the fixed tests break the plants into pieces (the speed over 0.1 s
    # either side reads as a moving foot); measured on the seeds, the jitter widens the
    # tests, so each plant is one contact, held at one spot near where the foot stood
    truth, pos = _plants(sigma=0.03, seed=1)
    fixed, floor = FT.detect_contacts(pos, JS, FPS, UP, speed_mps=0.25)
    adapt, floor, noise = FT.detect_contacts(pos, JS, FPS, UP, speed_mps=0.25, adaptive=True,
                                             return_noise=True)
    plant = np.zeros(len(pos), bool)
    plant[:55] = plant[85:] = True
    assert fixed[plant, 0].mean() < 0.9
    assert adapt[plant, 0].mean() > 0.95
    assert not adapt[66:76, 0].any()                       # the step is not a contact
    assert 0.01 < noise[0] < 0.06                          # about the jitter it was given
    out, held = FT.lock_feet(pos, JS, adapt, UP, floor, noise_m=noise, fps=FPS,
                             glide_mps=0.05, return_held=True)
    for a0, b0 in ((5, 50), (90, 145)):
        assert held[a0:b0, 0].all()
        f = out[a0:b0, FL]
        # one spot all through: the target's 1 cm (the held Foot joint hangs off the noisy
        # measured ankle where the leg cannot reach it: a few mm)
        assert np.ptp(f[:, [0, 2]], axis=0).max() < 0.01
        assert np.linalg.norm(f[0] - truth[a0, FL]) < 0.03  # where the foot stood
    # the fixed tests and radius: the plants are cut up, the held foot jumps between spots
    out_f = FT.lock_feet(pos, JS, fixed, UP, floor, fps=FPS, glide_mps=0.05)
    spread = max(np.ptp(out_f[a0:b0, FL][:, [0, 2]], axis=0).max()
                 for a0, b0 in ((5, 50), (90, 145)))
    assert spread > 0.02


def test_a_short_break_inside_a_plant_is_bridged():
    # a noisy plant (1.5 cm) whose foot reads 6 cm aside for 5 frames (a guess, a glitch;
    # more than close_frames): the fixed speed test fails around it and cuts the plant in
    # two; the foot stays within its noise's still radius of the spot, so the adaptive
    # contact runs through it
    truth, pos = _plants(sigma=0.015, seed=2)
    pos[20:25, [FL, AL], 0] += 0.06
    fixed, _ = FT.detect_contacts(pos, JS, FPS, UP, speed_mps=0.25)
    adapt, _ = FT.detect_contacts(pos, JS, FPS, UP, speed_mps=0.25, adaptive=True)
    assert len(FT._runs(fixed[:60, 0])) == 2
    assert FT._runs(adapt[:60, 0]) == [(0, 60)]


def test_a_noisy_slow_shuffle_is_not_held():
    # a foot sliding steadily at 0.15 m/s on the floor with 1.5 cm of jitter: its steady
    # motion is not noise (the lag deviation ignores it), so it leaves its spot, and what
    # is a contact is a glide: the foot is left as measured
    rng = np.random.default_rng(9)
    T = 90
    pos = np.repeat(BASE[None], T, axis=0).copy()
    pos[:, [FL, AL], 0] += (0.15 / FPS * np.arange(T))[:, None]
    pos[:, [FL, AL]] += (_jitter(rng, T, 0.015) * np.array([1.0, 0.3, 1.0]))[:, None]
    contact, floor, noise = FT.detect_contacts(pos, JS, FPS, UP, speed_mps=0.25,
                                               adaptive=True, return_noise=True)
    assert noise[0] < 0.03                       # the shuffle is not counted as jitter
    out, held = FT.lock_feet(pos, JS, contact, UP, floor, noise_m=noise, fps=FPS,
                             glide_mps=0.05, return_held=True)
    assert held[:, 0].sum() <= 15
    moved = np.linalg.norm(out[:, FL] - pos[:, FL], axis=-1)
    assert np.mean(moved < 1e-9) > 0.65
    # the fixed tests and radius hold (and drag) more of it: the jitter splits the glide
    # into pieces too short to read as one
    fixed, _ = FT.detect_contacts(pos, JS, FPS, UP, speed_mps=0.25)
    _, held_f = FT.lock_feet(pos, JS, fixed, UP, floor, fps=FPS, glide_mps=0.05,
                             return_held=True)
    assert held_f[:, 0].sum() > 2 * held[:, 0].sum()


def test_each_foot_has_its_own_floor():
    # the right foot reads 10 cm high (a sensor's bias, a guessed joint) while planted: on
    # the common floor it is never near enough; on its own floor its plants are found
    truth, pos = _plants(sigma=0.004, seed=3)
    pos[:, [FR, AR], 1] += 0.10
    pos[:, [FR, AR]] += np.random.default_rng(5).normal(0, 0.004, (len(pos), 2, 3))
    fixed, floor = FT.detect_contacts(pos, JS, FPS, UP, speed_mps=0.25)
    adapt, _ = FT.detect_contacts(pos, JS, FPS, UP, speed_mps=0.25, adaptive=True)
    assert not fixed[:, 1].any()
    assert adapt[:, 1].mean() > 0.95             # the right foot stands all through
    h = pos[:, FR] @ UP
    assert FT.foot_floor(h, floor) > floor + 0.08


def test_the_noise_and_radius_on_clean_data_change_nothing():
    # a clean take's plant: the measured jitter is small, so the radius stays the given
    # one and the adaptive contacts are the fixed ones (around the step at most a frame or
    # two more); without seeds there is no noise to measure
    truth, pos = _plants(sigma=0.003, seed=6)
    fixed, floor = FT.detect_contacts(pos, JS, FPS, UP, speed_mps=0.25)
    adapt, _, noise = FT.detect_contacts(pos, JS, FPS, UP, speed_mps=0.25, adaptive=True,
                                         return_noise=True)
    assert FT.anchor_radius(0.03, noise[0]) == 0.03
    assert (adapt[:, 0] != fixed[:, 0]).sum() <= 4
    moving = np.repeat(BASE[None], 40, axis=0).copy()
    moving[:, [FL, AL], 2] += (np.arange(40) * 0.05)[:, None]
    assert FT.seed_noise(moving[:, FL], np.zeros(40, bool), UP, 3) == (0.0, 0.0)
    assert FT.anchor_radius(0.03, None) == 0.03


def test_a_foot_unseen_at_the_start_is_held_where_it_stands():
    # no sensor saw the left leg's foot and ankle in the first 5 frames: the fill put them
    # 25 cm off; the foot stands still when first seen, so they are held there. A foot
    # first seen moving keeps its fill, and so does one whose ankle was seen
    truth, pos = _plants(sigma=0.005, seed=7)
    measured = np.ones(pos.shape[:2], bool)
    measured[:5, [FL, AL]] = False
    filled = pos.copy()
    filled[:5, [FL, AL], 0] += 0.25
    out = FT.hold_unseen_ends(filled, measured, JS, FPS)
    assert np.linalg.norm(out[:5, FL] - truth[:5, FL], axis=-1).max() < 0.01
    assert np.linalg.norm(out[:5, AL] - truth[:5, AL], axis=-1).max() < 0.01
    assert np.array_equal(out[5:], filled[5:])
    # the end of the take, the same
    measured_end = np.ones(pos.shape[:2], bool)
    measured_end[-4:, [FL, AL]] = False
    f_end = pos.copy()
    f_end[-4:, [FL, AL], 2] -= 0.2
    out = FT.hold_unseen_ends(f_end, measured_end, JS, FPS)
    assert np.linalg.norm(out[-4:, FL] - truth[-4:, FL], axis=-1).max() < 0.01
    # first seen in the step (moving at about 0.5 m/s): the fill stays
    m2 = np.ones(pos.shape[:2], bool)
    m2[:62, [FL, AL]] = False
    f2 = pos.copy()
    f2[:62, [FL, AL], 0] += 0.25
    assert np.array_equal(FT.hold_unseen_ends(f2, m2, JS, FPS), f2)
    # the ankle seen: the fill hung the foot from it, which stays
    m3 = measured.copy()
    m3[:5, AL] = True
    assert np.array_equal(FT.hold_unseen_ends(filled, m3, JS, FPS), filled)


def test_a_glide_is_judged_over_the_frames_the_sensors_saw():
    # a planted foot whose first half no sensor saw (filled: confidence 0, no weight in
    # the fit): the seen half drifts 2 cm, within the radius; carried over the unseen half
    # the slope would read as a 4 cm glide and the plant would not be held
    rng = np.random.default_rng(12)
    T = 40
    pos = np.repeat(BASE[None], T, axis=0).copy()
    drift = np.clip((np.arange(T) - 20) / 20, 0, 1) * 0.02
    pos[:, [FL, AL], 0] += drift[:, None]
    pos[:, [FL, AL]] += rng.normal(0, 0.001, (T, 2, 3))
    conf = np.ones((T, len(JS)))
    conf[:20] = 0.0
    contact = np.zeros((T, 2), bool)
    contact[:, 0] = True
    _, held = FT.lock_feet(pos, JS, contact, UP, 0.0, radius_m=0.03, confidence=conf,
                           fps=FPS, glide_mps=0.02, return_held=True)
    assert held[:, 0].all()
    # seen all along, the same foot moving 4 cm steadily is a glide
    moving = np.repeat(BASE[None], T, axis=0).copy()
    moving[:, [FL, AL], 0] += (np.arange(T) / T * 0.04)[:, None]
    _, held = FT.lock_feet(moving, JS, contact, UP, 0.0, radius_m=0.03, fps=FPS,
                           glide_mps=0.02, return_held=True)
    assert not held[:, 0].any()
