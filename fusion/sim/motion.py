"""Motions for the simulator: a canonical anatomical skeleton over time, world frame.

World frame (as the ground truth): Kinect-like axes, y up, metres, floor at y = 0, the actor
around the origin. A :class:`Motion` holds *canonical points* (``CANON``: pelvis, spine,
shoulders, ... richer than any Kinect joint set) sampled at its own rate, plus the head's
orientation (``head_fwd``, ``head_up``). Joint sets are read off the canonical points with
``Motion.joints(joint_set)`` (where each SDK puts its joints, see ``JOINT_MAP``), and the body
model (``fusion.sim.body``) dresses the same points with volume.

Builtin procedural motions need no data files: ``walk360`` (a walk on a small circle, so the
actor turns through 360 degrees and faces every sensor in turn) and ``boxing`` (guard, jabs,
crosses and hooks with a bouncing stance, fast hands).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import TakeError
from ..joints import JointSet

CANON = (
    "pelvis", "spine_mid", "spine_chest", "neck", "neck_top", "head",
    "nose", "eye_l", "eye_r", "ear_l", "ear_r",
    "clavicle_l", "shoulder_l", "elbow_l", "wrist_l", "hand_l", "handtip_l", "thumb_l",
    "clavicle_r", "shoulder_r", "elbow_r", "wrist_r", "hand_r", "handtip_r", "thumb_r",
    "hip_l", "knee_l", "ankle_l", "foot_l",
    "hip_r", "knee_r", "ankle_r", "foot_r",
)
CI = {n: i for i, n in enumerate(CANON)}

# Where each SDK puts its joints, as canonical points. "neck" is the base of the neck between
# the shoulders (Kinect v1 ShoulderCenter / v2 SpineShoulder); "hand" the palm centre beyond
# the wrist; "foot" the toe base; "head" the centre of the head.
JOINT_MAP = {
    "kinect_v1": dict(
        HipCenter="pelvis", Spine="spine_mid", ShoulderCenter="neck", Head="head",
        ShoulderLeft="shoulder_l", ElbowLeft="elbow_l", WristLeft="wrist_l",
        HandLeft="hand_l", ShoulderRight="shoulder_r", ElbowRight="elbow_r",
        WristRight="wrist_r", HandRight="hand_r", HipLeft="hip_l", KneeLeft="knee_l",
        AnkleLeft="ankle_l", FootLeft="foot_l", HipRight="hip_r", KneeRight="knee_r",
        AnkleRight="ankle_r", FootRight="foot_r"),
    "kinect_v2": dict(
        SpineBase="pelvis", SpineMid="spine_mid", Neck="neck_top", Head="head",
        ShoulderLeft="shoulder_l", ElbowLeft="elbow_l", WristLeft="wrist_l",
        HandLeft="hand_l", ShoulderRight="shoulder_r", ElbowRight="elbow_r",
        WristRight="wrist_r", HandRight="hand_r", HipLeft="hip_l", KneeLeft="knee_l",
        AnkleLeft="ankle_l", FootLeft="foot_l", HipRight="hip_r", KneeRight="knee_r",
        AnkleRight="ankle_r", FootRight="foot_r", SpineShoulder="neck",
        HandTipLeft="handtip_l", ThumbLeft="thumb_l", HandTipRight="handtip_r",
        ThumbRight="thumb_r"),
    "azure_kinect": dict(
        PELVIS="pelvis", SPINE_NAVEL="spine_mid", SPINE_CHEST="spine_chest", NECK="neck",
        CLAVICLE_LEFT="clavicle_l", SHOULDER_LEFT="shoulder_l", ELBOW_LEFT="elbow_l",
        WRIST_LEFT="wrist_l", HAND_LEFT="hand_l", HANDTIP_LEFT="handtip_l",
        THUMB_LEFT="thumb_l", CLAVICLE_RIGHT="clavicle_r", SHOULDER_RIGHT="shoulder_r",
        ELBOW_RIGHT="elbow_r", WRIST_RIGHT="wrist_r", HAND_RIGHT="hand_r",
        HANDTIP_RIGHT="handtip_r", THUMB_RIGHT="thumb_r", HIP_LEFT="hip_l",
        KNEE_LEFT="knee_l", ANKLE_LEFT="ankle_l", FOOT_LEFT="foot_l", HIP_RIGHT="hip_r",
        KNEE_RIGHT="knee_r", ANKLE_RIGHT="ankle_r", FOOT_RIGHT="foot_r", HEAD="head",
        NOSE="nose", EYE_LEFT="eye_l", EAR_LEFT="ear_l", EYE_RIGHT="eye_r",
        EAR_RIGHT="ear_r"),
}

UP = np.array([0.0, 1.0, 0.0])


def canon_index(joint_set: JointSet) -> np.ndarray:
    """Canonical point index of each joint of ``joint_set`` (SDK order)."""
    m = JOINT_MAP.get(joint_set.name)
    if m is None:
        raise TakeError(f"the simulator has no joint placement for joint set {joint_set.name}")
    return np.array([CI[m[n]] for n in joint_set.names], np.int64)


def _unit(v, axis=-1):
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.maximum(n, 1e-12)


def yaw_matrix(yaw) -> np.ndarray:
    """(..., 3, 3) rotation about +y by ``yaw`` radians (+z turns towards +x)."""
    yaw = np.asarray(yaw, np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(yaw.shape + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 2] = s
    R[..., 1, 1] = 1.0
    R[..., 2, 0] = -s
    R[..., 2, 2] = c
    return R


@dataclass
class Motion:
    """Canonical points over time. ``points`` (N, K, 3) world metres; ``head_fwd`` and
    ``head_up`` (N, 3) unit vectors of the face direction and the head's up; ``fps`` the rate
    of the samples (the "mocap rate" of the ground truth)."""
    name: str
    fps: float
    points: np.ndarray
    head_fwd: np.ndarray
    head_up: np.ndarray
    source: str = ""
    warnings: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def __len__(self):
        return int(self.points.shape[0])

    @property
    def duration_s(self) -> float:
        return (len(self) - 1) / self.fps

    def joints(self, joint_set: JointSet) -> np.ndarray:
        """(N, J, 3) world positions of the joint set's joints."""
        return self.points[:, canon_index(joint_set)]

    def forward(self) -> np.ndarray:
        """(N, 3) horizontal unit direction the torso faces (from the shoulder and hip lines)."""
        p = self.points
        across = (p[:, CI["shoulder_l"]] - p[:, CI["shoulder_r"]]
                  + p[:, CI["hip_l"]] - p[:, CI["hip_r"]])
        f = np.cross(across, UP)      # forward = left x up
        f[:, 1] = 0.0
        return _unit(f)

    def sample(self, t_s) -> "Motion":
        """Linear interpolation at times ``t_s`` (seconds from the first sample), clamped."""
        t = np.clip(np.asarray(t_s, np.float64) * self.fps, 0, len(self) - 1)
        i0 = np.minimum(np.floor(t).astype(np.int64), len(self) - 1)
        i1 = np.minimum(i0 + 1, len(self) - 1)
        w = (t - i0)[:, None, None]
        pts = self.points[i0] * (1 - w) + self.points[i1] * w
        w2 = w[:, 0]
        hf = _unit(self.head_fwd[i0] * (1 - w2) + self.head_fwd[i1] * w2)
        hu = _unit(self.head_up[i0] * (1 - w2) + self.head_up[i1] * w2)
        return replace(self, points=pts, head_fwd=hf, head_up=hu, fps=0.0)

    def resampled(self, fps: float, n: "int | None" = None) -> "Motion":
        """The same motion at another rate (``n`` samples; default the whole clip)."""
        if n is None:
            n = int(np.floor(self.duration_s * fps + 1e-9)) + 1
        m = self.sample(np.arange(n) / fps)
        m.fps = float(fps)
        return m

    def transformed(self, R: np.ndarray, t: np.ndarray) -> "Motion":
        """Apply per-sample rotations R (N,3,3) or (3,3) and translations t (N,3) or (3,)."""
        R = np.broadcast_to(R, (len(self), 3, 3))
        t = np.broadcast_to(t, (len(self), 3))
        pts = np.einsum("nij,nkj->nki", R, self.points) + t[:, None]
        return replace(self, points=pts, head_fwd=np.einsum("nij,nj->ni", R, self.head_fwd),
                       head_up=np.einsum("nij,nj->ni", R, self.head_up))

    def placed(self, center=(0.0, 0.0), face_yaw_deg: "float | None" = None,
               in_place: bool = False) -> "Motion":
        """Put the actor in the rig: the mean horizontal pelvis position at ``center`` (x, z),
        feet on the floor (lowest foot point over the clip at y = 0.02, where the toe base
        sits), optionally turned so the first frame faces ``face_yaw_deg`` (0 = +z), and
        with ``in_place`` the pelvis's horizontal travel removed (a treadmill walk)."""
        p = self.points.copy()
        pel = p[:, CI["pelvis"]]
        if in_place:
            p[:, :, [0, 2]] -= (pel[:, [0, 2]] - pel[:1, [0, 2]])[:, None]
        m = replace(self, points=p)
        if face_yaw_deg is not None:
            f0 = m.forward()[0]
            cur = np.arctan2(f0[0], f0[2])
            R = yaw_matrix(np.radians(face_yaw_deg) - cur)
            m = m.transformed(R, np.zeros(3))
        pel = m.points[:, CI["pelvis"]]
        feet = m.points[:, [CI["foot_l"], CI["foot_r"], CI["ankle_l"], CI["ankle_r"]], 1]
        shift = np.array([center[0] - pel[:, 0].mean(), 0.02 - feet.min(),
                          center[1] - pel[:, 2].mean()])
        return m.transformed(np.eye(3), shift)

    def turned(self, degrees: float = 360.0) -> "Motion":
        """Add a smooth yaw ramp (ease in/out) of ``degrees`` over the clip, about the vertical
        axis through the mean pelvis position."""
        n = len(self)
        s = np.linspace(0.0, 1.0, n)
        yaw = np.radians(degrees) * (s * s * (3 - 2 * s))
        c = self.points[:, CI["pelvis"]].mean(axis=0) * np.array([1, 0, 1])
        R = yaw_matrix(yaw)
        m = self.transformed(np.eye(3), -c)
        m = m.transformed(R, np.zeros(3))
        return m.transformed(np.eye(3), c)


