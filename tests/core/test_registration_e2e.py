"""Registration end to end on skeleton-only takes: our simulator's rigs (front/back, rings
of 3 and 4, the actor turning while acting in place, Kinect v1 and v2), the second model's
takes against their rig.json, and the real multi-view takes (agree or be refused)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from fusion.engine import fuse, build_report
from fusion.params import FusionParams
from fusion.readers import load_take

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _rot(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _worst(rep, true):
    """Worst pair rotation (deg) and translation (mm) error of the relative poses (the
    measure of ../shared/tools/rig_error.py sim)."""
    sens = rep["sensors"]
    names = sorted(true)
    wr = wt = 0.0
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            Wa, Wb = (np.array(sens[n]["world_from_camera"], float) for n in (a, b))
            tool = np.linalg.inv(Wa) @ Wb
            tr = np.linalg.inv(true[a]) @ true[b]
            wr = max(wr, _rot((np.linalg.inv(tr) @ tool)[:3, :3]))
            wt = max(wt, float(np.linalg.norm(tool[:3, 3] - tr[:3, 3]) * 1000))
    return wr, wt


# held-out seeds (3 and 5 were used while developing); 150 frames keep each case short
CASES = [
    ("front_back", 2, "walk360", "kinect_v1", 31),
    ("ring3_boxing_v2", 3, "boxing", "kinect_v2", 32),
    ("ring4_walk_v2", 4, "walk360", "kinect_v2", 33),
]


@pytest.mark.parametrize("name,n,motion,preset,seed", CASES, ids=[c[0] for c in CASES])
def test_simulated_rigs_register_without_faces(tmp_path, name, n, motion, preset, seed):
    from fusion.sim import simulate, get_model
    d = tmp_path / name
    # clocks in step (each sensor's frames within the timestamp jitter of the others'):
    # registration on its own. A sensor starting a fraction of a frame late turns a turning
    # actor by (turn rate x that fraction) in its view; resampling the streams onto one
    # timeline is the clock stage's (tests/core/test_sync.py), not this test's.
    model = get_model("normal", start_offset_max_s=0.0)
    simulate(str(d), motion, sensors=n, seed=seed, frames=150, joint_set=preset,
             preset=preset, depth=False, color=False, turn_deg=420.0, in_place=True,
             model=model)
    res = fuse(load_take(str(d)), FusionParams())
    rep = build_report(res)
    assert all(s["state"] in ("reference", "registered") for s in rep["sensors"].values())
    rig = json.load(open(d / "ground_truth" / "rig.json"))
    true = {c["name"]: np.array(c["cam_to_world"]) for c in rig["cameras"]}
    r, t = _worst(rep, true)
    print(name, "worst pair: %.2f deg, %.1f mm" % (r, t))
    assert r < 2.0 and t < 60.0
    # the keys scripts read
    s0 = rep["sensors"]["cam1"]
    for k in ("registered", "world_from_camera", "state", "residual_mm", "inlier_frames",
              "bias_m", "time_offset_s"):
        assert k in s0
    assert rep["registration"]["residuals_mm"]


def test_second_model_takes(shared_data):
    base = shared_data / "second_model"
    takes = sorted(p for p in base.glob("*") if p.is_dir() and not p.name.endswith(".gt"))
    if not takes:
        pytest.skip(f"no second_model takes in {base}")
    for t in takes:
        rep = build_report(fuse(load_take(str(t)), FusionParams()))
        rig = json.load(open(base / (t.name + ".gt") / "rig.json"))["cameras"]
        true = {k: np.array(v["camera_to_world"]) for k, v in rig.items()}
        assert all(rep["sensors"][k]["registered"] for k in true), t.name
        r, tr = _worst(rep, true)
        print(t.name, "worst pair: %.2f deg, %.1f mm" % (r, tr))
        assert r < 2.0 and tr < 60.0, t.name


def _real_takes(shared_data):
    out = [(p.name, str(p)) for p in sorted((shared_data / "nwucla").glob("*"))
           if (p / "take.json").exists()]
    for p in sorted((shared_data / "ntu3").glob("*")):
        files = sorted(str(f) for f in p.glob("*.skeleton"))
        if files:
            out.append((p.name, files))
    return out


def test_real_takes_agree_or_refuse(shared_data):
    takes = _real_takes(shared_data)
    if not takes:
        pytest.skip("no real multi-view takes (nwucla, ntu3)")
    for name, path in takes:
        res = fuse(load_take(path), FusionParams())
        rep = build_report(res)
        res_mm = rep["registration"]["residuals_mm"]
        # every registered pair agrees within 150 mm; every other sensor is named
        assert all(v <= 150 for v in res_mm.values()), (name, res_mm)
        for n, s in rep["sensors"].items():
            if not s["registered"]:
                assert s["state"] in ("refused", "unreachable")
                assert any(w.startswith(n + ":") for w in res.warnings), (name, n)
    ntu = [p for n, p in takes if n.startswith("S001")]
    if ntu:
        rep = build_report(fuse(load_take(ntu[0]), FusionParams()))
        assert all(s["registered"] for s in rep["sensors"].values())
        assert max(rep["registration"]["residuals_mm"].values()) < 60


@pytest.mark.parametrize("take", ["nwucla_a02_s02_e01", "nwucla_a09_s01_e02"])
def test_duplicate_stream_is_not_registered_as_a_second_view(shared_data, take):
    # a02: v02 and v03 are one stream; a09: v02 repeats v01 six frames later
    d = shared_data / "nwucla" / take
    if not (d / "take.json").exists():
        pytest.skip(f"{d} is absent")
    res = fuse(load_take(str(d)), FusionParams())
    assert any("same stream" in w for w in res.warnings)
    refused = (res.sync or {}).get("refused", {})
    if refused:
        # refused before registration (fusion.engine.duplicates): never in the evidence
        assert all(n not in res.sensor_names for n in refused)
        assert all(r.startswith("duplicate of ") for r in refused.values())
        return
    info = res.registration_info
    assert "refused" in info["state"] or "unreachable" in info["state"]
    assert any("same stream" in r for r in info["reason"])


def test_fuse_strict_exits_3_when_a_sensor_is_refused(tmp_path):
    from fusion.sim import simulate
    d = tmp_path / "t"
    simulate(str(d), "walk360", sensors=3, seed=34, frames=90, depth=False, color=False,
             turn_deg=300.0, in_place=True)
    env = dict(os.environ, PYTHONPATH=ROOT)
    base = [sys.executable, "-m", "fusion", "fuse", str(d), "-o", str(tmp_path / "f.csv"),
            "--quiet", "--force", "--report", str(tmp_path / "r.json")]
    ok = subprocess.run(base + ["--strict"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    # gates no real pair can pass: the sensors are refused, the fused file is still
    # written from the reference, and --strict says so with exit 3
    bad = subprocess.run(base + ["--strict", "--registration-max-residual-mm", "1"], cwd=ROOT,
                         env=env, capture_output=True, text=True)
    assert bad.returncode == 3, bad.stderr
    assert "refused" in bad.stderr
    rep = json.load(open(tmp_path / "r.json"))
    assert any(s["state"] == "refused" for s in rep["sensors"].values())
    plain = subprocess.run(base + ["--registration-max-residual-mm", "1"], cwd=ROOT, env=env,
                           capture_output=True, text=True)
    assert plain.returncode == 0 and os.path.exists(tmp_path / "f.csv")
