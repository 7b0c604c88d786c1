"""End to end on small simulated takes (4 sensors, full-size colour for the face cascades,
half-size depth): the paper method beats the best single sensor, fused.csv round-trips,
the world frame is stable, refuse equals a fresh fuse, and the CLI works."""
import csv
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from fusion.errors import TakeError, Cancelled
from fusion.params import FusionParams, Override
from fusion.fused_csv import read_fused_csv
from fusion.engine import fuse, refuse, build_report, REASONS
from fusion.engine.registration import kabsch, rotation_angle_deg

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _simulate(path, motion, frames, **kw):
    from fusion.sim import simulate
    simulate(str(path), motion, sensors=4, frames=frames, seed=3, image_scale=0.5,
             color_scale=1.0, **kw)
    from fusion.readers import load_take
    return load_take(str(path))


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    d = tmp_path_factory.mktemp("walk360")
    take = _simulate(d, "walk360", 90)
    # this file tests the paper's method (the robust default has its own tests)
    return d, take, fuse(take, FusionParams(method="paper"))


@pytest.fixture(scope="module")
def boxing(tmp_path_factory):
    d = tmp_path_factory.mktemp("boxing")
    # 120 frames: long enough for the trunk's sway to bring a side sensor a face, so that a
    # second sensor is registered (in shorter takes only the front sensor is ever faced, and
    # the paper method is exactly that sensor)
    take = _simulate(d, "boxing", 120)
    return d, take, fuse(take, FusionParams(method="paper"))


def _truth(d, js):
    """Ground-truth world joints at the mocap rate: (timestamps (N,), positions (N, J, 3))."""
    rows = {}
    with open(os.path.join(d, "ground_truth", "joints.csv"), newline="") as f:
        r = csv.reader(f)
        next(r)
        for row in r:
            rows.setdefault(int(row[1]), np.full((len(js), 3), np.nan))[js.index[row[2]]] = \
                [float(v) for v in row[3:6]]
    ts = np.array(sorted(rows))
    return ts, np.stack([rows[t] for t in ts])


def _mpjpe(d, js, ts_us, pos, mask=None):
    """MPJPE (mm) after one rigid alignment of the whole sequence, over the joints present
    (and in ``mask``); the truth interpolated linearly to the fused timestamps."""
    gt_t, gt_p = _truth(d, js)
    k = np.clip(np.searchsorted(gt_t, ts_us), 1, len(gt_t) - 1)
    w = ((ts_us - gt_t[k - 1]) / (gt_t[k] - gt_t[k - 1]))[:, None, None]
    g = gt_p[k - 1] + (gt_p[k] - gt_p[k - 1]) * w
    ok = np.isfinite(pos).all(-1) & np.isfinite(g).all(-1)
    if mask is not None:
        ok &= mask
    R, t = kabsch(pos[ok], g[ok])
    return float(np.linalg.norm(pos[ok] @ R.T + t - g[ok], axis=-1).mean() * 1000)


def _single(res, d, c):
    """One sensor on its own, mapped into the world with the *true* rig (its best case)."""
    rig = json.load(open(os.path.join(d, "ground_truth", "rig.json")))
    W = np.array(rig["cameras"][c]["cam_to_world"])
    P = res.evidence.positions[c] @ W[:3, :3].T + W[:3, 3]
    return P


def _table(d, take, res):
    js = take.joint_set
    singles = [_single(res, d, c) for c in range(len(take.cameras))]
    cov = [np.isfinite(p).all(-1).mean() for p in singles]
    mp = [_mpjpe(d, js, res.timestamps_us, p) for p in singles]
    best = int(np.argmin(mp))
    avg = refuse(res, FusionParams(method="average"))
    return dict(best=best, best_mm=mp[best], best_cov=cov[best], singles=mp,
                paper=_mpjpe(d, js, res.timestamps_us, res.positions),
                paper_on_best=_mpjpe(d, js, res.timestamps_us, res.positions,
                                     np.isfinite(singles[best]).all(-1)),
                paper_cov=float(np.isfinite(res.positions).all(-1).mean()),
                average=_mpjpe(d, js, avg.timestamps_us, avg.positions))