# ----------------------------------------------------------------------------------------
# Procedural bodies

# Segment lengths for a 1.75 m adult (anthropometric fractions of stature, Winter 2009).
BODY = dict(thigh=0.43, shank=0.43, hip_half=0.09, upper_arm=0.30, forearm=0.26,
            hand=0.08, handtip=0.18, shoulder_half=0.18, spine_mid=0.20, spine_chest=0.33,
            neck=0.47, neck_top=0.10, head=0.22, ankle_h=0.08)


def _frame(yaw):
    """Body frame axes for heading yaw (N,): forward, left (N,3) each."""
    f = np.stack([np.sin(yaw), np.zeros_like(yaw), np.cos(yaw)], -1)
    l = np.stack([np.cos(yaw), np.zeros_like(yaw), -np.sin(yaw)], -1)
    return f, l


def two_bone_ik(root, target, l1, l2, pole):
    """Middle joint of a two-bone chain from ``root`` reaching for ``target`` (clamped to
    reach), bending towards ``pole`` (a direction). All (N,3)."""
    d = target - root
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    dist_c = np.clip(dist, abs(l1 - l2) + 1e-3, l1 + l2 - 1e-3)
    dn = d / np.maximum(dist, 1e-9)
    end = root + dn * dist_c
    a = (l1 ** 2 - l2 ** 2 + dist_c ** 2) / (2 * dist_c)
    h = np.sqrt(np.maximum(l1 ** 2 - a ** 2, 0.0))
    side = pole - (pole * dn).sum(-1, keepdims=True) * dn
    side = _unit(side)
    mid = root + dn * a + side * h
    return mid, end


