"""The image pass started before the clocks (fusion.engine.prefetch) gives exactly the
evidence of the pass run after them: with clock offsets, and where sync's actor differs from
the one the pass sampled (those slots are redone). A corrupt frame and a cancel during the
clock stage stop it, and no thread of it outlives fuse."""
import threading

import numpy as np
import pytest

from fusion.engine import core
from fusion.engine.core import fuse, prepare
from fusion.engine.evidence import collect
from fusion.engine.prefetch import EarlyPass, raw_rows
from fusion.errors import Cancelled, TakeError
from fusion.params import FusionParams
from fusion.readers import load_take

KEYS = ("positions", "states", "frames", "depth_done", "color_done", "surface_z", "moments",
        "faces", "sample_us")


def same(a, b):
    for k in KEYS:
        x, y = getattr(a, k), getattr(b, k)
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), k
    assert a.timing_s.keys() == b.timing_s.keys()


def early_collect(path, params, change=None):
    take = load_take(path)
    early = EarlyPass(take, params, faces=True)
    try:
        sync = prepare(take, params)
        if change is not None:
            change(take)
        early.restrict(take, sync["refused"])
        ev = collect(take, params, early=early)
        return ev, [r.done.copy() for r in early.rows]
    finally:
        early.close()


def plain_collect(path, params, change=None):
    take = load_take(path)
    prepare(take, params)
    if change is not None:
        change(take)
    return collect(take, params)


@pytest.fixture(scope="module")
def shifted(tmp_path_factory):
    from fusion.sim import simulate
    from fusion.sim.clock import shift_clocks
    out = tmp_path_factory.mktemp("pre") / "walk"
    simulate(str(out), "walk360", sensors=3, frames=45, seed=3, image_scale=0.25, force=True)
    shift_clocks(str(out), {"cam2": 0.3, "cam3": -0.2})
    return out


@pytest.fixture(scope="module")
def two_people(tmp_path_factory):
    from fusion.sim import simulate
    out = tmp_path_factory.mktemp("pre") / "two"
    simulate(str(out), "walk360", sensors=2, frames=60, seed=4, image_scale=0.25,
             second_person=True, force=True)
    return out


def test_early_pass_equals_the_pass_after_the_clocks(shifted):
    p = FusionParams()
    a, done = early_collect(shifted, p)
    b = plain_collect(shifted, p)
    same(a, b)
    assert a.depth_done.any() and a.color_done.any()
    # every camera's frames came from the early pass
    assert all(d.any() for d in done)


def test_blocks_cover_every_row_once_and_end_in_single_rows(shifted):
    # the threads take blocks in order; the last round is cut into single rows so they end
    # together
    from fusion.engine.evidence import BLOCK
    take = load_take(shifted)
    early = EarlyPass(take, FusionParams(), faces=True)
    try:
        for k, rw in enumerate(early.rows):
            rows = [r for kk, a, b in early.blocks if kk == k for r in range(a, b)]
            assert sorted(rows) == list(range(len(rw.frames)))
            last = [(a, b) for kk, a, b in early.blocks if kk == k][-1]
            assert last[1] - last[0] == 1
        assert max(b - a for _, a, b in early.blocks) == BLOCK
    finally:
        early.close()


def test_rows_of_another_actor_are_redone(two_people):
    p = FusionParams()
    take = load_take(two_people)
    s = take.cameras[0].skeleton
    assert s.present.shape[1] == 2

    def change(take):
        # what sync does when it picks another body: here, by hand, after the pass began
        st = take.cameras[0].skeleton
        st.actor, st.actor_rows = 1 - int(st.actor), None
        take.reset_timeline()

    # the change does move the joints the pass sampled: those slots must be redone
    before = raw_rows(s)
    s.actor = 1 - int(s.actor)
    after = raw_rows(s)
    assert (~((before == after) | (np.isnan(before) & np.isnan(after))).all(axis=(1, 2))).any()
    a, _ = early_collect(two_people, p, change)
    same(a, plain_collect(two_people, p, change))


def _pool_threads():
    return [t for t in threading.enumerate() if t.name.startswith("ThreadPoolExecutor")]


@pytest.fixture
def recorded(monkeypatch):
    """The EarlyPass objects fuse makes."""
    made = []

    class Recorded(EarlyPass):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            made.append(self)
    monkeypatch.setattr(core, "EarlyPass", Recorded)
    return made


def test_cancel_during_the_clock_stage_stops_the_pass(shifted, monkeypatch, recorded):
    flag = []
    real = core.prepare

    def prepare_then_cancel(take, params):
        flag.append(1)            # the user cancels as the clock stage starts
        rows = recorded[0].rows
        before = sum(int(r.done.sum()) for r in rows)
        out = real(take, params)
        # each thread stops at its next frame: at most the frame it was in is finished
        # after the cancel, not the rest of the take
        after = sum(int(r.done.sum()) for r in rows)
        assert after - before <= recorded[0].pool._max_workers
        assert after < sum(len(r.done) for r in rows)
        return out
    monkeypatch.setattr(core, "prepare", prepare_then_cancel)
    before = len(_pool_threads())
    with pytest.raises(Cancelled):
        fuse(load_take(shifted), FusionParams(), cancel=lambda: bool(flag))
    assert len(_pool_threads()) == before and recorded[0].pool is None


def test_corrupt_depth_frame_named_and_no_thread_left(shifted, tmp_path, recorded):
    import shutil
    d = tmp_path / "take"
    shutil.copytree(shifted, d)
    bad = sorted((d / "cam2" / "depth").glob("*.png"))[5]
    bad.write_bytes(bad.read_bytes()[:60])        # a truncated PNG
    before = len(_pool_threads())
    with pytest.raises(TakeError, match=bad.name):
        fuse(load_take(d), FusionParams(method="robust"))
    assert len(_pool_threads()) == before and recorded[0].pool is None
    # the pass stopped at the bad frame instead of decoding the rest of the take
    assert recorded[0].stop.is_set()
