"""Rig bone names -> the simulator's canonical points (and so every Kinect joint set).

Known rigs are recognised by their bone names (case-insensitive; a ``prefix:`` such as
Mixamo's ``mixamorig:`` and iClone's ``CC_Base_`` are ignored):

- ``cmu``: CMU / Xia / Mixamo style: Hips, LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase,
  Spine..., Neck, Head, LeftShoulder (clavicle), LeftArm, LeftForeArm, LeftHand;
- ``boxing``: the assimp boxing rig: Hips, Ab, Chest, Neck, Head, LeftCollar, LeftShoulder,
  LeftElbow, LeftWrist, LeftHip, LeftKnee, LeftAnkle, LeftToes;
- ``iclone``: the iClone/Character Creator CMU rig: CC_Base_Hip, L_Thigh, L_Calf, L_Foot,
  L_ToeBase, NeckTwist01, Head, L_Clavicle, L_Upperarm, L_Forearm, L_Hand.

Anything else needs an explicit JSON mapping file ``{"pelvis": "BoneName", ...}`` naming a
bone for each of: pelvis, neck, head, shoulder_l/_r, elbow_l/_r, wrist_l/_r, hip_l/_r,
knee_l/_r, ankle_l/_r, foot_l/_r (toe base); optional: head_top (a bone or End Site above
the head), finger_l/_r (a bone towards the fingers), thumb_l/_r. End Sites are named
``<parent>_End``. Derived points: the spine points are placed along the bone chain between
pelvis and neck; the Head joint at the head's centre; the Hand joint 8 cm beyond the wrist
towards the fingers (where the SDK puts it); eyes, ears and nose from the head's axes.
"""
from __future__ import annotations

import json
import os

import numpy as np

from ..bvh import Bvh, read_bvh
from ..errors import TakeError
from .motion import CANON, CI, Motion, UP, _unit

REQUIRED = ("pelvis", "neck", "head", "shoulder_l", "shoulder_r", "elbow_l", "elbow_r",
            "wrist_l", "wrist_r", "hip_l", "hip_r", "knee_l", "knee_r", "ankle_l", "ankle_r",
            "foot_l", "foot_r")
OPTIONAL = ("head_top", "finger_l", "finger_r", "thumb_l", "thumb_r")


def _sides(d):
    out = {}
    for k, v in d.items():
        if "{S}" in v or "{s}" in v:
            out[k + "_l"] = v.format(S="Left", s="L")
            out[k + "_r"] = v.format(S="Right", s="R")
        else:
            out[k] = v
    return out


RIGS = {
    "cmu": _sides(dict(pelvis="Hips", neck="Neck", head="Head", head_top="Head_End",
                       shoulder="{S}Arm", elbow="{S}ForeArm", wrist="{S}Hand",
                       finger="{S}HandIndex1|{S}FingerBase|{S}HandMiddle1",
                       thumb="{S}HandThumb1|{s}Thumb", hip="{S}UpLeg", knee="{S}Leg",
                       ankle="{S}Foot", foot="{S}ToeBase")),
    "boxing": _sides(dict(pelvis="Hips", neck="Neck", head="Head", head_top="Head_End",
                          shoulder="{S}Shoulder", elbow="{S}Elbow", wrist="{S}Wrist",
                          finger="{S}Wrist_End", hip="{S}Hip", knee="{S}Knee",
                          ankle="{S}Ankle", foot="{S}Toes")),
    "iclone": _sides(dict(pelvis="Hip", neck="NeckTwist01", head="Head",
                          shoulder="{s}_Upperarm", elbow="{s}_Forearm", wrist="{s}_Hand",
                          finger="{s}_Mid1", thumb="{s}_Thumb1", hip="{s}_Thigh",
                          knee="{s}_Calf", ankle="{s}_Foot", foot="{s}_ToeBase")),
}
# A bone that identifies each rig style.
SIGNATURE = {"cmu": ("LeftForeArm", "LeftUpLeg"), "boxing": ("LeftCollar", "LeftElbow"),
             "iclone": ("L_Upperarm", "L_Calf")}