def test_walk360_paper_beats_best_single_sensor(walk):
    d, take, res = walk
    tab = _table(d, take, res)
    print("walk360", tab)
    assert tab["paper"] < tab["best_mm"]
    assert tab["paper"] < tab["average"]
    assert tab["paper_cov"] >= tab["best_cov"]
    assert not any("cannot be registered" in w for w in res.warnings)
    # the actor is seen face-on by every sensor at some point of the turn
    assert all((res.face_reason[c] == REASONS.index("face")).any() for c in range(4))


def test_walk360_with_the_project_evaluator(walk):
    from fusion.evaluate import evaluate_take
    d, take, res = walk
    rep = evaluate_take(res, str(d))
    best = rep["best_sensor"]
    print("evaluate: paper %.1f mm, best single %s %.1f mm, average %.1f mm"
          % (rep["fused"]["mpjpe_mm"], best, rep["sensors"][best]["mpjpe_mm"],
             rep["average"]["mpjpe_mm"]))
    assert rep["fused"]["mpjpe_mm"] < rep["sensors"][best]["mpjpe_mm"]
    assert rep["fused"]["lr_swap_fraction"] < rep["sensors"][best]["lr_swap_fraction"]


def test_boxing_paper_vs_best_single_sensor(boxing):
    d, take, res = boxing
    tab = _table(d, take, res)
    print("boxing", tab)
    # the take exercises fusion: a side sensor is registered and used for some joints
    assert len(res.residuals_mm) >= 1 and (res.source > 0).any()
    # registration needs no faces: every sensor is registered, the back one included
    assert res.registration_info["state"] == ["reference"] + ["registered"] * 3
    # The actor faces the front sensor throughout, the side sensors see them side-on. On the
    # joint-frames the best sensor covers the paper method is better (measured 21.5 against
    # 22.8 mm); over all frames it also covers frames that sensor lost, which it fills from
    # the side and back sensors (now registered: 135 joint-frames from the back sensor at
    # about 66 mm), so the mean over all its frames is within 10 % (measured 24.4 mm).
    assert tab["paper_on_best"] < tab["best_mm"]
    assert tab["paper"] <= 1.10 * tab["best_mm"]
    assert tab["paper_cov"] >= tab["best_cov"]
    assert tab["paper"] < tab["average"]


def test_walk360_front_is_tracked_through_the_turn(walk):
    # The actor's front, tracked frame by frame from the sensors' torso lines, against the
    # true torso front (after the sequence's rigid alignment): within a few degrees on
    # nearly every frame although faces are found on only part of them.
    from fusion.engine.normals import torso_front
    d, take, res = walk
    js = take.joint_set
    gt_t, gt_p = _truth(d, js)
    k = np.clip(np.searchsorted(gt_t, res.timestamps_us), 0, len(gt_t) - 1)
    truth = gt_p[k]
    ok = np.isfinite(res.positions).all(-1) & np.isfinite(truth).all(-1)
    R, _ = kabsch(res.positions[ok], truth[ok])
    f = res.front @ R.T
    tf = torso_front(truth, js)
    ang = np.degrees(np.arccos(np.clip((f * tf).sum(-1), -1, 1)))
    known = np.isfinite(ang)
    print("front error: median %.1f deg, p95 %.1f, known %.2f"
          % (np.median(ang[known]), np.percentile(ang[known], 95), known.mean()))
    assert known.mean() > 0.95
    assert np.median(ang[known]) < 10 and np.percentile(ang[known], 95) < 30
    faces = (res.face_reason == REASONS.index("face")).any(axis=0).mean()
    assert faces < 0.9                     # the front is known far beyond the face frames


