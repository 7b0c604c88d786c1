"""A standing Kinect v1 skeleton the cleanup tests share (a helper module, not a test
module): the actor's left is +x, front +z, up +y, in metres."""
import numpy as np

from fusion.joints import get_joint_set

JS = get_joint_set("kinect_v1")

POSE = {
    "HipCenter": (0, 1.0, 0), "Spine": (0, 1.2, 0), "ShoulderCenter": (0, 1.45, 0),
    "Head": (0, 1.65, 0.02), "ShoulderLeft": (0.18, 1.42, 0), "ElbowLeft": (0.22, 1.15, 0.02),
    "WristLeft": (0.24, 0.9, 0.05), "HandLeft": (0.25, 0.82, 0.07),
    "ShoulderRight": (-0.18, 1.42, 0), "ElbowRight": (-0.22, 1.15, 0.02),
    "WristRight": (-0.24, 0.9, 0.05), "HandRight": (-0.25, 0.82, 0.07),
    "HipLeft": (0.09, 0.95, 0), "KneeLeft": (0.1, 0.52, 0.04), "AnkleLeft": (0.1, 0.1, -0.02),
    "FootLeft": (0.1, 0.03, 0.12),
    "HipRight": (-0.09, 0.95, 0), "KneeRight": (-0.1, 0.52, 0.04),
    "AnkleRight": (-0.1, 0.1, -0.02), "FootRight": (-0.1, 0.03, 0.12),
}
BASE = np.array([POSE[n] for n in JS.names], float)