def norm(name: str) -> str:
    n = name.rsplit(":", 1)[-1]
    if n.lower().startswith("cc_base_"):
        n = n[8:]
    return n.replace(" ", "").lower()


def detect_rig(names) -> "str | None":
    have = {norm(n) for n in names}
    for rig, sig in SIGNATURE.items():
        if all(norm(s) in have for s in sig):
            return rig
    return None


def load_mapping(path) -> dict:
    path = os.fspath(path)
    try:
        if os.path.getsize(path) > 1_000_000:
            raise TakeError("mapping file is larger than 1 MB", path)
        with open(path, encoding="utf-8") as f:
            m = json.load(f)
    except OSError as e:
        raise TakeError(f"cannot read mapping file: {e.strerror}", path) from None
    except ValueError as e:
        raise TakeError(f"not valid JSON ({e})", path) from None
    if not isinstance(m, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                          for k, v in m.items()):
        raise TakeError("expected a JSON object of canonical point -> bone name", path)
    bad = sorted(set(m) - set(REQUIRED) - set(OPTIONAL))
    if bad:
        raise TakeError(f"unknown keys {bad} (expected: {', '.join(REQUIRED + OPTIONAL)})",
                        path)
    return m


def resolve(bvh: Bvh, mapping=None) -> tuple:
    """(rig name, {canonical key: point index in bvh}) for a rig style or a mapping."""
    lookup = {norm(n): i for i, n in enumerate(bvh.names)}
    if mapping is None:
        rig = detect_rig(bvh.names)
        if rig is None:
            raise TakeError("unknown rig: bone names match none of the CMU/Xia/Mixamo, "
                            "boxing or iClone rigs; give a JSON mapping file (--mapping, see "
                            "docs/simulator.md)", bvh.path)
        spec = RIGS[rig]
    else:
        if isinstance(mapping, (str, os.PathLike)):
            mapping = load_mapping(mapping)
        rig, spec = "mapping", dict(mapping)
    out = {}
    for key, alts in spec.items():
        for cand in alts.split("|"):
            i = lookup.get(norm(cand))
            if i is not None:
                out[key] = i
                break
    missing = [k for k in REQUIRED if k not in out]
    if missing:
        raise TakeError(f"rig {rig}: no bone for {', '.join(missing)} (looked for "
                        f"{', '.join(spec.get(k, '?') for k in missing)})", bvh.path)
    return rig, out


def _chain(bvh: Bvh, lo: int, hi: int) -> list:
    """Point indices from ``lo`` up to its descendant ``hi`` (inclusive), or [lo, hi]."""
    path = [hi]
    while path[-1] != lo and bvh.parents[path[-1]] >= 0:
        path.append(bvh.parents[path[-1]])
    return path[::-1] if path[-1] == lo else [lo, hi]


def _along(P, chain, frac):
    """Point at ``frac`` of the arc length of the polyline P[:, chain]."""
    pts = P[:, chain]
    seg = np.linalg.norm(np.diff(pts, axis=1), axis=-1)        # (N, S)
    cum = np.concatenate([np.zeros((pts.shape[0], 1)), np.cumsum(seg, 1)], 1)
    target = cum[:, -1:] * frac
    out = np.empty((pts.shape[0], 3))
    for n in range(pts.shape[0]):
        k = int(np.clip(np.searchsorted(cum[n], target[n, 0]) - 1, 0, len(chain) - 2))
        s = seg[n, k]
        w = 0.0 if s < 1e-9 else (target[n, 0] - cum[n, k]) / s
        out[n] = pts[n, k] * (1 - w) + pts[n, k + 1] * w
    return out