def _assemble(pelvis, f, l, yaw_torso, lean, arm_l, arm_r, legs, head_yaw, name, fps,
              source, head_pitch=None):
    """Shared upper body: spine, head, shoulders from pelvis + frames; arms/legs supplied as
    dicts of canonical point arrays."""
    N = pelvis.shape[0]
    B = BODY
    ft, lt = _frame(yaw_torso)
    up_t = _unit(UP + ft * np.tan(lean)[:, None])          # forward lean of the trunk
    P = np.zeros((N, len(CANON), 3))
    P[:, CI["pelvis"]] = pelvis
    P[:, CI["spine_mid"]] = pelvis + up_t * B["spine_mid"]
    P[:, CI["spine_chest"]] = pelvis + up_t * B["spine_chest"]
    neck = pelvis + up_t * B["neck"]
    P[:, CI["neck"]] = neck
    P[:, CI["neck_top"]] = neck + up_t * B["neck_top"]
    head = neck + up_t * B["head"]
    P[:, CI["head"]] = head
    hf, hl = _frame(yaw_torso + head_yaw)
    if head_pitch is not None:
        hf = _unit(hf + UP * np.tan(head_pitch)[:, None])
    hu = _unit(np.cross(hf, hl))
    P[:, CI["nose"]] = head + hf * 0.10 - hu * 0.02
    for s, k in ((1, "l"), (-1, "r")):
        P[:, CI[f"eye_{k}"]] = head + hf * 0.08 + hu * 0.03 + s * hl * 0.032
        P[:, CI[f"ear_{k}"]] = head + s * hl * 0.075
        P[:, CI[f"clavicle_{k}"]] = neck + s * lt * 0.05 - up_t * 0.01
    for d in (arm_l, arm_r, legs):
        for k, v in d.items():
            P[:, CI[k]] = v
    return Motion(name, float(fps), P, hf, hu, source)


