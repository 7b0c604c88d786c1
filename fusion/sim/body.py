"""Volumetric body model and a vectorised ray caster (camera at the origin of camera space).

The body is dressed on the canonical points of :mod:`fusion.sim.motion`: capsules for the
limbs, the shoulder and hip girdles and the neck; ellipsoids for the trunk and the head (the
head's axes follow the face direction, so the colour renderer can paint a face on it). Every
primitive knows its material (skin, shirt, trousers, shoes, head) and the canonical points it
is attached to, so a joint is "hidden" only when *another* part of the body covers it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .motion import CI, CANON

# name, a, b, radius, material
CAPSULES = (
    ("upper_arm_l", "shoulder_l", "elbow_l", 0.048, "shirt"),
    ("forearm_l", "elbow_l", "wrist_l", 0.038, "skin"),
    ("hand_l", "wrist_l", "handtip_l", 0.034, "skin"),
    ("upper_arm_r", "shoulder_r", "elbow_r", 0.048, "shirt"),
    ("forearm_r", "elbow_r", "wrist_r", 0.038, "skin"),
    ("hand_r", "wrist_r", "handtip_r", 0.034, "skin"),
    ("thigh_l", "hip_l", "knee_l", 0.075, "trousers"),
    ("shank_l", "knee_l", "ankle_l", 0.055, "trousers"),
    ("foot_l", "ankle_l", "foot_l", 0.045, "shoes"),
    ("thigh_r", "hip_r", "knee_r", 0.075, "trousers"),
    ("shank_r", "knee_r", "ankle_r", 0.055, "trousers"),
    ("foot_r", "ankle_r", "foot_r", 0.045, "shoes"),
    ("neck", "neck", "neck_top", 0.05, "skin"),
    ("shoulders", "shoulder_l", "shoulder_r", 0.065, "shirt"),
    ("hips", "hip_l", "hip_r", 0.095, "trousers"),
)
ELLIPSOIDS = ("torso", "head")
MATERIALS = ("skin", "shirt", "trousers", "shoes", "head")
TORSO_POINTS = ("pelvis", "spine_mid", "spine_chest", "neck", "clavicle_l", "clavicle_r",
                "shoulder_l", "shoulder_r", "hip_l", "hip_r")
HEAD_POINTS = ("head", "neck_top", "nose", "eye_l", "eye_r", "ear_l", "ear_r")
HEAD_SEMI = (0.078, 0.11, 0.098)       # left, up, forward semi-axes (m)


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def attached_mask() -> np.ndarray:
    """(K, P) bool: canonical point k belongs to primitive p (capsules, then ellipsoids)."""
    P = len(CAPSULES) + len(ELLIPSOIDS)
    m = np.zeros((len(CANON), P), bool)
    for p, (_, a, b, _, _) in enumerate(CAPSULES):
        m[CI[a], p] = m[CI[b], p] = True
    nc = len(CAPSULES)
    trunk = [nc] + [i for i, c in enumerate(CAPSULES) if c[0] in ("shoulders", "hips")]
    for n in TORSO_POINTS:
        m[CI[n], trunk] = True
    for n in HEAD_POINTS:
        m[CI[n], nc + 1] = True
    # the hand joints sit inside the hand capsule; thumbs too
    for s in "lr":
        m[CI[f"hand_{s}"], [i for i, c in enumerate(CAPSULES) if c[0] == f"hand_{s}"]] = True
        m[CI[f"thumb_{s}"], [i for i, c in enumerate(CAPSULES) if c[0] in
                             (f"hand_{s}", f"forearm_{s}")]] = True
    return m


@dataclass
class Bodies:
    """Primitives of one or more bodies over F frames, in some frame of reference.

    cap_a, cap_b: (F, Pc, 3); cap_r: (Pc,); ell_c: (F, Pe, 3); ell_Minv: (F, Pe, 3, 3) maps a
    point to the ellipsoid's unit-sphere coordinates (left, up, forward axes). Primitive ids
    run over the capsules, then the ellipsoids; ``cap_mat``/``ell_mat`` index MATERIALS and
    ``cap_body``/``ell_body`` number the bodies (0 = the actor).
    """
    cap_a: np.ndarray
    cap_b: np.ndarray
    cap_r: np.ndarray
    ell_c: np.ndarray
    ell_Minv: np.ndarray
    cap_mat: np.ndarray
    ell_mat: np.ndarray
    cap_body: np.ndarray
    ell_body: np.ndarray
    ell_rad: np.ndarray = None      # (F, Pe) bounding-sphere radius of each ellipsoid

    @property
    def n_caps(self) -> int:
        return self.cap_r.shape[0]

    @property
    def n_prims(self) -> int:
        return self.cap_r.shape[0] + self.ell_mat.shape[0]

    @property
    def material(self) -> np.ndarray:
        return np.concatenate([self.cap_mat, self.ell_mat])

    @property
    def body(self) -> np.ndarray:
        return np.concatenate([self.cap_body, self.ell_body])

    def to_camera(self, world_to_cam: np.ndarray) -> "Bodies":
        R, t = world_to_cam[:3, :3], world_to_cam[:3, 3]
        return Bodies(self.cap_a @ R.T + t, self.cap_b @ R.T + t, self.cap_r,
                      self.ell_c @ R.T + t, self.ell_Minv @ R.T, self.cap_mat, self.ell_mat,
                      self.cap_body, self.ell_body, self.ell_rad)

    def frame(self, f: int) -> "Bodies":
        return Bodies(self.cap_a[f:f + 1], self.cap_b[f:f + 1], self.cap_r,
                      self.ell_c[f:f + 1], self.ell_Minv[f:f + 1], self.cap_mat, self.ell_mat,
                      self.cap_body, self.ell_body, self.ell_rad[f:f + 1])

    @staticmethod
    def concat(items: list) -> "Bodies":
        if len(items) == 1:
            return items[0]
        cat = np.concatenate
        return Bodies(cat([b.cap_a for b in items], 1), cat([b.cap_b for b in items], 1),
                      cat([b.cap_r for b in items]), cat([b.ell_c for b in items], 1),
                      cat([b.ell_Minv for b in items], 1), cat([b.cap_mat for b in items]),
                      cat([b.ell_mat for b in items]),
                      cat([np.full(b.n_caps, i) for i, b in enumerate(items)]),
                      cat([np.full(len(b.ell_mat), i) for i, b in enumerate(items)]),
                      cat([b.ell_rad for b in items], 1))

    def exclusion(self, mask: np.ndarray, body: int = 0) -> np.ndarray:
        """Expand a (J, P_one_body) attachment mask of body ``body`` to this set's layout."""
        J = mask.shape[0]
        ci = np.flatnonzero(self.cap_body == body)
        ei = np.flatnonzero(self.ell_body == body)
        out = np.zeros((J, self.n_prims), bool)
        out[:, ci] = mask[:, :len(ci)]
        out[:, self.n_caps + ei] = mask[:, len(ci):]
        return out