def motion_from_bvh(path, mapping=None, name: "str | None" = None) -> Motion:
    """Read a BVH file and map its rig to the canonical points; world y up, metres."""
    bvh = read_bvh(path)
    rig, ix = resolve(bvh, mapping)
    P = bvh.positions()                         # (N, K, 3) metres, file axes
    N = P.shape[0]
    get = lambda k: P[:, ix[k]]
    # Up axis of the file: from the feet to the head, averaged over the clip.
    up = (get("head") - 0.5 * (get("ankle_l") + get("ankle_r"))).mean(0)
    up = up / max(np.linalg.norm(up), 1e-9)
    R = _rot_between(up, UP)
    P = P @ R.T
    C = np.zeros((N, len(CANON), 3))
    for k in ("pelvis", "neck", "shoulder_l", "shoulder_r", "elbow_l", "elbow_r", "wrist_l",
              "wrist_r", "hip_l", "hip_r", "knee_l", "knee_r", "ankle_l", "ankle_r",
              "foot_l", "foot_r"):
        C[:, CI[k]] = P[:, ix[k]]
    pel, neck = C[:, CI["pelvis"]], C[:, CI["neck"]]
    chain = _chain(bvh, ix["pelvis"], ix["neck"])
    if len(chain) > 2:
        C[:, CI["spine_mid"]] = _along(P, chain, 0.43)
        C[:, CI["spine_chest"]] = _along(P, chain, 0.70)
    else:
        C[:, CI["spine_mid"]] = pel + 0.43 * (neck - pel)
        C[:, CI["spine_chest"]] = pel + 0.70 * (neck - pel)
    head0 = P[:, ix["head"]]
    neck_dir = _unit(head0 - neck)
    top = P[:, ix["head_top"]] if "head_top" in ix else None
    if top is not None and np.median(np.linalg.norm(top - head0, axis=-1)) > 0.05:
        # the head bone runs from the skull base to the crown: its centre is about midway
        centre = head0 + 0.5 * (top - head0)
    else:
        centre = head0 + 0.09 * neck_dir
    C[:, CI["neck_top"]] = head0
    C[:, CI["head"]] = centre
    for s in "lr":
        w, e = C[:, CI[f"wrist_{s}"]], C[:, CI[f"elbow_{s}"]]
        fk = f"finger_{s}"
        d = None
        if fk in ix:
            d = P[:, ix[fk]] - w
            if np.median(np.linalg.norm(d, axis=-1)) < 0.02:
                d = None
        d = _unit(w - e) if d is None else _unit(d)
        C[:, CI[f"hand_{s}"]] = w + 0.08 * d
        C[:, CI[f"handtip_{s}"]] = w + 0.18 * d
        tk = f"thumb_{s}"
        C[:, CI[f"thumb_{s}"]] = (P[:, ix[tk]] + 0.03 * d) if tk in ix else w + 0.05 * d
        C[:, CI[f"clavicle_{s}"]] = neck + 0.25 * (C[:, CI[f"shoulder_{s}"]] - neck)
    # head axes: up along the neck, forward = the torso's forward made orthogonal to it
    across = (C[:, CI["shoulder_l"]] - C[:, CI["shoulder_r"]]
              + C[:, CI["hip_l"]] - C[:, CI["hip_r"]])
    hu = _unit(centre - neck)
    fwd = np.cross(across, hu)
    hf = _unit(fwd - (fwd * hu).sum(-1, keepdims=True) * hu)
    hl = _unit(np.cross(hu, hf))
    C[:, CI["nose"]] = centre + hf * 0.10 - hu * 0.02
    for sgn, s in ((1, "l"), (-1, "r")):
        C[:, CI[f"eye_{s}"]] = centre + hf * 0.08 + hu * 0.03 + sgn * hl * 0.032
        C[:, CI[f"ear_{s}"]] = centre + sgn * hl * 0.075
    m = Motion(name or os.path.splitext(os.path.basename(os.fspath(path)))[0], bvh.fps, C,
               hf, hu, os.path.abspath(os.fspath(path)), list(bvh.warnings))
    m.notes.append(f"{os.path.basename(os.fspath(path))}: rig {rig}, unit {bvh.unit}, "
                   f"{bvh.n_frames} frames at {bvh.fps:.4g} fps")
    return m


def _rot_between(a, b) -> np.ndarray:
    """Smallest rotation taking unit vector a to unit vector b."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -0.999999:
        # opposite: rotate 180 degrees about any axis orthogonal to a
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 0, 1.0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    V = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + V + V @ V / (1 + c)