def _arm(shoulder, wrist_target, f, l, s, bend_pole, fist=False):
    B = BODY
    elbow, wrist = two_bone_ik(shoulder, wrist_target, B["upper_arm"], B["forearm"], bend_pole)
    fore = _unit(wrist - elbow)
    k = "l" if s > 0 else "r"
    return {f"shoulder_{k}": shoulder, f"elbow_{k}": elbow, f"wrist_{k}": wrist,
            f"hand_{k}": wrist + fore * B["hand"],
            # a clenched fist ends just beyond the palm centre; an open hand's fingers reach on
            f"handtip_{k}": wrist + fore * (B["hand"] + 0.03 if fist else B["handtip"]),
            f"thumb_{k}": wrist + fore * 0.04 + _unit(f - s * 0.3 * l) * 0.04}


def walk360(n: int, fps: float = 120.0, radius: float = 0.35, laps: float = 1.0,
            seed: int = 0) -> Motion:
    """A walk on a circle of ``radius`` metres around the origin: the heading (and so the
    body) turns through ``laps`` x 360 degrees over ``n`` samples at ``fps``."""
    if n < 2:
        raise TakeError(f"walk360 needs at least 2 samples, got {n}")
    B = BODY
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    T = t[-1]
    leg = B["thigh"] + B["shank"]
    speed = 2 * np.pi * radius * laps / max(T, 1e-6)
    f_stride = float(np.clip(0.9 * np.sqrt(max(speed, 0.05) / 1.2), 0.45, 1.0))
    stride = speed / f_stride
    A = np.arcsin(min(0.6, stride / (4 * leg)) + 0.12)   # thigh swing amplitude
    theta = 2 * np.pi * laps * t / max(T, 1e-6)           # angle on the circle
    heading = theta + np.pi / 2                           # walk counter-clockwise, tangent
    root_xz = radius * np.stack([np.sin(theta), np.cos(theta)], -1)
    phase = 2 * np.pi * f_stride * t + rng.uniform(0, 2 * np.pi)
    f, l = _frame(heading)
    pelvis_yaw = 0.08 * np.sin(phase)
    legs = {}
    rel_ankles = []
    for s, k, ph in ((1, "l", phase), (-1, "r", phase + np.pi)):
        alpha = A * np.sin(ph)
        beta = np.radians(5) + np.radians(55) * np.maximum(0, np.cos(ph - 0.3)) ** 2
        ft, lt = _frame(heading + pelvis_yaw)
        hip = s * lt * B["hip_half"]
        d_th = np.sin(alpha)[:, None] * f - np.cos(alpha)[:, None] * UP
        knee = hip + d_th * B["thigh"]
        d_sh = np.sin(alpha - beta)[:, None] * f - np.cos(alpha - beta)[:, None] * UP
        ankle = knee + d_sh * B["shank"]
        toe_lift = 0.04 * np.maximum(0, np.cos(ph - 0.3))
        foot = ankle + f * 0.14 - UP * (B["ankle_h"] - 0.02) + UP * toe_lift[:, None]
        legs.update({f"hip_{k}": hip, f"knee_{k}": knee, f"ankle_{k}": ankle,
                     f"foot_{k}": foot})
        rel_ankles.append(ankle[:, 1])
    # Pelvis height so the stance ankle sits at ankle height: gives the natural bob.
    ph_y = B["ankle_h"] - np.minimum(*rel_ankles)
    pelvis = np.stack([root_xz[:, 0], ph_y, root_xz[:, 1]], -1)
    for k in list(legs):
        legs[k] = legs[k] + pelvis
    lean = np.full(n, np.radians(3.0))
    arms = []
    ft, lt = _frame(heading - 0.6 * pelvis_yaw)
    for s, ph in ((1, phase + np.pi), (-1, phase)):
        up_t = _unit(UP + ft * np.tan(lean)[:, None])
        sh = pelvis + up_t * (B["neck"] - 0.02) + s * lt * B["shoulder_half"]
        swing = 0.45 * A * np.sin(ph)
        reach = B["upper_arm"] + B["forearm"] * 0.92
        d = (np.sin(swing)[:, None] * f - np.cos(swing)[:, None] * UP + s * 0.12 * lt)
        wrist_t = sh + _unit(d) * reach + f * (0.05 + 0.08 * np.maximum(0, np.sin(ph)))[:, None]
        arms.append(_arm(sh, wrist_t, f, l, s, -f + 0.2 * s * lt))
    head_yaw = 0.15 * np.sin(2 * np.pi * t / 3.1) + 0.05 * np.sin(2 * np.pi * t / 1.3)
    return _assemble(pelvis, f, l, heading - 0.6 * pelvis_yaw, lean, arms[0], arms[1], legs,
                     head_yaw, "walk360", fps, "builtin:walk360")