def build(points: np.ndarray, head_fwd: np.ndarray, head_up: np.ndarray,
          scale: float = 1.0) -> Bodies:
    """Primitives for canonical points (F, K, 3) and head axes (F, 3), world frame."""
    F = points.shape[0]
    P = points
    a = np.stack([P[:, CI[c[1]]] for c in CAPSULES], 1)
    b = np.stack([P[:, CI[c[2]]] for c in CAPSULES], 1)
    r = np.array([c[3] for c in CAPSULES]) * scale
    # trunk: from the pelvis to the base of the neck
    pel, neck = P[:, CI["pelvis"]], P[:, CI["neck"]]
    up_t = _unit(neck - pel)
    across = P[:, CI["shoulder_l"]] - P[:, CI["shoulder_r"]] + P[:, CI["hip_l"]] - P[:, CI["hip_r"]]
    left = _unit(across - (across * up_t).sum(-1, keepdims=True) * up_t)
    fwd = np.cross(left, up_t)
    half = np.linalg.norm(neck - pel, axis=-1) / 2 + 0.03
    c_t = (pel + neck) / 2 - up_t * 0.02
    M_t = np.stack([left * 0.155 * scale, up_t * half[:, None], fwd * 0.105 * scale], -1)
    hl = _unit(np.cross(head_up, head_fwd))
    M_h = np.stack([hl * HEAD_SEMI[0] * scale, head_up * HEAD_SEMI[1] * scale,
                    head_fwd * HEAD_SEMI[2] * scale], -1)
    M = np.stack([M_t, M_h], 1)                     # (F, 2, 3, 3) columns = scaled axes
    c = np.stack([c_t, P[:, CI["head"]]], 1)
    Minv = np.linalg.inv(M)
    cap_mat = np.array([MATERIALS.index(x[4]) for x in CAPSULES])
    ell_mat = np.array([MATERIALS.index("shirt"), MATERIALS.index("head")])
    rad = np.linalg.norm(M, axis=-2).max(-1)       # longest semi-axis
    return Bodies(a, b, r, c, Minv, cap_mat, ell_mat, np.zeros(len(CAPSULES), np.int64),
                  np.zeros(2, np.int64), rad)


