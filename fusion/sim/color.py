"""Colour frames: a shaded body in a room, a real face photo on the head.

The face is a photo mapped orthographically onto the front of the head ellipsoid, so a head
turned towards the sensor shows the photo undistorted, a head turned away squeezes it and
hides part of it, and from behind only hair shows. The default photo is scikit-image's
bundled public-domain astronaut (``skimage.data.astronaut()``), which OpenCV's Haar cascades
detect; scikit-image is a development dependency only, so without it and without a user image
(``face_image=`` / ``--face-image``) the colour frames have no face and a warning says so.
An optional face "poster" on a wall is a false positive for the face detector.
"""
from __future__ import annotations

import os

import numpy as np

from ..errors import TakeError
from .body import MATERIALS
from .render import pixel_rays, raster_bodies, room_hits

# crop of the astronaut photo (rows, cols) that covers the front of the head
ASTRONAUT_CROP = (45, 195, 165, 290)
# BGR base colours
COLORS = dict(skin=(120, 150, 200), shirt=(150, 80, 40), trousers=(70, 55, 45),
              shoes=(30, 30, 35), hair=(25, 35, 50))
SECOND_SHIRT = (40, 120, 170)


def load_face_image(face_image, warnings: list):
    """The face photo as a BGR uint8 array, or None (no face, with a warning)."""
    if face_image is None:
        try:
            from skimage import data      # development dependency only: import lazily
        except ImportError:
            warnings.append("scikit-image is not installed and no face image was given: "
                            "colour frames have no face (pass face_image= / --face-image)")
            return None
        rgb = data.astronaut()
        r0, r1, c0, c1 = ASTRONAUT_CROP
        return np.ascontiguousarray(rgb[r0:r1, c0:c1, ::-1])
    if isinstance(face_image, np.ndarray):
        a = face_image
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3 or min(a.shape[:2]) < 16:
            raise TakeError(f"face image must be a (H, W, 3) uint8 BGR array of at least "
                            f"16x16, got {a.dtype} {a.shape}")
        return np.ascontiguousarray(a)
    path = os.fspath(face_image)
    import cv2
    if not os.path.isfile(path):
        raise TakeError("face image not found", path)
    if os.path.getsize(path) > 50_000_000:
        raise TakeError("face image is larger than 50 MB", path)
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None or min(img.shape[:2]) < 16:
        raise TakeError("not a readable image of at least 16x16 pixels (PNG or JPEG)", path)
    if img.shape[0] * img.shape[1] > 4096 * 4096:
        raise TakeError("face image is larger than 4096x4096 pixels", path)
    return img


def _sample(img, rows, cols):
    """Bilinear lookup of img (H, W, 3) at float coordinates."""
    H, W = img.shape[:2]
    r = np.clip(rows, 0, H - 1.001)
    c = np.clip(cols, 0, W - 1.001)
    r0, c0 = r.astype(np.int64), c.astype(np.int64)
    fr, fc = (r - r0)[:, None], (c - c0)[:, None]
    a = img[r0, c0] * (1 - fc) + img[r0, c0 + 1] * fc
    b = img[r0 + 1, c0] * (1 - fc) + img[r0 + 1, c0 + 1] * fc
    return a * (1 - fr) + b * fr


