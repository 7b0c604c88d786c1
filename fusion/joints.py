"""Joint sets of the Kinect SDKs: names in SDK order, hierarchy, mirror pairs and groups.

Everything downstream indexes joints by their position in ``JointSet.names``; arrays of
positions are shaped ``(..., len(names), 3)`` in that order.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .errors import TakeError

GROUPS = ("torso", "head", "left_arm", "right_arm", "left_leg", "right_leg")


@dataclass(frozen=True)
class JointSet:
    name: str
    names: tuple            # joint names in the SDK's order
    parents: tuple          # parent index per joint, -1 for the root (index 0)
    groups: dict            # group name -> tuple of joint indices
    # Sensor defaults for the depth image: (width, height, fx, fy, cx, cy)
    default_depth: tuple
    # Joints that define the body's central axis (root first), for orienting normals
    axis: tuple = field(default=())
    index: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "index", {n: i for i, n in enumerate(self.names)})

    def __len__(self):
        return len(self.names)

    def joint(self, name: str) -> int:
        try:
            return self.index[name]
        except KeyError:
            raise TakeError(f"unknown joint {name!r} for joint set {self.name} "
                            f"(expected one of: {', '.join(self.names)})") from None

    @property
    def mirror(self) -> tuple:
        """Index of each joint's left/right counterpart (itself for central joints)."""
        out = []
        for n in self.names:
            for a, b in (("Left", "Right"), ("Right", "Left"), ("_LEFT", "_RIGHT"),
                         ("_RIGHT", "_LEFT")):
                if a in n:
                    out.append(self.index[n.replace(a, b)])
                    break
            else:
                out.append(self.index[n])
        return tuple(out)

    @property
    def children(self) -> tuple:
        kids = [[] for _ in self.names]
        for i, p in enumerate(self.parents):
            if p >= 0:
                kids[p].append(i)
        return tuple(tuple(k) for k in kids)

    def resolve(self, spec) -> tuple:
        """Joint indices for ``spec``: None/'all', a group name, a joint name, or a list."""
        if spec is None or spec == "all":
            return tuple(range(len(self.names)))
        if isinstance(spec, str):
            if spec in self.groups:
                return tuple(self.groups[spec])
            return (self.joint(spec),)
        out = []
        for s in spec:
            out.extend(self.resolve(s))
        return tuple(sorted(set(out)))

    def named(self, role: str) -> int:
        """Index of a joint by its role, shared across joint sets (see ``_ROLES``)."""
        return self.index[_ROLES[self.name][role]]


def _make(name, spec, groups, default_depth, axis):
    names = tuple(n for n, _ in spec)
    idx = {n: i for i, n in enumerate(names)}
    parents = tuple(-1 if p is None else idx[p] for _, p in spec)
    g = {k: tuple(idx[n] for n in v) for k, v in groups.items()}
    assert set(g) == set(GROUPS), name
    return JointSet(name, names, parents, g, default_depth, tuple(idx[a] for a in axis))


KINECT_V1 = _make("kinect_v1", [
    ("HipCenter", None), ("Spine", "HipCenter"), ("ShoulderCenter", "Spine"),
    ("Head", "ShoulderCenter"),
    ("ShoulderLeft", "ShoulderCenter"), ("ElbowLeft", "ShoulderLeft"),
    ("WristLeft", "ElbowLeft"), ("HandLeft", "WristLeft"),
    ("ShoulderRight", "ShoulderCenter"), ("ElbowRight", "ShoulderRight"),
    ("WristRight", "ElbowRight"), ("HandRight", "WristRight"),
    ("HipLeft", "HipCenter"), ("KneeLeft", "HipLeft"), ("AnkleLeft", "KneeLeft"),
    ("FootLeft", "AnkleLeft"),
    ("HipRight", "HipCenter"), ("KneeRight", "HipRight"), ("AnkleRight", "KneeRight"),
    ("FootRight", "AnkleRight"),
], {
    "torso": ["HipCenter", "Spine", "ShoulderCenter", "HipLeft", "HipRight"],
    "head": ["Head"],
    "left_arm": ["ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft"],
    "right_arm": ["ShoulderRight", "ElbowRight", "WristRight", "HandRight"],
    "left_leg": ["KneeLeft", "AnkleLeft", "FootLeft"],
    "right_leg": ["KneeRight", "AnkleRight", "FootRight"],
}, (640, 480, 585.0, 585.0, 319.5, 239.5), ("HipCenter", "Spine", "ShoulderCenter"))

KINECT_V2 = _make("kinect_v2", [
    ("SpineBase", None), ("SpineMid", "SpineBase"), ("Neck", "SpineShoulder"),
    ("Head", "Neck"),
    ("ShoulderLeft", "SpineShoulder"), ("ElbowLeft", "ShoulderLeft"),
    ("WristLeft", "ElbowLeft"), ("HandLeft", "WristLeft"),
    ("ShoulderRight", "SpineShoulder"), ("ElbowRight", "ShoulderRight"),
    ("WristRight", "ElbowRight"), ("HandRight", "WristRight"),
    ("HipLeft", "SpineBase"), ("KneeLeft", "HipLeft"), ("AnkleLeft", "KneeLeft"),
    ("FootLeft", "AnkleLeft"),
    ("HipRight", "SpineBase"), ("KneeRight", "HipRight"), ("AnkleRight", "KneeRight"),
    ("FootRight", "AnkleRight"),
    ("SpineShoulder", "SpineMid"), ("HandTipLeft", "HandLeft"), ("ThumbLeft", "WristLeft"),
    ("HandTipRight", "HandRight"), ("ThumbRight", "WristRight"),
], {
    "torso": ["SpineBase", "SpineMid", "SpineShoulder", "HipLeft", "HipRight"],
    "head": ["Neck", "Head"],
    "left_arm": ["ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft", "HandTipLeft",
                 "ThumbLeft"],
    "right_arm": ["ShoulderRight", "ElbowRight", "WristRight", "HandRight", "HandTipRight",
                  "ThumbRight"],
    "left_leg": ["KneeLeft", "AnkleLeft", "FootLeft"],
    "right_leg": ["KneeRight", "AnkleRight", "FootRight"],
}, (512, 424, 365.0, 365.0, 256.0, 208.0), ("SpineBase", "SpineMid", "SpineShoulder"))

