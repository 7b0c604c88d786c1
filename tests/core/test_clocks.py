"""Clocks: time offset and drift from the skeletons, the take's clock mapping, time_offset_s,
the simulator's clock post-processing, and the fusion end to end on shifted takes."""
import json
import os

import numpy as np
import pytest

from fusion.engine import clocks as K
from fusion.errors import TakeError
from fusion.joints import get_joint_set
from fusion.take import Camera, Clock, SkeletonStream, Take, build_timeline, Intrinsics
from tests.core.clock_actor import actor_motion, drifting_pair, sensor_view

JS = get_joint_set("kinect_v1")
FPS = 30.0
PERIOD = 1e6 / FPS


def stream(P, ts):
    F, J = P.shape[:2]
    return SkeletonStream(frames=np.arange(F), timestamps_us=np.asarray(ts, np.int64),
                          body_ids=np.array([1]), positions=P[:, None].copy(),
                          states=np.full((F, 1, J), 2, np.int8), present=np.ones((F, 1), bool))


def take_of(views, name="t"):
    K_ = Intrinsics(640, 480, 585.0, 585.0, 319.5, 239.5)
    cams = [Camera(name=f"c{i}", skeleton=stream(P, ts), depth_intrinsics=K_)
            for i, (P, ts) in enumerate(views)]
    return Take(name, JS, FPS, cams)


# ----------------------------------------------------------------- signals, pairs

def test_invariant_signals_do_not_see_the_pose_or_the_label_swap():
    f = actor_motion(10)
    t = np.arange(300) / FPS
    ts = t * 1e6
    Pa, _ = sensor_view(f, t, ts, 1, noise=0.0)
    Pb, _ = sensor_view(f, t, ts, 2, noise=0.0, mirror=True)
    Xa, Xb = K.invariant_signals(Pa, ts, JS), K.invariant_signals(Pb, ts, JS)
    ok = np.isfinite(Xa) & np.isfinite(Xb)
    assert ok.sum() > 0.8 * ok.size
    np.testing.assert_allclose(Xa[ok], Xb[ok], atol=1e-6)


@pytest.mark.parametrize("offset_s,mirror", [(0.37, False), (-1.2, True), (0.0123, False)])
def test_pair_offset_recovered_within_a_quarter_frame(offset_s, mirror):
    f = actor_motion(12, seed=3)
    n = 300
    ta = np.arange(n) / FPS
    # b's clock reads true time + offset: the correction (added to b's stamps) is -offset
    tb_true = np.arange(n) / FPS + 0.4 + 0.013
    Pa, sa = sensor_view(f, ta, 1e6 + ta * 1e6, 1)
    Pb, sb = sensor_view(f, tb_true, 1e6 + (tb_true + offset_s) * 1e6, 2, mirror=mirror)
    e = K.estimate_pair(Pa, sa, Pb, sb, JS, FPS, drift=False, max_offset_s=2)
    assert e.ok
    assert abs(e.offset_us / 1e6 - (-offset_s)) < 0.25 / FPS, e.stages
    assert e.mirrored == mirror
    assert e.residual_m < e.residual_recorded_m or abs(offset_s) < 0.5 / FPS


def test_drift_recovered_on_a_long_take():
    """A 30 fps camera that really ran at 29.97 (-1000 ppm) over 60 s: 1.8 frames of drift."""
    Pa, sa, Pb, sb, tb_true = drifting_pair(70, 5, 1800, FPS)
    e = K.estimate_pair(Pa, sa, Pb, sb, JS, FPS, max_offset_s=3)
    assert abs(e.drift * 1e6 - 1000) < 150, (e.drift, e.stages)
    # the corrected time of every b frame within half a frame of the truth, over the take
    clk = Clock(offset_s=e.offset_us / 1e6, drift=e.drift, ref_us=int(e.ref_us))
    err = clk.to_take_us(sb) - (1e6 + tb_true * 1e6)
    assert np.abs(err).max() < 0.5 * PERIOD


def test_short_or_flat_streams_give_no_estimate():
    P = np.zeros((40, len(JS), 3))
    ts = np.arange(40) * PERIOD
    e = K.estimate_pair(P, ts, P, ts, JS, FPS)
    assert not e.ok
    e = K.estimate_pair(P[:2], ts[:2], P[:2], ts[:2], JS, FPS)
    assert not e.ok


