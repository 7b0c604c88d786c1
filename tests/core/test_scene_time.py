"""fusion/scene_time.py: a take resampled to the scene's frame rate, and the marker ranges."""
import numpy as np
import pytest

from fusion import scene_time as S
from fusion.errors import TakeError


def test_30fps_take_in_a_24fps_scene_lasts_as_long():
    T, ratio = 67, 30 / 24
    n = S.scene_frame_count(T, ratio)
    assert abs((n - 1) / 24 - (T - 1) / 30) <= 1 / 24        # within one scene frame
    t = np.arange(T) / 30.0
    v = np.stack([np.sin(t), t], axis=1)
    r = S.resample_linear(v, ratio)
    ts = np.arange(n) / 24.0
    assert r.shape == (n, 2)
    assert np.allclose(r[:, 1], ts, atol=1e-12)                 # linear data: exact
    assert np.abs(r[:, 0] - np.sin(ts)).max() < 2e-4            # interpolation error only


def test_identity_and_other_ratios():
    v = np.arange(10.0)[:, None]
    assert np.array_equal(S.resample_linear(v, 1.0), v)
    assert S.scene_frame_count(10, 1.0) == 10
    assert S.scene_frame_count(60, 30 / 24) == 48          # 59 / 1.25 = 47.2 -> 48 frames
    assert S.scene_frame_count(61, 30 / 24) == 49          # 60 / 1.25 = 48 exactly
    assert S.scene_frame_count(10, 0.5) == 19              # 15 fps take in a 30 fps scene
    up = S.resample_linear(v, 0.5)
    assert np.allclose(up[:, 0], np.arange(19) / 2)
    assert S.scene_frame_count(0, 2.0) == 0
    with pytest.raises(TakeError):
        S.scene_frame_count(5, 0.0)


def test_nan_gaps_stay_gaps():
    v = np.arange(6.0)[:, None]
    v[2] = np.nan
    r = S.resample_linear(v, 0.5)                          # frames 0, .5, 1, 1.5, 2, 2.5 ...
    assert np.isnan(r[3:6, 0]).all() and np.isfinite(r[[0, 1, 2, 6, 7], 0]).all()


def test_nearest_and_frame_maps():
    codes = np.array([[0], [0], [1], [1], [2]])
    r = S.resample_nearest(codes, 30 / 24)
    assert r.shape == (4, 1) and list(r[:, 0]) == [0, 0, 1, 2]   # take frames 0, 1, 3, 4
    assert list(S.take_frame([0, 1, 2, 3], 30 / 24)) == [0, 1, 3, 4]
    assert list(S.scene_offset([0, 5, 10], 30 / 24)) == [0, 4, 8]


def test_source_ranges_merge_flicker():
    src = np.zeros((40, 3), int)
    src[10:30] = 1
    src[15, :2] = 2                    # one frame of flicker inside the cam-1 stretch
    src[35:] = -2                      # blend at the end, 5 frames
    assert S.source_ranges(src, 1) == [(0, 9, 0), (10, 14, 1), (15, 15, 2), (16, 29, 1),
                                       (30, 34, 0), (35, 39, -2)]
    assert S.source_ranges(src, 6) == [(0, 9, 0), (10, 39, 1)]   # 5-frame stretches join
    assert S.source_ranges(src, 100) == [(0, 39, 1)] or len(S.source_ranges(src, 100)) == 1
    assert S.source_ranges(np.zeros((0, 3), int)) == []


def test_source_ranges_keeps_filled_apart_from_other_codes():
    # -3 (filled) must get its own count, not wrap onto the highest sensor's column
    from fusion.result import SOURCE_FILLED, SOURCE_NONE
    src = np.array([[1, 1]] * 4 + [[SOURCE_FILLED, SOURCE_FILLED]] * 3 + [[SOURCE_NONE] * 2] * 2)
    assert S.source_ranges(src) == [(0, 3, 1), (4, 6, SOURCE_FILLED), (7, 8, SOURCE_NONE)]
