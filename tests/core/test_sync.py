"""Before the evidence pass: duplicate streams refused, the same actor in every sensor (two
bodies, an id change), and every take inspect reads can be fused from the command line."""
import json
import os

import numpy as np
import pytest

from fusion.engine import actors as A_
from fusion.engine.duplicates import find_duplicates
from fusion.errors import TakeError
from fusion.joints import get_joint_set
from fusion.take import Camera, Intrinsics, SkeletonStream, Take

JS = get_joint_set("kinect_v1")
K = Intrinsics(640, 480, 585.0, 585.0, 319.5, 239.5)
FPS = 30.0


def person(n, seed, where):
    """(n, J, 3) world joints of a moving, non-periodic person around ``where``."""
    rng = np.random.default_rng(seed)
    J = len(JS)
    rest = rng.normal(0, 0.25, (J, 3)) + np.array([0, 1.0, 0]) + where
    t = np.arange(n)[:, None, None, None] / FPS
    f = rng.uniform(0.2, 1.7, (J, 3, 4))
    ph = rng.uniform(0, 2 * np.pi, (J, 3, 4))
    a = rng.uniform(0.02, 0.12, (J, 3, 4))
    return rest + (a * np.sin(2 * np.pi * f * t + ph)).sum(-1)


def pose(seed):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    return q, rng.normal(0, 2.0, 3)


def sensor(world_bodies, ids, spans, seed):
    """A sensor seeing ``world_bodies[k]`` as tracker id ids[k] over frames spans[k]."""
    R, t = pose(seed)
    n = world_bodies[0].shape[0]
    B = len(ids)
    P = np.full((n, B, len(JS), 3), np.nan)
    present = np.zeros((n, B), bool)
    noise = np.random.default_rng(seed + 50)
    for k, (Wb, (a, b)) in enumerate(zip(world_bodies, spans)):
        P[a:b, k] = Wb[a:b] @ R.T + t + noise.normal(0, 0.005, (b - a, len(JS), 3))
        present[a:b, k] = True
    st = np.where(present[..., None], 2, 0).astype(np.int8).repeat(len(JS), -1)
    s = SkeletonStream(np.arange(n), 1_000_000 + np.round(np.arange(n) * 1e6 / FPS).astype(
        np.int64), np.array(ids, np.int64), P, st, present)
    s.pick_actor()
    return s


def test_tracks_follow_an_id_change():
    n = 200
    A = person(n, 1, np.zeros(3))
    s = sensor([A, A], [5, 9], [(0, 100), (103, 200)], 3)
    tr = A_.tracks(s)
    assert len(tr) == 1 and tr[0].ids == [5, 9] and tr[0].size == 197


def test_tracks_do_not_join_far_or_late_bodies():
    n = 200
    A, P = person(n, 1, np.zeros(3)), person(n, 2, np.array([1.5, 0, 0]))
    s = sensor([A, P], [5, 9], [(0, 100), (103, 200)], 3)
    assert len(A_.tracks(s)) == 2                      # 1.5 m apart: not the same person
    s = sensor([A, A], [5, 9], [(0, 100), (160, 200)], 3)
    assert len(A_.tracks(s)) == 2                      # 2 s apart: not followed


def test_the_actor_is_the_body_the_sensors_agree_on():
    """Sensor b sees the second person longest (its most-tracked body), sensor a sees the
    actor through an id change: b must follow the actor a sees, and a the actor as one."""
    n = 200
    A, P = person(n, 1, np.zeros(3)), person(n, 2, np.array([1.5, 0, 0.5]))
    sa = sensor([A, P, A], [5, 7, 9], [(0, 100), (140, 200), (103, 200)], 3)
    sb = sensor([A, P], [1, 2], [(50, 200), (0, 200)], 4)
    assert sb.body_ids[sb.pick_actor()] == 2              # on its own: the wrong person
    take = Take("two", JS, FPS, [Camera("a", sa, K), Camera("b", sb, K)])
    from fusion.engine.sync import synchronise
    from fusion.params import FusionParams
    info = synchronise(take, FusionParams())
    assert info["actors"]["a"]["body_ids"] == [5, 9]
    assert info["actors"]["b"]["body_ids"] == [1]
    assert any("b: tracks 2 bodies" in w for w in info["warnings"])
    assert any("changed mid-take (5 -> 9)" in w for w in info["warnings"])
    # the streams follow: a's actor has rows in both id segments, none of the other person
    ba = take.cameras[0].skeleton.actor_body()
    assert set(np.unique(ba[ba >= 0])) == {0, 2} and (ba[100:103] == -1).all()
    pos, _, _ = take.aligned(1)
    assert np.isnan(pos[:50]).all() and np.isfinite(pos[60:]).any(axis=(1, 2)).all()
    # fused: both sensors registered, residual small (they agree on one person)
    from fusion.engine import fuse, build_report
    res = fuse(take, FusionParams(method="average"))
    assert all(v < 30 for v in res.residuals_mm.values()), res.residuals_mm
    rep = build_report(res)
    assert rep["sensors"]["b"]["actor_body_ids"] == [1]


