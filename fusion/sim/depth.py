"""Kinect-like depth frames: z-buffered body + room, noise growing with z^2, structured-light
quantisation, missing readings at silhouette edges, the projector's shadow, interference
holes and speckle. uint16 millimetres, 0 = no reading (take-format v1)."""
from __future__ import annotations

import numpy as np

from .render import pixel_rays, raster_bodies


class DepthRenderer:
    """One per camera: caches the static room depth."""

    def __init__(self, K, room_t: np.ndarray, preset, model, n_sensors: int):
        self.K = K
        self.rdz = pixel_rays(K)[..., 2]
        self.room_t = room_t
        self.preset = preset
        self.model = model
        self.n_sensors = n_sensors

    def true_z(self, bodies_cam) -> tuple:
        """Noise-free z (H, W) metres and the body raster of one frame."""
        br = raster_bodies(self.K, bodies_cam)
        t = np.minimum(br.t, self.room_t)
        return t * self.rdz, br

    def render(self, bodies_cam, rng: np.random.Generator) -> np.ndarray:
        z, _ = self.true_z(bodies_cam)
        return self.corrupt(z, rng)

    def corrupt(self, z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        p, m = self.preset, self.model
        H, W = z.shape
        zn = z + rng.standard_normal(z.shape, dtype=np.float32) * (p.noise_a + p.noise_b * z * z)
        if p.disparity_k > 0:                   # structured light measures disparity steps
            zn = p.disparity_k / np.maximum(np.round(p.disparity_k / zn), 1.0)
        bad = (z < p.min_range_m) | (z > p.max_range_m) | ~np.isfinite(zn)
        # Depth discontinuities (silhouette edges): readings often missing there.
        jump = 0.05 + 0.02 * z
        edge = np.zeros_like(bad)
        dx = np.abs(np.diff(z, axis=1)) > jump[:, 1:]
        dy = np.abs(np.diff(z, axis=0)) > jump[1:, :]
        edge[:, 1:] |= dx
        edge[:, :-1] |= dx
        edge[1:, :] |= dy
        edge[:-1, :] |= dy
        bad |= edge & (rng.random(z.shape, dtype=np.float32) < m.depth_edge_dropout)
        # The projector's shadow: background just beside the left side of a foreground edge.
        for k in range(1, p.shadow_px + 1):
            bad[:, :-k] |= (z[:, :-k] - z[:, k:]) > 0.25
        # Interference of other structured-light sensors: blobs of missing readings.
        if p.disparity_k > 0 and self.n_sensors > 1 and m.interference_holes > 0:
            n = rng.poisson(m.interference_holes * (self.n_sensors - 1))
            r0, r1 = m.interference_radius_px
            for _ in range(int(n)):
                cu, cv = rng.uniform(0, W), rng.uniform(0, H)
                ru, rv = rng.uniform(r0, r1 + 1e-9), rng.uniform(r0, r1 + 1e-9)
                u0, u1 = int(max(0, cu - ru)), int(min(W, cu + ru + 1))
                v0, v1 = int(max(0, cv - rv)), int(min(H, cv + rv + 1))
                if u0 >= u1 or v0 >= v1:
                    continue
                uu = (np.arange(u0, u1) - cu) / max(ru, 1e-6)
                vv = (np.arange(v0, v1) - cv) / max(rv, 1e-6)
                bad[v0:v1, u0:u1] |= (uu[None] ** 2 + vv[:, None] ** 2) <= 1
        if m.speckle_rate > 0:
            bad |= rng.random(z.shape, dtype=np.float32) < m.speckle_rate
        mm = np.round(np.where(bad, 0.0, zn) * 1000.0)
        return np.clip(mm, 0, 65535).astype(np.uint16)
