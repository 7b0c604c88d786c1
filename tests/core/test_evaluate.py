"""Evaluator: 0 for the truth against itself, the right numbers for known offsets,
rotations, mirrors and gaps; ground-truth loading and the CLI on a simulated take."""
import json

import numpy as np
import pytest

from fusion.errors import TakeError
from fusion.evaluate import (evaluate_positions, evaluate_take, format_report, kabsch,
                             load_ground_truth)
from fusion.fused_csv import write_fused_csv
from fusion.joints import KINECT_V1 as JS
from fusion.sim import simulate
from fusion.sim.motion import walk360, yaw_matrix


@pytest.fixture(scope="module")
def truth():
    return walk360(90, fps=30).joints(JS)


def test_truth_against_itself_is_zero(truth):
    m = evaluate_positions(truth, truth, JS)
    for k in ("mpjpe_mm", "mpjpe_raw_mm", "pa_mpjpe_mm", "p95_mm", "jitter_mps2"):
        assert m[k] == pytest.approx(0, abs=1e-6), k
    assert m["lr_swap_fraction"] == 0 and m["coverage"] == 1


def test_rigid_motion_is_aligned_away(truth):
    P = truth @ yaw_matrix(0.9).T + np.array([0.5, -1.0, 2.0])
    m = evaluate_positions(P, truth, JS)
    assert m["mpjpe_mm"] == pytest.approx(0, abs=1e-6)
    assert m["alignment"]["rotation_deg"] == pytest.approx(np.degrees(0.9), abs=1e-6)
    assert m["mpjpe_raw_mm"] > 1000


def test_known_offset(truth):
    P = truth + np.array([0.03, 0.0, -0.04])       # 50 mm everywhere: raw 50, aligned 0
    m = evaluate_positions(P, truth, JS)
    assert m["mpjpe_raw_mm"] == pytest.approx(50.0, abs=1e-6)
    assert m["mpjpe_mm"] == pytest.approx(0, abs=1e-6)
    P = truth.copy()
    P[:, JS.index["Head"], 1] += 0.1               # one joint off by 100 mm
    m = evaluate_positions(P, truth, JS)
    assert m["mpjpe_raw_mm"] == pytest.approx(100.0 / len(JS), abs=1e-6)
    # least squares moves everything by 100/20 = 5 mm towards the head: 19 joints off by
    # 5 mm and the head by 95 mm, mean 9.5 mm (the walk's up axis is the world's y)
    assert m["mpjpe_mm"] == pytest.approx((19 * 5 + 95) / 20, abs=0.05)
    assert m["groups_mm"]["head"] > 80 and m["groups_mm"]["left_leg"] < 10
    assert m["joints_mm"]["Head"] == pytest.approx(95.0, abs=0.05)
    # noise of known size: MPJPE of isotropic N(0, s) in 3D is s * sqrt(8/pi)
    rng = np.random.default_rng(0)
    P = truth + rng.normal(0, 0.01, truth.shape)
    m = evaluate_positions(P, truth, JS)
    assert m["mpjpe_mm"] == pytest.approx(10 * np.sqrt(8 / np.pi), rel=0.05)
    assert m["jitter_mps2"] > 0


def test_mirror_gaps_and_scale(truth):
    M = truth[:, list(JS.mirror)]
    half = truth.copy()
    half[::2] = M[::2]
    m = evaluate_positions(half, truth, JS)
    assert m["lr_swap_fraction"] == pytest.approx(0.5, abs=0.02)
    gaps = truth.copy()
    gaps[:, :5] = np.nan
    m = evaluate_positions(gaps, truth, JS)
    assert m["coverage"] == pytest.approx(15 / 20)
    assert m["mpjpe_mm"] == pytest.approx(0, abs=1e-6)
    # per-frame Procrustes removes scale, the global rigid alignment does not
    c = truth.mean(1, keepdims=True)
    m = evaluate_positions(c + 1.1 * (truth - c), truth, JS)
    assert m["pa_mpjpe_mm"] == pytest.approx(0, abs=1e-6) and m["mpjpe_mm"] > 10
    with pytest.raises(TakeError):
        evaluate_positions(truth[:, :5], truth, JS)


def test_kabsch_batched_with_weights():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(5, 12, 3))
    R0 = np.stack([yaw_matrix(a) for a in rng.uniform(-3, 3, 5)])
    Q = np.einsum("bij,bnj->bni", R0, P) + 1.5
    w = np.ones((5, 12))
    w[:, :3] = 0
    Q[:, :3] += 10                        # outliers with weight 0 do not matter
    R, t, s = kabsch(P, Q, w)
    assert np.allclose(R, R0, atol=1e-9) and np.allclose(t, 1.5) and np.allclose(s, 1)


@pytest.fixture(scope="module")
def sim_take(tmp_path_factory):
    out = tmp_path_factory.mktemp("ev") / "take"
    simulate(out, "walk360", sensors=3, frames=25, seed=2, depth=False, color=False)
    return out