AZURE_KINECT = _make("azure_kinect", [
    ("PELVIS", None), ("SPINE_NAVEL", "PELVIS"), ("SPINE_CHEST", "SPINE_NAVEL"),
    ("NECK", "SPINE_CHEST"),
    ("CLAVICLE_LEFT", "SPINE_CHEST"), ("SHOULDER_LEFT", "CLAVICLE_LEFT"),
    ("ELBOW_LEFT", "SHOULDER_LEFT"), ("WRIST_LEFT", "ELBOW_LEFT"), ("HAND_LEFT", "WRIST_LEFT"),
    ("HANDTIP_LEFT", "HAND_LEFT"), ("THUMB_LEFT", "WRIST_LEFT"),
    ("CLAVICLE_RIGHT", "SPINE_CHEST"), ("SHOULDER_RIGHT", "CLAVICLE_RIGHT"),
    ("ELBOW_RIGHT", "SHOULDER_RIGHT"), ("WRIST_RIGHT", "ELBOW_RIGHT"),
    ("HAND_RIGHT", "WRIST_RIGHT"), ("HANDTIP_RIGHT", "HAND_RIGHT"),
    ("THUMB_RIGHT", "WRIST_RIGHT"),
    ("HIP_LEFT", "PELVIS"), ("KNEE_LEFT", "HIP_LEFT"), ("ANKLE_LEFT", "KNEE_LEFT"),
    ("FOOT_LEFT", "ANKLE_LEFT"),
    ("HIP_RIGHT", "PELVIS"), ("KNEE_RIGHT", "HIP_RIGHT"), ("ANKLE_RIGHT", "KNEE_RIGHT"),
    ("FOOT_RIGHT", "ANKLE_RIGHT"),
    ("HEAD", "NECK"), ("NOSE", "HEAD"), ("EYE_LEFT", "HEAD"), ("EAR_LEFT", "HEAD"),
    ("EYE_RIGHT", "HEAD"), ("EAR_RIGHT", "HEAD"),
], {
    "torso": ["PELVIS", "SPINE_NAVEL", "SPINE_CHEST", "HIP_LEFT", "HIP_RIGHT"],
    "head": ["NECK", "HEAD", "NOSE", "EYE_LEFT", "EAR_LEFT", "EYE_RIGHT", "EAR_RIGHT"],
    "left_arm": ["CLAVICLE_LEFT", "SHOULDER_LEFT", "ELBOW_LEFT", "WRIST_LEFT", "HAND_LEFT",
                 "HANDTIP_LEFT", "THUMB_LEFT"],
    "right_arm": ["CLAVICLE_RIGHT", "SHOULDER_RIGHT", "ELBOW_RIGHT", "WRIST_RIGHT",
                  "HAND_RIGHT", "HANDTIP_RIGHT", "THUMB_RIGHT"],
    "left_leg": ["KNEE_LEFT", "ANKLE_LEFT", "FOOT_LEFT"],
    "right_leg": ["KNEE_RIGHT", "ANKLE_RIGHT", "FOOT_RIGHT"],
}, (640, 576, 504.0, 504.0, 319.5, 287.5), ("PELVIS", "SPINE_NAVEL", "SPINE_CHEST"))

JOINT_SETS = {js.name: js for js in (KINECT_V1, KINECT_V2, AZURE_KINECT)}

# Roles shared by all joint sets, so code can ask for "the head" without knowing the set.
_ROLES = {
    "kinect_v1": dict(root="HipCenter", spine="Spine", neck="ShoulderCenter", head="Head",
                      shoulder_l="ShoulderLeft", shoulder_r="ShoulderRight",
                      hip_l="HipLeft", hip_r="HipRight", hand_l="HandLeft",
                      hand_r="HandRight", foot_l="FootLeft", foot_r="FootRight",
                      ankle_l="AnkleLeft", ankle_r="AnkleRight"),
    "kinect_v2": dict(root="SpineBase", spine="SpineMid", neck="SpineShoulder", head="Head",
                      shoulder_l="ShoulderLeft", shoulder_r="ShoulderRight",
                      hip_l="HipLeft", hip_r="HipRight", hand_l="HandLeft",
                      hand_r="HandRight", foot_l="FootLeft", foot_r="FootRight",
                      ankle_l="AnkleLeft", ankle_r="AnkleRight"),
    "azure_kinect": dict(root="PELVIS", spine="SPINE_NAVEL", neck="SPINE_CHEST", head="HEAD",
                         shoulder_l="SHOULDER_LEFT", shoulder_r="SHOULDER_RIGHT",
                         hip_l="HIP_LEFT", hip_r="HIP_RIGHT", hand_l="HAND_LEFT",
                         hand_r="HAND_RIGHT", foot_l="FOOT_LEFT", foot_r="FOOT_RIGHT",
                         ankle_l="ANKLE_LEFT", ankle_r="ANKLE_RIGHT"),
}


def get_joint_set(name: str) -> JointSet:
    try:
        return JOINT_SETS[name]
    except (KeyError, TypeError):
        raise TakeError(f"unknown joint set {name!r} (expected one of: "
                        f"{', '.join(JOINT_SETS)})") from None