def test_take_clocks_loop_averaged_and_locked():
    f = actor_motion(12, seed=7)
    n = 300
    t = np.arange(n) / FPS
    views = [sensor_view(f, t, 1e6 + t * 1e6, 1),
             sensor_view(f, t, 1e6 + (t + 0.37) * 1e6, 2),
             sensor_view(f, t, 1e6 + (t - 1.2) * 1e6, 3, mirror=True)]
    take = take_of(views)
    res = K.estimate_clocks(take, max_offset_s=2)
    offs = [k.offset_s for k in res.clocks]
    assert res.clocks[0].identity
    assert abs(offs[1] + 0.37) < 0.25 / FPS and abs(offs[2] - 1.2) < 0.25 / FPS, offs
    assert [k.source for k in res.clocks] == ["recorded", "estimated", "estimated"]
    # a locked sensor keeps its value, the others follow it
    res = K.estimate_clocks(take, locked={1: -0.37 + 0.5}, max_offset_s=2.5)
    assert res.clocks[1].offset_s == pytest.approx(0.13) and res.clocks[1].source == "user"
    assert abs(res.clocks[0].offset_s - 0.5) < 0.25 / FPS
    assert abs(res.clocks[2].offset_s - 1.7) < 0.25 / FPS
    # off: nothing estimated
    res = K.estimate_clocks(take, mode="off")
    assert all(k.identity for k in res.clocks)


def test_shared_clock_is_kept():
    f = actor_motion(10, seed=9)
    t = np.arange(240) / FPS
    take = take_of([sensor_view(f, t, 1e6 + t * 1e6, 1), sensor_view(f, t, 1e6 + t * 1e6, 2)])
    res = K.estimate_clocks(take, max_offset_s=2)
    assert all(k.identity for k in res.clocks)


# ------------------------------------------------------------- the take's timeline

def test_clock_mapping_and_timeline():
    k = Clock(offset_s=0.5, drift=1e-3, ref_us=1_000_000)
    np.testing.assert_allclose(k.to_take_us([1_000_000, 2_000_000]), [1_500_000, 2_501_000])
    s = stream(np.zeros((10, len(JS), 3)), 1_000_000 + np.arange(10) * PERIOD)
    tl = build_timeline([s, s], FPS, [Clock(), Clock(offset_s=1.0)])
    assert tl.t0_us == 1_000_000
    assert tl.timing[1].start_offset_us == 1_000_000
    assert (tl.rows[0] >= 0).sum() == 10 and (tl.rows[1] >= 0).sum() == 10


def test_aligned_interpolates_a_corrected_camera_onto_the_output_times():
    n = 60
    ts = 1_000_000 + np.arange(n) * PERIOD
    P = np.zeros((n, len(JS), 3))
    P[..., 0] = np.arange(n)[:, None] * 0.01            # x moves 1 cm per frame
    take = take_of([(P, ts), (P.copy(), ts)])
    take.set_clocks([Clock(), Clock(offset_s=0.4 * PERIOD / 1e6)])
    pos0, _, fr0 = take.aligned(0)
    pos1, _, fr1 = take.aligned(1)
    # camera 1's frame k is at k + 0.4 frames on the take: at output frame k it shows
    # its frame k - 0.4, i.e. x = (k - 0.4) cm
    k = np.arange(5, 50)
    np.testing.assert_allclose(pos1[k, 0, 0], (k - 0.4) * 0.01, atol=1e-6)
    # camera 0 is on the recorded clock, interpolated too: its whole-microsecond
    # timestamps are up to 1 us off the output times (0.3 um at 1 cm per frame)
    np.testing.assert_allclose(pos0[k, 0, 0], k * 0.01, atol=1e-6)
    assert (fr1[k] == k).all()                          # images: the nearest frame


def test_parse_assignments():
    assert K.parse_assignments(["a=1.5", "b=-2"], "--x", 10) == {"a": 1.5, "b": -2.0}
    for bad in ("a", "=1", "a=x", "a=nan", "a=11"):
        with pytest.raises(TakeError, match="--x"):
            K.parse_assignments([bad], "--x", 10)


# ------------------------------------------------------------- take.json field