def test_ground_truth_loads(sim_take):
    gt = load_ground_truth(sim_take)
    gt2 = load_ground_truth(sim_take / "ground_truth")
    assert gt.joint_set.name == "kinect_v1" and np.array_equal(gt.positions, gt2.positions)
    assert gt.positions.shape[1:] == (20, 3)
    assert gt.rig["mocap_fps"] == 120 and len(gt.camera_names) == 3
    assert (np.diff(gt.timestamps_us) > 0).all()
    y = gt.positions[..., 1]
    assert y.min() > -0.01 and 1.5 < y.max() < 1.8        # floor at 0, head height
    mid = (gt.timestamps_us[3] + gt.timestamps_us[4]) / 2
    assert np.allclose(gt.at([mid])[0], (gt.positions[3] + gt.positions[4]) / 2)
    assert np.isnan(gt.at([0])).all()


def test_bad_ground_truth_is_a_take_error(tmp_path, sim_take):
    with pytest.raises(TakeError, match="no ground truth"):
        load_ground_truth(tmp_path)
    import shutil
    bad = tmp_path / "bad"
    shutil.copytree(sim_take / "ground_truth", bad)
    lines = (bad / "joints.csv").read_text().splitlines()
    f = lines[5].split(",")
    f[2] = "Elbow"
    lines[5] = ",".join(f)
    (bad / "joints.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(TakeError, match="line 6"):
        load_ground_truth(bad)
    (bad / "rig.json").write_text("{not json")
    with pytest.raises(TakeError, match="rig.json"):
        load_ground_truth(bad)


def test_evaluate_take_truth_and_sensors(sim_take, tmp_path):
    gt = load_ground_truth(sim_take)
    from fusion.readers import load_take
    take = load_take(sim_take)
    ts = take.timeline.timestamps_us
    perfect = gt.at(ts)
    rep = evaluate_take((ts, perfect), sim_take)
    assert rep["fused"]["mpjpe_mm"] == pytest.approx(0, abs=1e-6)
    assert set(rep["sensors"]) == {"cam1", "cam2", "cam3"}
    best = rep["sensors"][rep["best_sensor"]]["mpjpe_mm"]
    assert 5 < best < 400 and all(np.isfinite(v["mpjpe_mm"]) for v in rep["sensors"].values())
    # through fused.csv and the CLI
    f = tmp_path / "fused.csv"
    src = np.full(perfect.shape[:2], "cam1", dtype=object)
    write_fused_csv(f, gt.joint_set, ts, perfect + [0, 0, 0.02], src)
    from fusion.cli import main
    out = tmp_path / "rep.json"
    assert main(["evaluate", str(f), str(sim_take), "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["fused"]["mpjpe_raw_mm"] == pytest.approx(20.0, abs=0.01)
    assert rep["best_sensor"] in rep["sensors"]
    assert main(["evaluate", str(tmp_path / "nope.csv"), str(sim_take)]) == 2


def test_ground_truth_without_its_take_skips_the_sensors(sim_take, tmp_path):
    import shutil
    gt_only = tmp_path / "elsewhere" / "ground_truth"
    shutil.copytree(sim_take / "ground_truth", gt_only)
    gt = load_ground_truth(gt_only)
    rep = evaluate_take((gt.timestamps_us, gt.positions), gt_only)
    assert rep["fused"]["mpjpe_mm"] == pytest.approx(0, abs=1e-6)
    assert "sensors" not in rep and "take.json" in rep["sensors_skipped"]


def test_evaluate_take_accepts_a_fusion_result_like_object(sim_take):
    from types import SimpleNamespace
    gt = load_ground_truth(sim_take)
    ts = gt.timestamps_us[::4]
    res = SimpleNamespace(timestamps_us=ts, positions=gt.at(ts), fps=30.0)
    rep = evaluate_take(res, sim_take, sensors=False)
    assert rep["fused"]["mpjpe_mm"] == pytest.approx(0, abs=1e-6)
    with pytest.raises(TakeError, match="fused"):
        evaluate_take(42, sim_take)


def test_fused_on_the_best_sensors_own_joint_frames(sim_take):
    """A 'fused' result that is the best sensor where it has data and garbage elsewhere:
    over all frames it is worse than that sensor, on the sensor's own joint-frames equal."""
    from fusion.readers import load_take
    gt = load_ground_truth(sim_take)
    take = load_take(sim_take)
    ts = take.timeline.timestamps_us
    rep0 = evaluate_take((ts, gt.at(ts)), sim_take)
    best = rep0["best_sensor"]
    c = [cam.name for cam in take.cameras].index(best)
    p, _, _ = take.aligned(c)
    T = gt.camera_to_world(best)
    w = p @ T[:3, :3].T + T[:3, 3]
    has = np.isfinite(w).all(-1)
    assert (~has).any() and has.any()
    fused = np.where(has[..., None], w, gt.at(ts) + [0.5, 0, 0])   # 50 cm off where it lacks
    rep = evaluate_take((ts, fused), sim_take)
    assert rep["best_sensor"] == best
    b = rep["sensors"][best]
    assert rep["fused"]["coverage"] > b["coverage"]
    assert rep["fused_on_best_frames"]["mpjpe_mm"] == pytest.approx(b["mpjpe_mm"], rel=1e-9)
    assert rep["fused_on_best_frames"]["coverage"] == pytest.approx(b["coverage"])
    assert "own joint-frames only" in format_report(rep)