# ---------------------------------------------------------------------------------------
# Ray casting. Rays start at the camera-space origin; ``rd`` are unit directions (..., 3).
# Every function returns the ray parameter t of the first hit (inf: none); z = t * rd_z.

def _dot(x, y):
    if y.ndim == 1:
        return x @ y
    if x.ndim == 1:
        return y @ x
    return np.einsum("...i,...i->...", x, y)


def hit_sphere(rd, c, r):
    b = _dot(rd, c)
    h = b * b - (_dot(c, c) - r * r)
    with np.errstate(invalid="ignore"):
        t = b - np.sqrt(h)
    return np.where((h >= 0) & (t > 0), t, np.inf)


def hit_capsule(rd, a, b, r):
    """First hit of rays with the capsule (segment a-b, radius r): the union of the finite
    cylinder and two end spheres, so the min of the three first hits."""
    ba = b - a
    oa = -a
    baba = _dot(ba, ba)
    bard = _dot(ba, rd)
    baoa = _dot(ba, oa)
    rdoa = _dot(rd, oa)
    oaoa = _dot(oa, oa)
    A = baba - bard * bard
    B = baba * rdoa - baoa * bard
    C = baba * oaoa - baoa * baoa - r * r * baba
    h = B * B - A * C
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-B - np.sqrt(h)) / A
        y = baoa + t * bard
    ok = (h >= 0) & (A > 1e-12) & (y > 0) & (y < baba) & (t > 0)
    t = np.where(ok, t, np.inf)
    return np.minimum(t, np.minimum(hit_sphere(rd, a, r), hit_sphere(rd, b, r)))


def hit_ellipsoid(rd, c, Minv):
    """Ellipsoid {p : |Minv (p - c)| <= 1}."""
    o = -np.einsum("...ij,...j->...i", Minv, c)
    d = np.einsum("...ij,...j->...i", Minv, rd)
    A = _dot(d, d)
    B = _dot(o, d)
    C = _dot(o, o) - 1.0
    h = B * B - A * C
    with np.errstate(invalid="ignore"):
        t = (-B - np.sqrt(h)) / A
    return np.where((h >= 0) & (t > 0), t, np.inf)


def surface_t(rd: np.ndarray, bodies: Bodies, exclude: "np.ndarray | None" = None):
    """First hit of rays (F, J, 3) with each frame's bodies (camera frame), ignoring
    primitive p for ray j where ``exclude[j, p]``. -> (F, J) ray parameter (inf: miss)."""
    rdx = rd[:, :, None, :]
    tc = hit_capsule(rdx, bodies.cap_a[:, None], bodies.cap_b[:, None],
                     bodies.cap_r[None, None, :])                       # (F, J, Pc)
    te = hit_ellipsoid(rdx, bodies.ell_c[:, None], bodies.ell_Minv[:, None])   # (F, J, Pe)
    t = np.concatenate([tc, te], axis=2)
    if exclude is not None:
        t = np.where(exclude[None], np.inf, t)
    return t.min(axis=2)
