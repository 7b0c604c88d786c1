"""One timeline for all cameras: nearest frame within half a period; offsets, jitter, drops."""
import numpy as np
import pytest

from fusion.errors import TakeError
from fusion.joints import KINECT_V1
from fusion.readers import load_take
from fusion.take import SkeletonStream, build_timeline
from fusion.writer import TakeWriter

PERIOD = 1e6 / 30


def stream(ts, J=20):
    ts = np.asarray(ts, np.int64)
    F = len(ts)
    P = np.zeros((F, 1, J, 3))
    P[:, 0, :, 0] = np.arange(F)[:, None]      # x = row index, to follow rows through
    return SkeletonStream(frames=np.arange(F, dtype=np.int64), timestamps_us=ts,
                          body_ids=np.array([7]), positions=P,
                          states=np.full((F, 1, J), 2, np.int8), present=np.ones((F, 1), bool))


def test_offset_jitter_and_drops():
    rng = np.random.default_rng(3)
    n = 300
    grid = 5_000_000 + np.round(np.arange(n) * PERIOD)
    a = stream(grid)                                             # the reference clock
    # jitter and offset small enough that two frames never compete for one slot
    jit = rng.uniform(-0.2, 0.2, n) * PERIOD
    jit[0] = 0                                                   # b starts after a
    keep = np.ones(n, bool)
    keep[[10, 11, 50, 299]] = False                              # dropped frames
    b_ts = (grid + 5_000 + jit)[keep]                            # starts ~5 ms late
    b_ts = b_ts.astype(np.int64)
    b = stream(b_ts)
    tl = build_timeline([a, b], 30.0)
    assert tl.t0_us == 5_000_000
    assert tl.n_frames == n + (1 if (b_ts[-1] - grid[-1]) > PERIOD / 2 else 0)
    np.testing.assert_array_equal(tl.rows[0, :n], np.arange(n))
    # every kept b frame is found at the grid slot nearest its time, if within half a period
    slot = np.round((b_ts - tl.t0_us) / PERIOD).astype(int)
    near = np.abs(tl.t0_us + slot * PERIOD - b_ts) <= PERIOD / 2
    assert near.all()
    np.testing.assert_array_equal(tl.rows[1, slot], np.arange(len(b_ts)))
    found = tl.rows[1] >= 0
    assert found.sum() == len(b_ts)
    ta, tb = tl.timing
    assert (ta.frames, ta.dropped, ta.start_offset_us) == (n, 0, 0)
    assert tb.frames == n - 4 and tb.start_offset_us == int(b_ts[0]) - 5_000_000
    assert tb.first_timestamp_us == int(b_ts[0]) and tb.last_timestamp_us == int(b_ts[-1])
    in_span = (tl.timestamps_us >= b_ts[0] - PERIOD / 2) & (tl.timestamps_us <= b_ts[-1] + PERIOD / 2)
    assert tb.dropped == int((in_span & ~found).sum())
    assert tb.dropped == 3          # 10, 11, 50 (299 is past b's end)


def test_late_start_and_half_period_rule():
    a = stream([0, 33333, 66667, 100000, 133333])
    # slot k is at k * 33333.3 us; half a period is 16666.7 us
    b = stream([70000, 116666, 183400])
    tl = build_timeline([a, b], 30.0)
    assert tl.n_frames == 7             # b's last frame (183400) extends the take to slot 6
    # 116666 is 16666 from slot 3 (taken) and 16667 from slot 4 (too far); 183400 is
    # 16733 from slot 5 (too far) and 16600 from slot 6
    assert list(tl.rows[1]) == [-1, -1, 0, 1, -1, -1, 2]
    assert list(tl.rows[0]) == [0, 1, 2, 3, 4, -1, -1]
    assert tl.timing[1].start_offset_us == 70000
    assert tl.timing[1].dropped == 2    # slots 4, 5 inside b's span have no frame
    assert tl.timing[0].dropped == 0    # slots past a's end are not drops


def test_empty_camera_and_absurd_span():
    a = stream([0, 33333])
    empty = SkeletonStream(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                           np.zeros((0, 0, 20, 3)), np.zeros((0, 0, 20), np.int8),
                           np.zeros((0, 0), bool))
    tl = build_timeline([a, empty], 30.0)
    assert tl.n_frames == 2 and (tl.rows[1] == -1).all() and tl.timing[1].frames == 0
    with pytest.raises(TakeError, match="microseconds"):
        build_timeline([stream([0, 10 ** 15])], 30.0)