def _tiny_take(tmp_path, extra):
    from fusion.writer import TakeWriter
    with TakeWriter(str(tmp_path / "t"), "kinect_v1", 30.0) as w:
        for name in ("a", "b"):
            w.add_camera(name, depth=False, color=False)
            for k in range(5):
                w.write_skeleton(name, k, 1_000_000 + int(k * PERIOD), 1,
                                 np.ones((20, 3)) * (k + 1), np.full(20, 2))
    m = tmp_path / "t" / "take.json"
    doc = json.loads(m.read_text())
    doc["cameras"][1].update(extra)
    m.write_text(json.dumps(doc))
    return tmp_path / "t"


def test_take_json_time_offset(tmp_path):
    from fusion.readers import load_take
    take = load_take(str(_tiny_take(tmp_path, {"time_offset_s": -0.25})))
    b = take.camera("b")
    assert b.time_offset_s == -0.25 and b.clock.source == "file"
    assert take.timeline.timing[1].first_timestamp_us == 1_000_000
    assert take.timeline.t0_us == 750_000
    assert take.camera("a").time_offset_s is None and take.camera("a").clock.identity


@pytest.mark.parametrize("bad", ["1", None, -1e9, 1e9, True, [1]])
def test_take_json_time_offset_refused(tmp_path, bad):
    from fusion.readers import load_take
    folder = _tiny_take(tmp_path, {})
    m = folder / "take.json"
    txt = m.read_text().replace('"name": "b"', f'"name": "b", "time_offset_s": '
                                + json.dumps(bad))
    m.write_text(txt)
    with pytest.raises(TakeError, match="time_offset_s"):
        load_take(str(folder))


# -------------------------------------------------------------- the simulator

def test_sim_clock_post_processing(tmp_path):
    from fusion.cli import main
    out = tmp_path / "s"
    assert main(["simulate", "--builtin", "boxing", "-o", str(out), "--sensors", "2",
                 "--frames", "20", "--no-depth", "--no-color", "--quiet",
                 "--clock-offset", "cam2=0.37", "--clock-drift", "cam2=-1000"]) == 0
    truth = json.loads((out / "ground_truth" / "clock.json").read_text())["cameras"]
    assert truth["cam2"] == {"offset_s": 0.37, "drift_ppm": -1000.0, "time_offset_s": -0.37}
    assert truth["cam1"]["offset_s"] == 0.0
    rows = (out / "cam2" / "skeleton.csv").read_text().splitlines()[1:]
    stamps = np.array(sorted({int(r.split(",")[1]) for r in rows}))
    gt = [ln.split(",") for ln in
          (out / "ground_truth" / "cam2_frames.csv").read_text().splitlines()[1:]]
    true = np.array([int(g[1]) for g in gt if g[4] == "1"])
    from fusion.sim.clock import true_times_us
    np.testing.assert_allclose(true_times_us(stamps, 0.37, -1000, 1_000_000), true[:len(stamps)],
                               atol=1.0)
    from fusion.sim.clock import shift_clocks
    with pytest.raises(TakeError, match="already shifted"):
        shift_clocks(str(out), {"cam2": 0.1})
    with pytest.raises(TakeError, match="no camera"):
        shift_clocks(str(out), {"nope": 0.1})


# --------------------------------------------------------------------- end to end

@pytest.fixture(scope="module")
def shifted_take(tmp_path_factory):
    from fusion.sim import simulate
    from fusion.sim.clock import shift_clocks
    out = tmp_path_factory.mktemp("clk") / "box"
    simulate(str(out), "boxing", sensors=3, frames=150, seed=21, depth=False, color=False,
             turn360=True, difficulty="easy")
    shift_clocks(str(out), {"cam2": 0.37, "cam3": -1.2})
    return out


def test_fuse_recovers_simulated_offsets(shifted_take, tmp_path):
    from fusion.cli import main
    rep = tmp_path / "r.json"
    assert main(["fuse", str(shifted_take), "-o", str(tmp_path / "f.csv"), "--report",
                 str(rep), "--quiet", "--force"]) == 0
    r = json.loads(rep.read_text())
    truth = json.loads((shifted_take / "ground_truth" / "clock.json").read_text())["cameras"]
    for name in ("cam2", "cam3"):
        s = r["sensors"][name]
        assert s["clock_source"] == "estimated"
        assert abs(s["time_offset_s"] - truth[name]["time_offset_s"]) < 0.5 / FPS, (name, s)
    assert r["sensors"]["cam1"]["clock_source"] == "recorded"
    assert r["clocks"]["mode"] == "auto"
    assert all(s["registered"] for s in r["sensors"].values())
    # locked by the user: used as given, and the others estimated against it
    assert main(["fuse", str(shifted_take), "-o", str(tmp_path / "f.csv"), "--report",
                 str(rep), "--quiet", "--force", "--time-offset", "cam2=-0.37",
                 "--time-offset", "cam3=1.2"]) == 0
    r = json.loads(rep.read_text())
    assert r["sensors"]["cam2"]["time_offset_s"] == -0.37
    assert r["sensors"]["cam2"]["clock_source"] == "user"
    # off: the recorded clocks
    assert main(["fuse", str(shifted_take), "-o", str(tmp_path / "f.csv"), "--report",
                 str(rep), "--quiet", "--force", "--clock-sync", "off"]) == 0
    r = json.loads(rep.read_text())
    assert all(s["clock_source"] == "recorded" for s in r["sensors"].values())


