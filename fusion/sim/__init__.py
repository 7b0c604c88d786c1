"""The multi-Kinect simulator: a motion in, a take-v1 folder with ground truth out.

    from fusion.sim import simulate
    info = simulate("out/walk", motion="walk360", sensors=4, frames=200, seed=1)

writes ``out/walk/take.json`` (read it with ``fusion.readers.load_take``), each camera's
``skeleton.csv`` with the Kinect's failure modes (see :mod:`fusion.sim.sensor_model`),
optional depth PNGs and colour JPEGs, and beside the take, where the fusion never reads it:

- ``ground_truth/joints.csv``: ``frame,timestamp_us,joint,x,y,z`` world positions (y up,
  metres, floor y = 0) of every joint of the take's joint set at the mocap rate, timestamps
  on the cameras' shared clock;
- ``ground_truth/rig.json``: per camera the true camera-to-world 4x4, intrinsics,
  depth_to_color and start offset; the motion source, the seed and every parameter;
- ``ground_truth/<camera>_frames.csv``: per camera frame what the simulator did to it
  (facing angle, mirrored labels, body present, hidden and glitched joint counts).

Everything is deterministic for a given seed. The take is written into a temporary folder
beside ``out_dir`` and renamed at the end, so a failed run leaves nothing behind.
"""
from __future__ import annotations

from .motion import Motion
from .run import T0_US, MOCAP_FPS_BUILTIN, MAX_FRAMES, SimConfig, SimInfo, simulate
from .sensor_model import SensorModel, get_model

__all__ = ["simulate", "SimInfo", "SimConfig", "SensorModel", "get_model", "Motion", "T0_US",
           "MOCAP_FPS_BUILTIN", "MAX_FRAMES"]