def test_written_take_timeline_and_aligned(tmp_path):
    folder = tmp_path / "t"
    rng = np.random.default_rng(0)
    J = len(KINECT_V1)
    with TakeWriter(folder, "kinect_v1", 30.0) as w:
        w.add_camera("a", depth=False, color=False)
        w.add_camera("b", depth=False, color=False)
        for f in range(30):
            t = 2_000_000 + round(f * PERIOD)
            P = np.full((J, 3), float(f))
            w.write_skeleton("a", f, t, 1, P, np.full(J, 2))
            if f % 7 != 3:                       # b drops frames 3, 10, 17, 24
                jitter = int(rng.integers(-9000, 9000))
                w.write_skeleton("b", f, t + 40_000 + jitter, 5, P + 100, np.full(J, 1))
    take = load_take(folder)
    tl = take.timeline
    assert tl.t0_us == 2_000_000
    ta, tb = tl.timing
    assert (ta.frames, tb.frames) == (30, 26)
    assert 40_000 - 9000 <= tb.start_offset_us <= 40_000 + 9000
    assert tb.dropped == 4
    pos, st, fr = take.aligned(1, interpolate=False)
    # b is 40 ms (1.2 periods) late: slot k holds b's frame k-1 (after rounding)
    ok = fr >= 0
    np.testing.assert_array_equal(pos[ok, 0, 0], fr[ok] + 100.0)
    assert (st[ok] == 1).all() and np.isnan(pos[~ok]).all() and (st[~ok] == 0).all()
    assert set(np.flatnonzero(~ok[:31])) >= {0}
    # at the output times: interpolated between b's two frames around each, where they are
    # consecutive (no dropped frame between); the states and frames stay the nearest's
    ipos, ist, ifr = take.aligned(1)
    np.testing.assert_array_equal(ifr, fr)
    np.testing.assert_array_equal(ist, st)
    assert np.isnan(ipos[~ok]).all()
    s = take.cameras[1].skeleton
    tb, vb = s.timestamps_us.astype(float), s.frames.astype(float) + 100.0
    grid = tl.timestamps_us.astype(float)
    i1 = np.clip(np.searchsorted(tb, grid, side="right"), 1, len(tb) - 1)
    inside = ok & (grid >= tb[i1 - 1]) & (grid <= tb[i1]) & (tb[i1] - tb[i1 - 1] <= 1.5 * PERIOD)
    assert inside.sum() >= 15
    np.testing.assert_allclose(ipos[inside, 0, 0], np.interp(grid[inside], tb, vb), atol=1e-9)
    np.testing.assert_array_equal(ipos[ok & ~inside], pos[ok & ~inside])


def _take_of(streams, fps=30.0):
    from fusion.take import Camera, Intrinsics, Take
    K = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
    return Take("t", KINECT_V1, fps, [Camera(f"c{i}", s, K) for i, s in enumerate(streams)])


def test_subframe_phase_interpolated_states_nearest_not_across_a_gap():
    """A camera sampling a third of a period after the output times: a joint moving at a
    constant speed is read at the output time, across a tracking-state change too (the
    state stays the nearest frame's); across a dropped frame the nearest frame stays."""
    n = 40
    ts = 1_000_000 + np.round((np.arange(n) + 1 / 3) * PERIOD)
    ref = stream(1_000_000 + np.round(np.arange(n) * PERIOD))
    s = stream(ts)                                          # x = row index
    s.states[20, 0, 3] = 1                                  # joint 3 inferred at row 20
    keep = np.ones(n, bool)
    keep[30] = False                                        # row 30 dropped
    s = SkeletonStream(frames=s.frames[keep], timestamps_us=s.timestamps_us[keep],
                       body_ids=s.body_ids, positions=s.positions[keep],
                       states=s.states[keep], present=s.present[keep])
    take = _take_of([ref, s])
    pos, st, fr = take.aligned(1)
    near, nst, _ = take.aligned(1, interpolate=False)
    grid = take.timeline.timestamps_us.astype(float)
    k = np.arange(1, 19)                                    # plain stretch: exact
    np.testing.assert_allclose(pos[k, 0, 0], k - 1 / 3, atol=0.01)
    assert np.abs(near[k, 0, 0] - (k - 1 / 3)).max() > 0.3     # nearest: a third off
    # joint 3 is inferred in row 20 only: output times 20 (rows 19, 20 around it) and 21
    # (rows 20, 21) are interpolated; the states are the nearest frame's (rows 20 and 21)
    assert abs(pos[20, 3, 0] - (20 - 1 / 3)) < 0.01 and st[20, 3] == nst[20, 3] == 1
    assert abs(pos[21, 3, 0] - (21 - 1 / 3)) < 0.01 and st[21, 3] == nst[21, 3] == 2
    assert st[20, 0] == 2
    # output time 31 lies between rows 29 and 31 (30 dropped): nearest kept
    assert pos[31, 0, 0] == near[31, 0, 0]
    assert np.isfinite(grid).all()