def test_refuse_refuses_a_clock_change(shifted_take):
    from fusion.engine import fuse, refuse
    from fusion.params import FusionParams
    from fusion.readers import load_take
    p = FusionParams(method="average")
    res = fuse(load_take(str(shifted_take)), p)
    assert res.sync["clocks"]["cam2"]["source"] == "estimated"
    assert refuse(res, p.with_(sigma=1.5)).sync is res.sync
    with pytest.raises(TakeError, match="run fuse"):
        refuse(res, p.with_(time_offsets=(("cam2", 0.0),)))


def test_inspect_shows_the_given_offset(tmp_path, capsys):
    from fusion.cli import main
    folder = _tiny_take(tmp_path, {"time_offset_s": 0.5})
    assert main(["inspect", str(folder), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert [c["time_offset_s"] for c in d["camera_details"]] == [None, 0.5]
    assert main(["inspect", str(folder)]) == 0
    assert "clock +0.500 s (take.json)" in capsys.readouterr().out


def test_fuse_recovers_a_drift_end_to_end(tmp_path):
    """A 24 s take whose second camera stamps 30 fps but ran at 29.97 (-1000 ppm) and starts
    -1.2 s off: the estimated clock puts every one of its frames within half a frame."""
    from fusion.cli import main
    from fusion.sim.clock import true_times_us
    take = tmp_path / "drift"
    assert main(["simulate", "--builtin", "boxing", "-o", str(take), "--sensors", "2",
                 "--frames", "720", "--no-depth", "--no-color", "--quiet", "--turn360",
                 "--seed", "31", "--difficulty", "easy",
                 "--clock-offset", "cam2=-1.2", "--clock-drift", "cam2=-1000"]) == 0
    rep = tmp_path / "r.json"
    assert main(["fuse", str(take), "-o", str(tmp_path / "f.csv"), "--report", str(rep),
                 "--quiet", "--method", "average"]) == 0
    s = json.loads(rep.read_text())["sensors"]["cam2"]
    assert s["clock_source"] == "estimated"
    assert abs(s["clock_drift_ppm"] - 1000) < 250, s
    from fusion.readers import load_take
    stamps = load_take(str(take)).camera("cam2").skeleton.timestamps_us
    clk = Clock(offset_s=s["time_offset_s"], drift=s["clock_drift_ppm"] * 1e-6,
                ref_us=int(stamps[0]))
    err = clk.to_take_us(stamps) - true_times_us(stamps, -1.2, -1000, 1_000_000)
    assert np.abs(err).max() < 0.5 * PERIOD, np.abs(err).max() / PERIOD


def test_given_offsets_the_skeletons_contradict_are_named():
    f = actor_motion(10, seed=7)
    t = np.arange(240) / FPS
    take = take_of([sensor_view(f, t, 1e6 + t * 1e6, 1),
                    sensor_view(f, t, 1e6 + (t + 0.37) * 1e6, 2),
                    sensor_view(f, t, 1e6 + t * 1e6, 3)])
    # c1 really needs -0.37 s: given right, nothing to say; given 0.3 s wrong, named
    ok = K.estimate_clocks(take, locked={0: 0.0, 1: -0.37}, max_offset_s=2)
    assert not any("given time offsets" in w for w in ok.warnings), ok.warnings
    assert abs(ok.clocks[2].offset_s) < 0.25 / FPS
    bad = K.estimate_clocks(take, locked={0: 0.0, 1: -0.07}, max_offset_s=2)
    assert any("given time offsets of c0 and c1" in w for w in bad.warnings), bad.warnings
    assert bad.clocks[1].offset_s == -0.07 and bad.clocks[1].source == "user"
