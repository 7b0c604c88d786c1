"""End to end: the robust method (the default) on simulated skeleton-only takes and a real
NTU take. The fusion registers the sensors itself; the single sensors are graded with the
true rig (oracle-registered), so "better than the best single sensor" is a hard bar."""
import os
import subprocess
import sys

import numpy as np
import pytest

from fusion.params import FusionParams
from fusion.result import SOURCE_FILLED
from fusion.engine import fuse, refuse, build_report
from fusion.evaluate import evaluate_take
from fusion.fused_csv import read_fused_csv
from fusion.readers import load_take

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _sim(path, motion, sensors, seed=7, frames=120, **kw):
    from fusion.sim import simulate
    simulate(str(path), motion, sensors=sensors, frames=frames, seed=seed, depth=False,
             color=False, **kw)
    return load_take(str(path))


CASES = [("walk360", 4), ("walk360", 2), ("boxing", 4), ("boxing", 3)]


@pytest.fixture(scope="module", params=CASES, ids=[f"{m}-{n}" for m, n in CASES])
def case(request, tmp_path_factory):
    motion, n = request.param
    d = tmp_path_factory.mktemp(f"{motion}{n}")
    take = _sim(d, motion, n)
    return d, take


def test_default_method_is_robust():
    assert FusionParams().method == "robust"


def test_robust_beats_paper_and_the_best_single_sensor(case):
    d, take = case
    rob = fuse(take)
    paper = fuse(load_take(str(d)), FusionParams(method="paper"))
    rep = evaluate_take(rob, d)
    r = rep["fused"]
    best = rep["sensors"][rep["best_sensor"]]["mpjpe_mm"]
    p = evaluate_take(paper, d, sensors=False)["fused"]
    # margins: well under both, not a photo finish
    assert r["mpjpe_mm"] < 0.7 * best, (r["mpjpe_mm"], best)
    assert r["mpjpe_mm"] < 0.7 * p["mpjpe_mm"], (r["mpjpe_mm"], p["mpjpe_mm"])
    assert r["lr_swap_fraction"] == 0.0
    assert r["coverage"] == 1.0
    assert np.isfinite(rob.positions).all()
    # the temporal cleanup: far less jitter than the paper's, constant bones
    assert r["jitter_mps2"] < 0.25 * p["jitter_mps2"]
    from fusion.cleanup.bones import length_std_mm
    assert np.nanmax(length_std_mm(rob.positions, rob.joint_set.parents)) < 2.0
    # the report carries the quality figures
    q = build_report(rob)["quality"]
    assert q["jitter_mps2"]["mean"] is not None and "bone_std_mm" in q


def test_bvh_motion_when_present(tmp_path, shared_data):
    f = shared_data / "bvh" / "xia_neutral_01_000.bvh"
    if not f.is_file():
        pytest.skip(f"{f} is absent (the shared data sits beside the repo in CI)")
    take = _sim(tmp_path, str(f), 2, turn360=True, frames=None)
    rob = fuse(take)
    rep = evaluate_take(rob, tmp_path)
    best = rep["sensors"][rep["best_sensor"]]["mpjpe_mm"]
    paper = evaluate_take(fuse(load_take(str(tmp_path)), FusionParams(method="paper")),
                          tmp_path, sensors=False)["fused"]["mpjpe_mm"]
    assert rep["fused"]["mpjpe_mm"] < 0.6 * best
    assert rep["fused"]["mpjpe_mm"] < 0.6 * paper
    assert rep["fused"]["lr_swap_fraction"] == 0.0


def test_each_stage_switches_off_and_refuse_keeps_the_cleanup(tmp_path):
    take = _sim(tmp_path, "walk360", 4, frames=90)
    res = fuse(take)
    again = refuse(res, FusionParams())
    assert np.allclose(again.positions, res.positions)
    raw = refuse(res, FusionParams(filter="none", bone_lengths=False, foot_lock=False))
    acc = lambda p: np.abs(np.diff(p, 2, axis=0)).mean()      # noqa: E731
    assert acc(res.positions) < 0.5 * acc(raw.positions)
    nore = refuse(res, FusionParams(robust_relabel=False))
    assert not nore.unmirrored.any() and res.unmirrored.any()
    nogap = refuse(res, FusionParams(gap_fill=False, filter="none", bone_lengths=False,
                                     foot_lock=False))
    assert not (nogap.source == SOURCE_FILLED).any()
    eu = refuse(res, FusionParams(filter="one_euro"))
    assert np.isfinite(eu.positions).all()


def test_filled_values_are_marked_and_written_as_blend(tmp_path):
    take = _sim(tmp_path, "walk360", 2, frames=90, difficulty="hard")
    res = fuse(take)
    filled = res.source == SOURCE_FILLED
    names = res.source_names()
    assert set(np.unique(names)) <= set(res.sensor_names) | {"blend"}
    assert (res.provenance()[filled] == "filled").all()
    assert build_report(res)["provenance"]["filled"] == int(filled.sum())
    out = tmp_path / "fused.csv"
    subprocess.run([sys.executable, "-m", "fusion", "fuse", str(tmp_path), "-o", str(out),
                    "--quiet"], check=True, cwd=ROOT, capture_output=True)
    _, pos, src = read_fused_csv(out, res.joint_set)
    assert np.isfinite(pos).all() and "none" not in set(src.ravel())


