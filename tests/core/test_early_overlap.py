"""The robust method's orientation run beside the final terms (core._early, parallel.run_aside,
robust.method.orient_ahead): the same result, the same warnings, errors as in order."""
import copy
import threading

import numpy as np
import pytest

from fusion import parallel
from fusion.engine import core, fuse
from fusion.engine import scores as sc
from fusion.engine.robust import method as rb
from fusion.engine.robust import pipeline as pl
from fusion.params import FusionParams
from fusion.readers import load_take


def test_run_aside_gives_both_results_in_order():
    seen = {}

    def first():
        seen["first"] = threading.current_thread().name
        # first's own jobs run on its thread (no pool inside the aside thread)
        return parallel.thread_map(lambda x: (x, threading.current_thread().name), [1, 2])

    def then():
        seen["then"] = threading.current_thread().name
        return "b"
    old = parallel.WORKERS
    try:
        parallel.WORKERS = 2
        a, b = parallel.run_aside(first, then)
        assert [x for x, _ in a] == [1, 2] and b == "b"
        assert {n for _, n in a} == {seen["first"]}
        assert seen["then"] == threading.current_thread().name != seen["first"]
        parallel.WORKERS = 1                       # one worker: one after the other, here
        a, b = parallel.run_aside(first, then)
        assert seen["first"] == seen["then"] == threading.current_thread().name
    finally:
        parallel.WORKERS = old


@pytest.mark.parametrize("workers", [1, 2])
def test_run_aside_raises_as_in_order(workers):
    def boom(e):
        def f():
            raise e
        return f
    old = parallel.WORKERS
    try:
        parallel.WORKERS = workers
        # the first stage's error, whatever the second does
        with pytest.raises(ValueError, match="first"):
            parallel.run_aside(boom(ValueError("first")), boom(KeyError("then")))
        with pytest.raises(ValueError, match="first"):
            parallel.run_aside(boom(ValueError("first")), lambda: 1)
        with pytest.raises(KeyError, match="then"):
            parallel.run_aside(lambda: 1, boom(KeyError("then")))
    finally:
        parallel.WORKERS = old


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    from fusion.sim import simulate
    d = tmp_path_factory.mktemp("walk4o")
    simulate(str(d), "walk360", sensors=4, frames=150, seed=7, depth=False, color=False)
    return fuse(load_take(str(d)), FusionParams(method="robust"))


def _bare(res):
    ev = copy.copy(res.evidence)
    if hasattr(ev, "_robust_cache"):
        del ev._robust_cache
    return ev


def _same(a, b):
    assert a.positions.tobytes() == b.positions.tobytes()
    assert np.array_equal(a.source, b.source)
    for k in a.terms:
        assert a.terms[k].tobytes() == b.terms[k].tobytes(), k
    assert np.array_equal(a.unmirrored, b.unmirrored)
    for k in a.quality:
        assert np.asarray(a.quality[k]).tobytes() == np.asarray(b.quality[k]).tobytes(), k
    assert a.warnings == b.warnings


@pytest.mark.parametrize("params", [
    FusionParams(method="robust", sigma=1.2, rho=2.1),
    FusionParams(method="robust", robust_resample=False),
    FusionParams(method="robust", robust_relabel=False),
])
def test_orientation_ahead_is_the_orientation_in_order(walk, params, monkeypatch):
    """The early stages with the orientation beside the final terms give what they give
    one after the other with the orientation inside the robust method; the stage cache
    then holds the orientation and not the world positions handed over."""
    monkeypatch.setattr(parallel, "WORKERS", 2)
    ev = _bare(walk)
    got = core.compute(ev, params)
    stage = next(iter(ev._robust_cache["early"].values())).stage
    assert rb.AHEAD not in stage
    assert ("orientation" in stage) == params.robust_relabel
    with monkeypatch.context() as m:
        m.setattr(rb, "orient_ahead", lambda *a: None)        # no orientation ahead
        want = core.compute(_bare(walk), params)
    _same(got, want)


def test_an_error_in_the_final_terms_comes_first(walk, monkeypatch):
    """Both stages beside each other failing: the final terms' error (the earlier stage)."""
    monkeypatch.setattr(parallel, "WORKERS", 2)

    def bad_terms(*a, **k):
        raise ValueError("final terms")

    def bad_orient(*a, **k):
        raise RuntimeError("orientation")
    monkeypatch.setattr(sc, "final_terms", bad_terms)
    monkeypatch.setattr(pl, "_orient", bad_orient)
    with pytest.raises(ValueError, match="final terms"):
        core.compute(_bare(walk), FusionParams(method="robust", sigma=1.25))
    monkeypatch.undo()
    monkeypatch.setattr(parallel, "WORKERS", 2)
    monkeypatch.setattr(pl, "_orient", bad_orient)
    with pytest.raises(RuntimeError, match="orientation"):
        core.compute(_bare(walk), FusionParams(method="robust", sigma=1.25))


def test_pair_residuals_beside_the_geometry_are_those_in_order(walk, monkeypatch):
    """The registration's pair residuals measured beside the geometry: the same result and
    residuals as one after the other, and the registration cache keeps complete entries."""
    from fusion.engine import graph
    p = FusionParams(method="robust", sigma=1.15, rho=2.3)
    monkeypatch.setattr(parallel, "WORKERS", 2)
    ev = _bare(walk)
    got = core.compute(ev, p)
    assert got.residuals_mm and all(np.isfinite(v) for v in got.residuals_mm.values())
    for hit in ev._robust_cache["registration"].values():
        assert hit.residuals_mm == got.residuals_mm and hit.positions is None
    with monkeypatch.context() as m:
        m.setattr(core, "run_aside", lambda a, b: (a(), b()))
        want = core.compute(_bare(walk), p)
    assert got.residuals_mm == want.residuals_mm
    _same(got, want)
    # the residuals come first: their error, whatever the geometry does
    def bad_residuals(*a, **k):
        raise ValueError("residuals")

    def bad_geometry(*a, **k):
        raise RuntimeError("geometry")
    monkeypatch.setattr(graph, "pair_residuals", bad_residuals)
    monkeypatch.setattr(core, "geometry", bad_geometry)
    ev = _bare(walk)
    with pytest.raises(ValueError, match="residuals"):
        core.compute(ev, p)
    assert not ev._robust_cache.get("registration")          # nothing half-done kept


def test_register_is_its_poses_and_their_residuals(walk):
    from fusion.engine.registration import register, register_poses, usable_joints
    ev = walk.evidence
    p = FusionParams(method="robust")
    S1 = walk.terms["S1"]                    # any scores: the same for both calls
    faced = np.isfinite(ev.positions).all(-1).any(-1)
    valid = np.isfinite(ev.positions).all(-1)
    a = register(faced, ev.positions, S1, valid, None, p, ev.sensor_names,
                 mirror=ev.joint_set.mirror)
    b, residuals = register_poses(faced, ev.positions, S1, valid, None, p, ev.sensor_names,
                                  mirror=ev.joint_set.mirror)
    assert b.residuals_mm is None
    assert residuals() == a.residuals_mm and a.residuals_mm
    assert a.world_from_camera.tobytes() == b.world_from_camera.tobytes()
    assert usable_joints(S1, faced, 2.0).any()
