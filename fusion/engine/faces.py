"""Face gating (spec section 1): which sensors does the actor face in each frame?

Two halves. ``FaceDetector.detect`` runs in the one streaming pass over the colour frames:
Haar frontal, then (only when no frontal face is found) profile and flipped-profile cascades,
searched in a box around the projection of the sensor's own Head joint. It returns the
candidate rectangles *relative to the projected head* in units of the expected head size,
which is all that is kept. Everything else (distance from the head, the sequence's size and
position statistics, gap filling; the actor's front, continuity and fallback in
``engine/front.py``) works on those small arrays, so ``refuse`` can change its tolerances
without decoding an image.
"""
from __future__ import annotations

import os

import numpy as np

from ..errors import TakeError
from ..opencv import MESSAGE, need_cv2

REASONS = ("none", "face", "gap_filled", "continuity", "fallback", "no_color")
NONE, FACE, GAP_FILLED, CONTINUITY, FALLBACK, NO_COLOR = range(len(REASONS))

# Candidate rectangles kept per (camera, frame): [dx, dy, size, kind], NaN padded.
MAX_CANDIDATES = 3
KIND_FRONTAL, KIND_PROFILE, KIND_PROFILE_FLIPPED = 0, 1, 2
HEAD_SIZE_M = 0.25      # the expected head size used to scale the search (spec 1)
HEAD_PX = 56.0          # the head's size in the resampled search crop, pixels
SCALE_FACTOR = 1.1      # Haar pyramid step, frontal cascade
# Profile cascades (run twice, plain and flipped, on every frame without a frontal face: with
# 4 sensors at 90 degrees, most frames) use a coarser step: 30 % less face-search time and no
# lost hits on simulated takes. Those takes' turned heads are squeezed frontal photos, which the
# profile cascade rarely finds at any step, so this is not a measurement on real profiles.
PROFILE_SCALE_FACTOR = 1.2
# Face rectangles searched: 0.4 to 1.0 head sizes. Haar's frontal rectangles come out at
# about half the head size (measured 0.45-0.54 on simulated takes, 0.7-0.8 for profiles),
# and the sequence check keeps sizes within face_size_factor (2) of the median, so a
# rectangle over one head size would be thrown away anyway; the larger pyramid levels cost
# 20 % of the search (measured with 1.3 head sizes).
MAX_SIZE = 1.0
PROFILE_RESAMPLE = 20.0 / 24.0   # profile window / frontal window (see FaceDetector._run)