def boxing(n: int, fps: float = 120.0, seed: int = 0, sway_deg: float = 35.0) -> Motion:
    """Shadow boxing facing +z: guard, jabs, crosses and hooks (fast hands), a bouncing
    stance with small shuffles, the trunk swaying +-``sway_deg`` so the actor faces
    different sensors."""
    if n < 2:
        raise TakeError(f"boxing needs at least 2 samples, got {n}")
    B = BODY
    rng = np.random.default_rng(seed + 1)
    t = np.arange(n) / fps
    T = max(t[-1], 1e-6)
    yaw = np.radians(sway_deg) * np.sin(2 * np.pi * t / max(T, 4.0)) \
        + 0.1 * np.sin(2 * np.pi * t / 1.7)
    f, l = _frame(yaw)
    bounce = 0.02 * np.sin(2 * np.pi * 2.2 * t)
    shuffle = 0.06 * np.stack([np.sin(2 * np.pi * t / 2.3), np.zeros(n),
                               np.sin(2 * np.pi * t / 3.7)], -1)
    knee_bend = 0.06
    stance = 0.12
    pelvis = shuffle + np.array([0, 0.0, 0]) + UP * (B["thigh"] + B["shank"] - knee_bend
                                                      + B["ankle_h"] - 0.02 + bounce)[:, None]
    legs = {}
    for s, k, fwd in ((1, "l", 0.12), (-1, "r", -0.12)):   # orthodox: left foot forward
        hip = pelvis + s * l * B["hip_half"]
        ankle = pelvis * np.array([1, 0, 1]) + s * l * stance + f * fwd + UP * B["ankle_h"]
        knee, ankle = two_bone_ik(hip, ankle, B["thigh"], B["shank"], f + 0.3 * s * l)
        legs.update({f"hip_{k}": hip, f"knee_{k}": knee, f"ankle_{k}": ankle,
                     f"foot_{k}": ankle + f * 0.14 - UP * (B["ankle_h"] - 0.02)})
    lean = np.full(n, np.radians(8.0))
    up_t = _unit(UP + f * np.tan(lean)[:, None])
    neck = pelvis + up_t * B["neck"]
    head = neck + up_t * B["head"]
    # Punch schedule: (start, hand, kind); each takes 0.35 s, extension peak at 0.12 s.
    ext = {"l": np.zeros(n), "r": np.zeros(n)}
    hook = {"l": np.zeros(n), "r": np.zeros(n)}
    tt = 0.4
    while tt < T - 0.4:
        hand = "l" if rng.random() < 0.55 else "r"
        kind = "hook" if rng.random() < 0.25 else "straight"
        u = (t - tt) / 0.35
        env = np.where((u > 0) & (u < 1), np.sin(np.pi * np.clip(u, 0, 1)) ** 2, 0.0)
        (hook if kind == "hook" else ext)[hand] = np.maximum(
            (hook if kind == "hook" else ext)[hand], env)
        tt += rng.uniform(0.35, 0.9)
    arms = []
    for s, k in ((1, "l"), (-1, "r")):
        sh = neck - up_t * 0.02 + s * l * B["shoulder_half"]
        # a boxer's guard: wrists at chin height in front of the cheeks, elbows tucked down
        # in front of the ribs, so the forearms stand nearly upright and the gloves frame the
        # face rather than cover it (the face stays visible to the front sensor)
        guard = head - UP * 0.17 + f * 0.24 + s * l * 0.11
        target = sh + f * 0.56 + s * l * (-0.10) - UP * 0.02    # straight punch
        e = ext[k][:, None]
        hk = hook[k][:, None]
        w = guard * (1 - e) + target * e
        hook_t = sh + f * 0.35 - s * l * 0.25                   # hook crosses the midline
        w = w * (1 - hk) + hook_t * hk
        pole = -UP + s * l * 0.3 + hk * (UP * 1.2 + s * l * 0.5)
        arms.append(_arm(sh, w, f, l, s, pole, fist=True))
    head_yaw = 0.05 * np.sin(2 * np.pi * t / 2.9)
    return _assemble(pelvis, f, l, yaw, lean, arms[0], arms[1], legs, head_yaw, "boxing",
                     fps, "builtin:boxing", head_pitch=np.full(n, -0.1))


BUILTINS = {"walk360": walk360, "boxing": boxing}


def builtin(name: str, duration_s: float, fps: float = 120.0, seed: int = 0) -> Motion:
    """A builtin motion of at least ``duration_s`` seconds at ``fps``."""
    fn = BUILTINS.get(name)
    if fn is None:
        raise TakeError(f"unknown builtin motion {name!r} (expected one of: "
                        f"{', '.join(BUILTINS)})")
    if not (duration_s > 0 and duration_s < 3600):
        raise TakeError(f"motion duration must be in (0, 3600) s, got {duration_s}")
    n = int(np.ceil(duration_s * fps)) + 1
    return fn(n, fps=fps, seed=seed)
