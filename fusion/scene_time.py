"""A take on a scene's timeline: its frames at the scene's rate, and its source ranges.

Blender's own importers leave the scene's frame rate alone, so a 30 fps take goes into a
24 fps scene by *resampling*: scene frame ``i`` (counted from the take's start frame) shows
the take at time ``i / scene_fps``, i.e. take frame ``x = i * ratio`` with
``ratio = take_fps / scene_fps``, linearly interpolated between the two take frames around
``x``. So the action lasts as long in seconds as the take (within one scene frame). With
``ratio == 1`` everything here is the identity.

Also the markers' ranges: one marker per stretch in which one sensor provides most joints,
stretches shorter than a minimum merged into a neighbour, so sensor flicker does not bury
the timeline in markers.
"""
from __future__ import annotations

import numpy as np

from .errors import TakeError


def check_ratio(ratio: float) -> float:
    ratio = float(ratio)
    if not np.isfinite(ratio) or ratio <= 0:
        raise TakeError(f"frame-rate ratio (take fps / scene fps) must be > 0, got {ratio}")
    return ratio


def scene_frame_count(n_take: int, ratio: float) -> int:
    """Scene frames that show a take of ``n_take`` frames (its first to its last frame)."""
    ratio = check_ratio(ratio)
    if n_take <= 0:
        return 0
    # the small epsilon keeps e.g. 59 * (24/30) / (24/30) from rounding down
    return int(np.floor((n_take - 1) / ratio + 1e-9)) + 1


def take_positions(n_scene: int, ratio: float) -> np.ndarray:
    """(n_scene,) fractional take frame shown on each scene frame."""
    return np.arange(n_scene, dtype=np.float64) * check_ratio(ratio)


def resample_linear(values: np.ndarray, ratio: float) -> np.ndarray:
    """Take-rate samples (T, ...) -> scene-rate samples (T', ...), linearly interpolated; a
    scene frame whose neighbouring take frames are not both finite is NaN."""
    values = np.asarray(values, dtype=np.float64)
    T = values.shape[0]
    if check_ratio(ratio) == 1.0 or T == 0:
        return values.copy()
    x = take_positions(scene_frame_count(T, ratio), ratio)
    a = np.clip(np.floor(x + 1e-9).astype(np.int64), 0, T - 1)
    b = np.minimum(a + 1, T - 1)
    w = (x - a).reshape((-1,) + (1,) * (values.ndim - 1))
    w = np.where(w < 1e-9, 0.0, w)
    out = values[a] * (1.0 - w) + values[b] * w
    exact = (w == 0.0)
    # where the scene frame falls on a take frame, the take's value (NaN or not) as it is
    return np.where(exact, values[a], out)


def resample_nearest(values: np.ndarray, ratio: float) -> np.ndarray:
    """Take-rate samples (T, ...) -> scene-rate (T', ...), each the nearest take frame's (for
    codes such as the source sensor or a tracking state)."""
    values = np.asarray(values)
    T = values.shape[0]
    if check_ratio(ratio) == 1.0 or T == 0:
        return values.copy()
    x = take_positions(scene_frame_count(T, ratio), ratio)
    return values[np.clip(np.floor(x + 0.5).astype(np.int64), 0, T - 1)]


def take_frame(scene_offset, ratio: float):
    """Take frame (int) shown at ``scene_offset`` frames after the take's start frame."""
    return np.floor(np.asarray(scene_offset, dtype=np.float64) * check_ratio(ratio)
                    + 0.5).astype(np.int64)


def scene_offset(take_frames, ratio: float):
    """Scene frames after the take's start frame (int) nearest to take frames."""
    return np.floor(np.asarray(take_frames, dtype=np.float64) / check_ratio(ratio)
                    + 0.5).astype(np.int64)


def source_ranges(source: np.ndarray, min_frames: int = 1) -> list:
    """[(first, last, code)] stretches of the per-frame majority source of ``source`` (T, J)
    int codes (negative: blend / none). A stretch shorter than ``min_frames`` joins the
    longer of its neighbours, so the list has one entry per lasting range; neighbours with
    the same code then merge."""
    src = np.asarray(source)
    if src.ndim != 2 or src.shape[0] == 0:
        return []
    T = src.shape[0]
    # every negative code (blend, filled, none) gets its own column
    off = max(0, -int(src.min()))
    K = max(int(src.max()), 0) + off + 1
    counts = np.zeros((T, K), np.int64)
    rows = np.repeat(np.arange(T), src.shape[1])
    np.add.at(counts, (rows, src.reshape(-1) + off), 1)
    major = np.argmax(counts, axis=1) - off
    cuts = np.flatnonzero(np.diff(major) != 0) + 1
    runs = [[int(a), int(b) - 1, int(major[a])]
            for a, b in zip(np.r_[0, cuts], np.r_[cuts, T])]
    min_frames = max(1, int(min_frames))
    while len(runs) > 1:
        lengths = [r[1] - r[0] + 1 for r in runs]
        k = int(np.argmin(lengths))
        if lengths[k] >= min_frames:
            break
        left = lengths[k - 1] if k > 0 else -1
        right = lengths[k + 1] if k + 1 < len(runs) else -1
        into = k - 1 if left >= right else k + 1
        runs[into][0] = min(runs[into][0], runs[k][0])
        runs[into][1] = max(runs[into][1], runs[k][1])
        del runs[k]
        merged = [runs[0]]
        for r in runs[1:]:
            if r[2] == merged[-1][2]:
                merged[-1][1] = r[1]
            else:
                merged.append(r)
        runs = merged
    return [tuple(r) for r in runs]