def test_sources_are_faced_and_provenance_complete(walk):
    _, take, res = walk
    T, J = res.positions.shape[:2]
    for k in ("R", "O", "D", "F", "S1", "S"):
        assert res.terms[k].shape == (4, T, J)
    used = res.source >= 0
    c = np.where(used, res.source, 0)
    faced = np.take_along_axis(res.faced, c, axis=0) if False else res.faced[c, np.arange(T)[:, None]]
    assert faced[used].all()                           # every joint from a faced sensor
    S = res.terms["S"]
    best = np.max(np.where(res.faced[:, :, None] & np.isfinite(S), S, -np.inf), axis=0)
    chosen = np.take_along_axis(S, c[None], axis=0)[0]
    assert (chosen[used] >= best[used] - 1e-3 - res.params.tie_eps).all()


def _rig_error(d, W):
    """Registration error against the true rig, the truth expressed in sensor 0's space:
    (translation mm (C,), rotation deg (C,))."""
    rig = json.load(open(os.path.join(d, "ground_truth", "rig.json")))
    true = np.array([c["cam_to_world"] for c in rig["cameras"]])
    rel = np.linalg.inv(true[0]) @ true
    dt = np.linalg.norm(W[:, :3, 3] - rel[:, :3, 3], axis=-1) * 1000
    ang = rotation_angle_deg(np.einsum("cba,cbd->cad", rel[:, :3, :3], W[:, :3, :3]))
    return dt, ang


def test_registration_against_true_rig(walk):
    d, _, res = walk
    dt, ang = _rig_error(d, res.world_from_camera)
    print("take registration vs true rig: mm", np.round(dt, 1), "deg", np.round(ang, 2))
    assert dt.max() < 150 and ang.max() < 4


def test_world_frame_stable_per_frame_registration(walk):
    d, take, res = walk
    r = refuse(res, res.params.with_(registration="frame"))
    Wt, W = r.world_from_camera_t, r.world_from_camera
    assert Wt.shape == (4, res.n_frames, 4, 4)
    assert np.allclose(Wt[0], np.eye(4))              # the reference never moves
    dt = np.linalg.norm(Wt[..., :3, 3] - W[:, None, :3, 3], axis=-1) * 1000
    ang = rotation_angle_deg(np.einsum("ctba,cbd->ctad", Wt[..., :3, :3], W[:, :3, :3]))
    step = np.linalg.norm(np.diff(Wt[..., :3, 3], axis=1), axis=-1) * 1000
    fitted = dt > 1e-6
    print("per-frame vs take registration: %d fitted frames, median %.1f mm, p95 %.1f mm, "
          "max %.1f mm, max %.2f deg; frame-to-frame steps median %.1f max %.1f mm"
          % (fitted.sum(), np.median(dt[fitted]), np.percentile(dt[fitted], 95), dt.max(),
             ang.max(), np.median(step[step > 0]), step.max()))
    assert fitted.sum() > 20
    # per-frame fits on one frame's joints scatter by centimetres around the take-level pose
    # (the simulated Kinect's per-sensor bias and noise); they never jump or flip
    assert np.percentile(dt[fitted], 95) < 100 and dt.max() < 250 and ang.max() < 10
    rep = build_report(r)["registration"]["per_frame_vs_take"]
    assert rep["max_translation_mm"] == pytest.approx(dt.max(), rel=1e-3)


def test_refuse_equals_fresh_fuse_and_is_fast(walk):
    _, take, res = walk
    p = res.params.with_(sigma=1.5, rho=2.5, occlusion_tol_m=0.1)
    t0 = time.perf_counter()
    r1 = refuse(res, p)
    dt = time.perf_counter() - t0
    r2 = fuse(take, p)
    assert np.array_equal(r1.source, r2.source)
    assert np.allclose(r1.positions, r2.positions, equal_nan=True)
    for k in r1.terms:
        assert np.allclose(r1.terms[k], r2.terms[k], equal_nan=True)
    assert dt < 1.0
    assert not np.array_equal(r1.terms["D"], res.terms["D"])   # sigma changed something