class ColorRenderer:
    """One per camera; the room image is static and cast once."""

    def __init__(self, cam, room, face, model, face_poster: bool = False):
        self.K = cam.color_K
        self.world_to_color = cam.world_to_color
        color_to_world = np.linalg.inv(self.world_to_color)
        self.rd = pixel_rays(self.K)
        self.face = face
        self.model = model
        t, pts, face_id = room_hits(self.K, color_to_world, room)
        self.background = self._room(pts, face_id, room, face if face_poster else None)
        self.light = np.array([0.3, 0.6, -0.74])    # camera space: from above, near the sensor
        self.light /= np.linalg.norm(self.light)

    def _room(self, pts, face_id, room, poster):
        H, W = face_id.shape
        img = np.empty((H, W, 3))
        x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
        # floor: a 0.5 m checker of two greys
        chk = ((np.floor(x / 0.5) + np.floor(z / 0.5)) % 2)[..., None]
        floor = np.array([110, 120, 125]) * (1 - chk) + np.array([85, 92, 98]) * chk
        wall_base = np.array([150, 175, 190]) * (0.85 + 0.15 * np.clip(y / room.height_m, 0, 1))[..., None]
        stripe = (np.abs(y - 1.0) < 0.05)[..., None]
        wall = np.where(stripe, np.array([90, 110, 140]), wall_base)
        ceiling = np.full((H, W, 3), 200.0)
        img[:] = np.where((face_id == 0)[..., None], floor,
                          np.where((face_id == 1)[..., None], ceiling, wall))
        # shade the walls a little differently so the room reads in 3D
        for f, k in ((2, 0.9), (3, 0.8), (4, 1.0), (5, 0.7)):
            img[face_id == f] *= k
        if poster is not None:
            # a face poster on the far (-z) wall, off-centre: a false positive for detectors
            cx, cy, hw, hh = 1.2, 1.5, 0.22, 0.28
            m = ((face_id == 4) & (np.abs(x - cx) < hw) & (np.abs(y - cy) < hh))
            if m.any():
                H2, W2 = poster.shape[:2]
                # seen from inside the room facing -z, +x is to the viewer's right
                cols = (x[m] - (cx - hw)) / (2 * hw) * (W2 - 1)
                rows = ((cy + hh) - y[m]) / (2 * hh) * (H2 - 1)
                img[m] = _sample(poster.astype(np.float64), rows, cols)
        return img.astype(np.float32)

    def render(self, bodies_world: list, k: int, rng: np.random.Generator) -> np.ndarray:
        """BGR uint8 colour frame ``k`` of the given bodies (world-frame Bodies, F frames)."""
        from .body import Bodies
        bc = Bodies.concat([b.frame(k) for b in bodies_world]).to_camera(self.world_to_color)
        br = raster_bodies(self.K, bc, shading=True)
        img = self.background.copy()
        hit = br.prim >= 0
        if hit.any():
            mats = bc.material[br.prim[hit]]
            bodies = bc.body[br.prim[hit]]
            base = np.array([COLORS.get(MATERIALS[i], COLORS["skin"]) if MATERIALS[i] != "head"
                             else COLORS["skin"] for i in range(len(MATERIALS))], np.float64)
            col = base[mats]
            col[(mats == MATERIALS.index("shirt")) & (bodies > 0)] = SECOND_SHIRT
            n = br.normal[hit]
            lam = np.clip(n @ self.light, 0, 1)
            shade = (0.45 + 0.55 * lam)[:, None]
            is_head = mats == MATERIALS.index("head")
            if is_head.any():
                loc = br.local[hit][is_head]
                col[is_head] = self._head(loc, bodies[is_head] == 0)
                shade[is_head] = (0.75 + 0.25 * lam[is_head])[:, None]
            img[hit] = col * shade
        if self.model.color_noise > 0:
            img += (rng.standard_normal(img.shape[:2], dtype=np.float32)
                    * np.float32(self.model.color_noise))[..., None]
        return np.clip(img, 0, 255).astype(np.uint8)

    def _head(self, loc, is_actor):
        """Colour of head pixels from their unit-sphere coordinates (x left, y up, z fwd)."""
        lx, ly, lz = loc[:, 0], loc[:, 1], loc[:, 2]
        col = np.empty((loc.shape[0], 3))
        col[:] = COLORS["skin"]
        hair = (ly > 0.72) | ((lz < 0.1) & (ly > -0.55))
        col[hair] = COLORS["hair"]
        if self.face is not None:
            H, W = self.face.shape[:2]
            # orthographic projection of the photo onto the front of the head; the photo's
            # subject faces the viewer, so the actor's left (+x) is the photo's right
            # an oval of the photo, fading to skin towards the sides of the head
            front = ((lz > 0.25) & ((lx / 0.9) ** 2 + ((ly + 0.02) / 0.96) ** 2 < 1)
                     & is_actor)
            if front.any():
                cols = (0.5 + lx[front] / 1.84) * (W - 1)
                rows = (0.95 - ly[front]) / 1.93 * (H - 1)
                col[front] = _sample(self.face.astype(np.float64), rows, cols)
        return col