class FaceDetector:
    """The three OpenCV Haar cascades, loaded once."""

    def __init__(self, frontal: str = "haarcascade_frontalface_default.xml"):
        cv2 = need_cv2()
        self.cv2 = cv2
        base = cv2.data.haarcascades
        self.frontal = cv2.CascadeClassifier(os.path.join(base, frontal))
        self.profile = cv2.CascadeClassifier(os.path.join(base, "haarcascade_profileface.xml"))
        if self.frontal.empty() or self.profile.empty():   # a damaged OpenCV install
            raise TakeError(f"{MESSAGE}; OpenCV's face cascades are missing from {base}")

    def _run(self, gray, min_px, max_px, neighbours):
        out = []
        cv2 = self.cv2
        kw = dict(scaleFactor=SCALE_FACTOR, minNeighbors=neighbours,
                  minSize=(min_px, min_px), maxSize=(max_px, max_px))
        r = self.frontal.detectMultiScale(gray, **kw)
        out += [(x, y, w, h, KIND_FRONTAL) for x, y, w, h in np.reshape(r, (-1, 4))]
        if out:
            return out  # a frontal face decides the frame; the profiles only add cost
        # The profile cascade's window is 20 px against the frontal one's 24: shown the crop
        # shrunk by 20/24, it sees a face at the same size relative to its own window as the
        # frontal cascade does, at 0.69 of the pixel work (two profile passes run on most
        # frames: with 4 sensors at 90 degrees most views show no frontal face)
        k = PROFILE_RESAMPLE
        small = cv2.resize(gray, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
        kp = small.shape[1] / gray.shape[1]
        kw.update(scaleFactor=PROFILE_SCALE_FACTOR,
                  minSize=(max(int(round(min_px * kp)), 20),) * 2,
                  maxSize=(max(int(round(max_px * kp)), 21),) * 2)
        back = lambda v: v / kp
        r = self.profile.detectMultiScale(small, **kw)
        out += [(back(x), back(y), back(w), back(h), KIND_PROFILE)
                for x, y, w, h in np.reshape(r, (-1, 4))]
        r = self.profile.detectMultiScale(cv2.flip(small, 1), **kw)
        W = small.shape[1]
        out += [(back(W - x - w), back(y), back(w), back(h), KIND_PROFILE_FLIPPED)
                for x, y, w, h in np.reshape(r, (-1, 4))]
        return out

    def detect(self, image_bgr: np.ndarray, head_uv, head_px: float, region_scale: float,
               neighbours: int = 3) -> np.ndarray:
        """Faces near the projected head. head_uv (2,) colour pixels, head_px the expected head
        size in pixels. Returns (MAX_CANDIDATES, 4) [dx, dy, size, kind] with dx, dy the rect
        centre minus the head and size the rect side, all divided by head_px; NaN padded;
        the candidates nearest the head first."""
        out = np.full((MAX_CANDIDATES, 4), np.nan, np.float32)
        if not (np.isfinite(head_uv).all() and np.isfinite(head_px) and head_px >= 4):
            return out
        H, W = image_bgr.shape[:2]
        half = 0.5 * region_scale * head_px
        x0, x1 = int(max(0, head_uv[0] - half)), int(min(W, head_uv[0] + half + 1))
        y0, y1 = int(max(0, head_uv[1] - half)), int(min(H, head_uv[1] + half + 1))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return out
        crop = image_bgr[y0:y1, x0:x1]
        # The crop is resampled so the head spans HEAD_PX pixels: small heads become large
        # enough for the cascades' 20-24 px windows, large ones cost no more than small ones.
        scale = HEAD_PX / head_px
        # a crop that would shrink below the cascades' 20 px window holds no face (and an
        # absurd head size, e.g. from fx = 65535 on a 64 px image, would resize it to 0 px)
        if min(y1 - y0, x1 - x0) * scale < 20:
            return out
        if abs(scale - 1.0) > 0.05:
            crop = self.cv2.resize(crop, None, fx=scale, fy=scale,
                                   interpolation=self.cv2.INTER_AREA if scale < 1
                                   else self.cv2.INTER_LINEAR)
        else:
            scale = 1.0
        gray = self._gray(crop)
        # a face rectangle is about half to one head size; search only those sizes
        rects = self._run(gray, max(int(0.4 * HEAD_PX), 20), int(MAX_SIZE * HEAD_PX), neighbours)
        return self._pack(rects, scale, x0, y0, head_uv, head_px)

    def detect_full(self, image_bgr: np.ndarray, neighbours: int = 3, min_px: int = 20):
        """Whole-frame detection (what the region search replaces), for the benchmark:
        list of (x, y, w, h, kind) in image pixels."""
        gray = self._gray(image_bgr)
        return self._run(gray, min_px, max(gray.shape), neighbours)

    def _gray(self, bgr):
        # no histogram equalisation: on a small crop dominated by background and clothes it
        # distorts the face (measured: 88 % -> 56 % of front-facing heads found)
        cv2 = self.cv2
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) if bgr.ndim == 3 else bgr

    @staticmethod
    def _pack(rects, scale, x0, y0, head_uv, head_px):
        out = np.full((MAX_CANDIDATES, 4), np.nan, np.float32)
        rows = []
        for x, y, w, h, kind in rects:
            cx = x0 + (x + w / 2.0) / scale
            cy = y0 + (y + h / 2.0) / scale
            rows.append(((cx - head_uv[0]) / head_px, (cy - head_uv[1]) / head_px,
                         (w / scale) / head_px, kind))
        rows.sort(key=lambda r: r[0] ** 2 + r[1] ** 2)
        for i, r in enumerate(rows[:MAX_CANDIDATES]):
            out[i] = r
        return out