def test_refuse_image_parameter_refused(walk):
    _, _, res = walk
    with pytest.raises(TakeError, match="normal_radius_m.*run fuse"):
        refuse(res, res.params.with_(normal_radius_m=0.1))


def test_overrides_in_refuse(walk):
    _, take, res = walk
    r = refuse(res, res.params.with_(overrides=(Override(10, 20, "cam3", "force", "left_arm"),
                                                Override(0, 89, "cam1", "exclude"))))
    la = list(take.joint_set.groups["left_arm"])
    have3 = np.isfinite(res.evidence.positions[2, 10:21][:, la]).all(-1)
    assert (r.source[10:21][:, la][have3] == 2).all()
    assert not (r.source == 0).any()
    with pytest.raises(TakeError, match="unknown sensor 'nope'"):
        refuse(res, res.params.with_(overrides=(Override(0, 1, "nope"),)))


def test_fused_csv_round_trip_via_cli(walk, tmp_path):
    d, take, res = walk
    out = tmp_path / "fused.csv"
    rep = tmp_path / "report.json"
    p = subprocess.run([sys.executable, "-m", "fusion", "fuse", str(d), "-o", str(out),
                        "--report", str(rep), "--sigma", "1.2", "--rho", "2.0",
                        "--method", "paper"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "%" in p.stderr                              # the progress bar
    ts, pos, src = read_fused_csv(out, take.joint_set)
    assert np.array_equal(ts, res.timestamps_us)
    assert np.allclose(pos, res.positions, atol=1e-5, equal_nan=True)
    assert (src == res.source_names()).all()
    j = json.loads(rep.read_text())
    assert set(j["sensors"]) == {"cam1", "cam2", "cam3", "cam4"}
    for s in j["sensors"].values():
        assert {"coverage", "faced_fraction", "face_reasons", "world_from_camera"} <= set(s)
    assert sum(s["unmirrored_frames"] for s in j["sensors"].values()) == res.unmirrored.sum()
    assert j["front_known_fraction"] == pytest.approx(
        np.isfinite(res.front).all(axis=1).mean(), abs=1e-6) and j["front_known_fraction"] > 0.9
    assert j["registration"]["residuals_mm"] and j["params"]["sigma"] == 1.2
    assert set(j["switches_per_joint"]) == set(take.joint_set.names)


def test_cli_bad_input(tmp_path):
    p = subprocess.run([sys.executable, "-m", "fusion", "fuse", str(tmp_path / "nope"),
                        "-o", str(tmp_path / "f.csv")], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and "error:" in p.stderr and "Traceback" not in p.stderr


def test_unknown_sensor_progress_cancel(walk):
    _, take, _ = walk
    with pytest.raises(TakeError, match="unknown sensor 'cam9'"):
        fuse(take, FusionParams(sensors=("cam9",)))
    seen = []
    with pytest.raises(Cancelled):
        fuse(take, FusionParams(), progress=lambda f, m: seen.append(f),
             cancel=lambda: len(seen) > 3)
    assert seen == sorted(seen) and 0 < seen[-1] < 1


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """Skeleton + depth only, and skeleton only: no face gating, no point cloud."""
    from fusion.sim import simulate
    from fusion.readers import load_take
    a = tmp_path_factory.mktemp("nocolor")
    simulate(str(a), "walk360", sensors=3, frames=30, seed=4, image_scale=0.25, color=False)
    b = tmp_path_factory.mktemp("skeleton_only")
    simulate(str(b), "walk360", sensors=3, frames=30, seed=4, depth=False, color=False)
    return load_take(str(a)), load_take(str(b))


def test_take_without_colour(plain):
    res = fuse(plain[0], FusionParams(method="paper"))
    assert any("no colour" in w for w in res.warnings)
    have = np.isfinite(res.terms["R"]).any(axis=2)
    assert (res.face_reason[have] == REASONS.index("no_color")).all()
    assert res.faced[have].all()


def test_take_without_depth(plain):
    res = fuse(plain[1], FusionParams(method="paper"))
    assert any("no depth" in w for w in res.warnings)
    O = res.terms["O"]
    assert np.nanmin(O) == 1.0                         # nothing can be occluded
    F = res.terms["F"][np.isfinite(res.terms["F"])]
    assert F.size and (F >= 0).all() and (F <= 1).all() and np.unique(F).size > 3
    assert np.isfinite(res.positions).any()


def test_average_method(walk):
    _, take, res = walk
    r = refuse(res, FusionParams(method="average"))
    from fusion.result import SOURCE_BLEND
    assert (r.source == SOURCE_BLEND).mean() > 0.5
    assert "blend" in set(r.source_names().ravel())


def test_sensor_subset(walk):
    _, take, res = walk
    r = refuse(res, res.params.with_(sensors=("cam2", "cam1")))
    assert r.sensor_names == ["cam2", "cam1"] and r.terms["S"].shape[0] == 2
    assert np.allclose(r.world_from_camera[0], np.eye(4))     # the first used camera
    assert set(np.unique(r.source)) <= {-1, 0, 1}
    with pytest.raises(TakeError, match="unknown sensor 'cam7'"):
        refuse(res, res.params.with_(sensors=("cam7",)))


def test_last_resort_unmirroring_only_where_the_sensor_was_mirrored(boxing):
    # At the end of the boxing take the front sensor has stopped and only a side sensor,
    # mirrored (the simulator says so), is left: those frames are used swapped back.
    from fusion.evaluate import load_ground_truth
    d, take, res = boxing
    um = res.unmirrored
    assert um.any() and any("swapped back" in w for w in res.warnings)
    gt = load_ground_truth(str(d))
    tl = take.timeline
    for c, t in np.argwhere(um):
        cam = take.cameras[c]
        rec = gt.frames(cam.name)
        f = int(cam.skeleton.frames[tl.rows[c, t]])
        assert rec["mirrored"][list(rec["frame"].astype(int)).index(f)] == 1
    off = refuse(res, res.params.with_(unmirror_last_resort=False))
    assert not off.unmirrored.any()
    frames = np.flatnonzero(um.any(axis=0))
    js = take.joint_set
    on_mm = _mpjpe(d, js, res.timestamps_us, res.positions,
                   np.isin(np.arange(res.n_frames), frames)[:, None])
    # the same frames, mirrored: graded with the alignment of the whole sequence
    gt_t, gt_p = _truth(d, js)
    k = np.clip(np.searchsorted(gt_t, res.timestamps_us), 0, len(gt_t) - 1)
    ok = np.isfinite(res.positions).all(-1) & np.isfinite(gt_p[k]).all(-1)
    R, tr = kabsch(res.positions[ok], gt_p[k][ok])
    err = lambda P: np.nanmean(np.linalg.norm(P[frames] @ R.T + tr - gt_p[k][frames], axis=-1))
    print("un-mirrored frames %s: %.0f mm swapped back vs %.0f mm mirrored"
          % (frames.tolist(), 1000 * err(res.positions), 1000 * err(off.positions)))
    assert err(res.positions) < 0.5 * err(off.positions)
    assert on_mm < 100


def test_threaded_pass_equals_the_sequential_one(walk):
    # The evidence pass runs blocks of frames per camera on a thread pool; the result must
    # not depend on the scheduling (and a camera frame used twice is decoded once per block).
    from fusion.engine.evidence import collect, BLOCK
    _, take, res = walk
    one = collect(take, res.params, workers=1)
    two = collect(take, res.params, workers=2)
    assert take.timeline.n_frames > 2 * BLOCK
    for name in ("surface_z", "moments", "faces", "depth_done", "color_done"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)
    np.testing.assert_array_equal(one.faces, res.evidence.faces)