def test_duplicates_found_with_a_shift():
    n = 120
    A = person(n, 1, np.zeros(3))
    s1 = sensor([A], [1], [(0, n)], 3)
    s2 = sensor([A], [1], [(0, n)], 4)
    P1 = s1.actor_positions()
    copy = np.full_like(P1, np.nan)
    copy[6:] = P1[:-6]                                   # the copy, six frames later
    d = find_duplicates([P1, s2.actor_positions(), copy])
    assert len(d) == 1
    assert (d[0].original, d[0].duplicate, d[0].shift_frames) == (0, 2, 6)
    assert "6 frames later" in d[0].message(["a", "b", "c"])
    assert find_duplicates([P1, s2.actor_positions()]) == []


def test_fuse_refuses_a_duplicate_stream(tmp_path):
    n = 90
    A = person(n, 1, np.zeros(3))
    s1 = sensor([A], [1], [(0, n)], 3)
    s2 = sensor([A], [1], [(0, n)], 4)
    s3 = sensor([A], [1], [(0, n)], 4)                   # s2 copied
    take = Take("d", JS, FPS, [Camera("a", s1, K), Camera("b", s2, K), Camera("c", s3, K)])
    from fusion.engine import fuse, build_report
    from fusion.params import FusionParams
    res = fuse(take, FusionParams(method="average"))
    assert res.sensor_names == ["a", "b"]
    rep = build_report(res)
    assert rep["sensors"]["c"]["registered"] is False
    assert rep["sensors"]["c"]["state"] == "refused"
    assert rep["clocks"]["duplicates"][0]["duplicate"] == "c"
    assert any(w.startswith("c: refused, it carries the same stream as b") for w in res.warnings)


# ------------------------------------------------------------------ real data

def test_nwucla_duplicates(shared_data):
    from fusion.readers import load_take
    want = {"nwucla_a02_s02_e01": [("v02", "v03", 0)],
            "nwucla_a09_s01_e02": [("v01", "v02", 6)],
            "nwucla_a06_s03_e00": [], "nwucla_a12_s07_e01": []}
    for name, exp in want.items():
        d = shared_data / "nwucla" / name
        if not d.is_dir():
            pytest.skip(f"{d} is absent")
        take = load_take(str(d))
        names = [c.name for c in take.cameras]
        got = [(names[x.original], names[x.duplicate], x.shift_frames)
               for x in find_duplicates([c.skeleton.actor_positions() for c in take.cameras])]
        assert got == exp, name


def test_nwucla_offsets_align_the_views(shared_data):
    """The views of a09 were cut to their own lengths: at the estimated offset the two
    independent views (v02 is a copy of v01) agree better than on the recorded clocks, by
    the clock stage's own robust residual (whatever the registration then decides)."""
    from fusion.readers import load_take
    from fusion.engine.sync import synchronise
    from fusion.params import FusionParams
    d = shared_data / "nwucla" / "nwucla_a09_s01_e02"
    if not d.is_dir():
        pytest.skip(f"{d} is absent")
    info = synchronise(load_take(str(d)), FusionParams())
    k = info["clocks"]["v03"]
    assert k["source"] == "estimated" and k["against"] == "v01"
    assert info["clocks"]["v02"]["source"] == "unused"
    assert k["cost_mm"] < 100 and k["cost_mm"] < 0.9 * k["cost_recorded_mm"]


def _ntu3(shared_data):
    d = shared_data / "ntu3" / "S001P007R001A027"
    if not d.is_dir():
        pytest.skip(f"{d} is absent")
    return d