def head_in_color(camera, head_cam: np.ndarray):
    """Project the sensor's Head joint (depth camera space, (3,)) into its colour image.
    Returns (uv (2,), expected head size in colour pixels); NaN when behind the camera."""
    p = camera.depth_to_color_points(np.asarray(head_cam, np.float64))
    K = camera.color_K
    uv = K.project(p)
    with np.errstate(invalid="ignore", divide="ignore"):
        size = HEAD_SIZE_M / p[2] * K.fx if p[2] > 1e-3 else np.nan
    return uv, float(size)


def accept_candidates(cand: np.ndarray, max_dist: float, size_factor: float,
                      pos_tol: float, min_stats: int = 5) -> np.ndarray:
    """The sequence sanity checks on stored candidates cand (C, T, K, 4).

    1. a face far from the head (centre beyond max_dist head sizes) is rejected;
    2. over the whole sequence learn the plausible relative size and position (medians of
       the survivors of 1, pooled over sensors, as all are relative to the projected head) and
       reject rectangles more than size_factor times too small or large, or whose offset is
       more than pos_tol head sizes from the typical one (needs min_stats faces to learn).
    Returns (C, T) bool: a face passed."""
    dx, dy, size = cand[..., 0], cand[..., 1], cand[..., 2]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(size) & (np.hypot(dx, dy) <= max_dist)
        if ok.sum() >= min_stats:
            s_med = np.median(size[ok])
            ox, oy = np.median(dx[ok]), np.median(dy[ok])
            ok &= (size >= s_med / size_factor) & (size <= s_med * size_factor)
            ok &= np.hypot(dx - ox, dy - oy) <= pos_tol
    return ok.any(axis=-1)


def drop_isolated(found: np.ndarray, window: int, min_support: int) -> np.ndarray:
    """(C, T) bool: keep a detection only where at least ``min_support`` detections (itself
    included) lie within +-window frames. A face seen once in a long run without one is a
    false positive (hair from behind, a poster) far more often than a real glimpse; left in,
    it would make a back-facing, mirrored skeleton a candidate. Ours, part of the sequence
    sanity checks."""
    if min_support <= 1 or found.shape[1] == 0:
        return found.copy()
    T = found.shape[1]
    cs = np.concatenate([np.zeros((found.shape[0], 1)), np.cumsum(found, axis=1)], axis=1)
    t = np.arange(T)
    support = cs[:, np.minimum(T, t + window + 1)] - cs[:, np.maximum(0, t - window)]
    return found & (support >= min_support)


def fill_gaps(found: np.ndarray, max_gap: int) -> np.ndarray:
    """(C, T) bool -> (C, T) bool: runs of at most max_gap frames without a face between two
    frames with one (the face assumed occluded)."""
    C, T = found.shape
    out = np.zeros_like(found)
    if max_gap <= 0:
        return out
    idx = np.arange(T)
    for c in range(C):
        f = found[c]
        if not f.any():
            continue
        last = np.maximum.accumulate(np.where(f, idx, -1))            # last face at or before
        nxt = np.minimum.accumulate(np.where(f, idx, T)[::-1])[::-1]  # next face at or after
        gap = nxt - last - 1
        out[c] = ~f & (last >= 0) & (nxt < T) & (gap <= max_gap)
    return out


def near_faced(faced: np.ndarray, k: int) -> np.ndarray:
    """(C, T) bool: within k frames (before or after) of a faced frame. The first registration
    pass uses it: continuity needs the sensors registered, and with the sensors 90 degrees
    apart the actor is rarely seen face-on by two at once, so frames just after (or before) a
    face are where two sensors overlap. An actor does not turn 90 degrees in k frames."""
    C, T = faced.shape
    if k <= 0 or T == 0:
        return faced.copy()
    idx = np.arange(T)
    out = np.zeros_like(faced)
    for c in range(C):
        f = faced[c]
        if not f.any():
            continue
        last = np.maximum.accumulate(np.where(f, idx, -10 * T))
        nxt = np.minimum.accumulate(np.where(f, idx, 10 * T)[::-1])[::-1]
        out[c] = (idx - last <= k) | (nxt - idx <= k)
    return out