def test_second_model_held_out(shared_data, tmp_path):
    """The independent simulator's skeleton-only takes: at most half the best single
    sensor's error (true rig), no swapped frames, full coverage."""
    base = shared_data / "second_model"
    tool = shared_data.parent / "tools" / "score_fused.py"
    if not base.is_dir() or not tool.is_file():
        pytest.skip(f"{base} or {tool} absent")
    import json
    from fusion.fused_csv import write_fused_csv
    take_dir = base / "walk_ring3_v2"
    gt = base / "walk_ring3_v2.gt"
    res = fuse(load_take(str(take_dir)))
    out = tmp_path / "f.csv"
    write_fused_csv(out, res.joint_set, res.timestamps_us, res.positions, res.source_names())
    score = lambda p: json.loads(subprocess.run(                   # noqa: E731
        [sys.executable, str(tool), str(p), str(gt)], capture_output=True, text=True,
        check=True).stdout)
    s = score(out)
    rig = json.loads((gt / "rig.json").read_text())["cameras"]
    take = load_take(str(take_dir))
    best = np.inf
    for c, cam in enumerate(take.cameras):
        cam.skeleton.pick_actor()
        p, _, _ = take.aligned(c)
        T = np.asarray(rig[cam.name]["camera_to_world"])
        sp = tmp_path / f"{cam.name}.csv"
        write_fused_csv(sp, take.joint_set, take.timeline.timestamps_us,
                        p @ T[:3, :3].T + T[:3, 3], np.full(p.shape[:2], cam.name, object))
        best = min(best, score(sp)["mpjpe_mm"])
    assert s["mpjpe_mm"] <= 0.5 * best, (s["mpjpe_mm"], best)
    assert s["lr_swap_frames"] == 0 and s["coverage"] == 1.0


def test_single_sensor_ntu_take_is_reproduced(shared_data):
    """A real single-sensor take: without the temporal cleanup the robust method gives back
    exactly what the sensor measured (nothing invented); with it, the motion stays within a
    few centimetres of the measurement."""
    files = sorted((shared_data / "ntu").glob("*.skeleton"))
    if not files:
        pytest.skip("no NTU files")
    take = load_take(str(files[0]))
    assert len(take.cameras) == 1
    take.cameras[0].skeleton.pick_actor()
    raw, states, _ = take.aligned(0)
    res = fuse(take, FusionParams(filter="none", bone_lengths=False, foot_lock=False,
                                  gap_guesses=False, robust_resample=False))
    have = np.isfinite(raw).all(-1)
    assert not res.unmirrored.any()          # the actor faces the camera
    W = res.world_from_camera[0]
    info = res.registration_info or {}
    bias = (info.get("bias_m") or [0.0])[0]
    if bias:
        # the registration's per-sensor depth bias (along each joint's ray) is removed
        from fusion.engine.pairwise import unbias
        raw = unbias(raw, float(bias))
    world = raw @ W[:3, :3].T + W[:3, 3]
    assert np.allclose(res.positions[have], world[have], atol=1e-9)
    # filling over short guesses changes the inferred joint-frames only
    guess = fuse(take, FusionParams(filter="none", bone_lengths=False, foot_lock=False,
                                    robust_resample=False))
    moved = ~np.isclose(guess.positions, world, atol=1e-9).all(-1) & have
    assert not (moved & (states == 2)).any()
    full = fuse(take)
    d = np.linalg.norm(full.positions - world, axis=-1)[have]
    assert np.median(d) < 0.02 and np.percentile(d, 95) < 0.06


def test_overrides_name_the_actors_joints(tmp_path):
    """A forced sensor is the only source of those joints and frames, also where its view
    was mirrored and swapped back (the override names the actor's joint)."""
    from fusion.params import Override
    take = _sim(tmp_path, "walk360", 4, frames=90)
    res = fuse(take)
    k = 1
    name = res.sensor_names[k]
    assert res.unmirrored[k].any() and (~res.unmirrored[k]).any()
    r = refuse(res, FusionParams(overrides=(Override(0, 89, name, "force", "left_arm"),)))
    arm = list(res.joint_set.groups["left_arm"])
    both = arm + list(res.joint_set.groups["right_arm"])
    # where the sensor has both arms (a swapped-back view's left arm is its right one)
    have = np.isfinite(res.evidence.positions[k][:, both]).all(axis=(-1, -2))
    assert have.sum() > 60
    assert (r.source[have][:, arm] == k).all()
    ex = refuse(res, FusionParams(overrides=(Override(0, 89, name, "exclude", "all"),)))
    assert not (ex.source == k).any()