def test_fuse_cli_takes_several_files_and_a_folder(shared_data, tmp_path):
    from fusion.cli import main
    d = _ntu3(shared_data)
    files = sorted(str(p) for p in d.glob("*.skeleton"))
    assert len(files) == 3
    for inputs in (files, [str(d)]):
        rep = tmp_path / "r.json"
        out = tmp_path / "f.csv"
        assert main(["fuse", *inputs, "-o", str(out), "--report", str(rep), "--quiet",
                     "--force"]) == 0
        r = json.loads(rep.read_text())
        assert sorted(r["sensors"]) == ["C001", "C002", "C003"]
        assert all(s["registered"] for s in r["sensors"].values())
        assert max(r["registration"]["residuals_mm"].values()) < 150
        assert out.read_text().count("\n") == 1 + 65 * 25


def test_fuse_cli_one_ntu_file(shared_data, tmp_path):
    from fusion.cli import main
    f = shared_data / "ntu" / "S001C001P001R001A011.skeleton"
    if not f.is_file():
        pytest.skip(f"{f} is absent")
    assert main(["fuse", str(f), "-o", str(tmp_path / "f.csv"), "--quiet",
                 "--fps", "30"]) == 0


def test_folder_without_take_json(tmp_path):
    from fusion.readers import load_take, folder_files
    with pytest.raises(TakeError, match="no take.json"):
        load_take(str(tmp_path))
    (tmp_path / "x.txt").write_text("")
    os.mkdir(tmp_path / "sub.skeleton")                # a folder is not a take file
    with pytest.raises(TakeError, match="no take.json"):
        folder_files(str(tmp_path))


def test_azure_two_people_and_an_id_change(tmp_path):
    """Two Azure Kinect devices, two people: device 1 loses the actor and finds them again
    under a new id, device 2 tracks the passer-by longest. fuse follows the actor in both."""
    from fusion.cli import main
    from fusion.joints import AZURE_KINECT
    J = len(AZURE_KINECT)
    n = 150
    rng = np.random.default_rng(4)

    def body(seed, where):
        r = np.random.default_rng(seed)
        rest = r.normal(0, 0.25, (J, 3)) + np.array([0, 1.0, 0]) + where
        t = np.arange(n)[:, None, None, None] / FPS
        f, ph = r.uniform(0.2, 1.7, (J, 3, 4)), r.uniform(0, 2 * np.pi, (J, 3, 4))
        a = r.uniform(0.02, 0.12, (J, 3, 4))
        return rest + (a * np.sin(2 * np.pi * f * t + ph)).sum(-1)

    actor, other = body(1, np.zeros(3)), body(2, np.array([1.4, 0, 0.6]))
    # device: list of (world body, id, first frame, last frame + 1)
    devices = {"dev1": [(actor, 11, 0, 70), (actor, 12, 73, n), (other, 13, 100, n)],
               "dev2": [(actor, 21, 40, n), (other, 22, 0, n)]}
    paths = []
    for k, (name, seen) in enumerate(devices.items()):
        R, t = pose(10 + k)
        frames = []
        for f in range(n):
            bl = []
            for W, bid, a, b in seen:
                if a <= f < b:
                    P = (W[f] @ R.T + t + np.array([0, 0, 4.0])) * 1000.0
                    P += rng.normal(0, 4.0, P.shape)
                    bl.append({"body_id": bid, "joint_positions": P.tolist(),
                               "joint_orientations": [[1, 0, 0, 0]] * J})
            frames.append({"timestamp_usec": 1_000_000 + f * 33333, "frame_id": f,
                           "num_bodies": len(bl), "bodies": bl})
        doc = {"k4abt_sdk_version": "1.1.2", "source_file": f"{name}.mkv",
               "joint_names": list(AZURE_KINECT.names), "bone_list": [], "frames": frames}
        p = tmp_path / f"{name}.json"
        p.write_text(json.dumps(doc))
        paths.append(str(p))
    rep = tmp_path / "r.json"
    assert main(["fuse", *paths, "-o", str(tmp_path / "f.csv"), "--report", str(rep),
                 "--quiet", "--method", "average"]) == 0
    r = json.loads(rep.read_text())
    assert r["sensors"]["dev1"]["actor_body_ids"] == [11, 12]
    assert r["sensors"]["dev2"]["actor_body_ids"] == [21]
    assert max(r["registration"]["residuals_mm"].values()) < 40
