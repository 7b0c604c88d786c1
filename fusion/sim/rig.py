"""Sensor presets and rig placement (true extrinsics) for the simulator.

Camera space is the Kinect SDK's (take-format v1): x to the sensor's left, y up, z forward;
``u = cx + fx x/z``, ``v = cy - fy y/z``. ``cam_to_world`` maps camera-space points to the
world frame of the ground truth (y up, floor y = 0).
"""
from __future__ import annotations

from dataclasses import dataclass, asdict

import numpy as np

from ..errors import TakeError
from ..take import Intrinsics


@dataclass(frozen=True)
class SensorPreset:
    """One sensor model. Depth noise: sigma_z = noise_a + noise_b * z^2 (metres);
    ``disparity_k`` > 0 quantises depth like a structured-light sensor (z = k / round(k / z),
    Kinect v1: k = f * baseline * 8 subpixel steps); ``shadow_px`` the IR projector shadow
    beside foreground edges."""
    name: str
    depth: tuple        # width, height, fx, fy, cx, cy
    color: tuple
    depth_to_color_x: float
    fps: float
    min_range_m: float
    max_range_m: float
    noise_a: float
    noise_b: float
    disparity_k: float
    shadow_px: int
    joint_set: str

    def depth_K(self, scale: float = 1.0) -> Intrinsics:
        return _K(self.depth, scale)

    def color_K(self, scale: float = 1.0) -> Intrinsics:
        return _K(self.color, scale)


def _K(spec, scale):
    w, h, fx, fy, cx, cy = spec
    if scale == 1.0:
        return Intrinsics(int(w), int(h), float(fx), float(fy), float(cx), float(cy))
    W, H = max(8, int(round(w * scale))), max(8, int(round(h * scale)))
    sx, sy = W / w, H / h
    # keep the pixel-centre convention: centre of pixel 0 at 0
    return Intrinsics(W, H, fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5)


PRESETS = {
    # Kinect v1 (Khoshelham & Elberink 2012: random error ~1.4 mm * z^2, 0.8-4 m default range)
    "kinect_v1": SensorPreset("kinect_v1", (640, 480, 585.0, 585.0, 319.5, 239.5),
                              (640, 480, 525.0, 525.0, 319.5, 239.5), -0.025, 30.0,
                              0.8, 4.0, 0.0005, 0.0014, 585.0 * 0.075 * 8, 3, "kinect_v1"),
    # Kinect v2 (time of flight: ~1-2 mm, mildly growing with distance)
    "kinect_v2": SensorPreset("kinect_v2", (512, 424, 365.0, 365.0, 256.0, 208.0),
                              (1920, 1080, 1060.0, 1060.0, 959.5, 539.5), -0.052, 30.0,
                              0.5, 4.5, 0.001, 0.0006, 0.0, 0, "kinect_v2"),
    # Azure Kinect NFOV unbinned depth, 720p colour
    "azure_kinect": SensorPreset("azure_kinect", (640, 576, 504.0, 504.0, 319.5, 287.5),
                                 (1280, 720, 605.0, 605.0, 639.5, 359.5), -0.032, 30.0,
                                 0.5, 3.86, 0.001, 0.0005, 0.0, 0, "azure_kinect"),
}


def get_preset(name: str) -> SensorPreset:
    try:
        return PRESETS[name]
    except KeyError:
        raise TakeError(f"unknown sensor preset {name!r} (expected one of: "
                        f"{', '.join(PRESETS)})") from None


def look_at(position, target, roll_rad: float = 0.0) -> np.ndarray:
    """4x4 camera-to-world of a Kinect-space camera at ``position`` looking at ``target``."""
    p = np.asarray(position, np.float64)
    z = np.asarray(target, np.float64) - p
    z /= np.linalg.norm(z)
    up = np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)           # the sensor's left
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    if roll_rad:
        c, s = np.cos(roll_rad), np.sin(roll_rad)
        x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, p
    return T


@dataclass
class SimCamera:
    name: str
    cam_to_world: np.ndarray       # depth camera to world, 4x4
    depth_K: Intrinsics
    color_K: Intrinsics
    depth_to_color: np.ndarray     # 4x4
    start_offset_us: int = 0

    @property
    def world_to_cam(self) -> np.ndarray:
        return np.linalg.inv(self.cam_to_world)

    @property
    def world_to_color(self) -> np.ndarray:
        return self.depth_to_color @ self.world_to_cam

    @property
    def position(self) -> np.ndarray:
        return self.cam_to_world[:3, 3]

    def as_dict(self) -> dict:
        return dict(name=self.name, cam_to_world=self.cam_to_world.tolist(),
                    depth_intrinsics=self.depth_K.as_dict(),
                    color_intrinsics=self.color_K.as_dict(),
                    depth_to_color=self.depth_to_color.tolist(),
                    start_offset_us=int(self.start_offset_us))


def make_rig(n: int, preset: SensorPreset, rng: np.random.Generator, radius: float = 2.5,
             height: float = 1.0, target_height: float = 0.9, first_yaw_deg: float = 0.0,
             jitter_m: float = 0.05, jitter_deg: float = 2.0, image_scale: float = 1.0,
             color_scale: "float | None" = None) -> list:
    """``n`` sensors evenly around a circle of ``radius`` at ``height``, looking at the point
    ``target_height`` above the origin; sensor k at yaw first_yaw + k * 360/n (yaw 0: on +z,
    looking towards -z). Placement, height, aim and roll get seeded jitter."""
    if not 1 <= n <= 8:
        raise TakeError(f"the simulator places 1 to 8 sensors, got {n}")
    if not (0.5 <= radius <= 10):
        raise TakeError(f"rig radius must be 0.5-10 m, got {radius}")
    cams = []
    D = np.eye(4)
    D[0, 3] = preset.depth_to_color_x
    for k in range(n):
        yaw = np.radians(first_yaw_deg + 360.0 * k / n) + rng.normal(0, np.radians(jitter_deg))
        r = radius + rng.normal(0, jitter_m)
        pos = np.array([r * np.sin(yaw), height + rng.normal(0, jitter_m), r * np.cos(yaw)])
        tgt = np.array([0, target_height, 0]) + rng.normal(0, jitter_m, 3)
        T = look_at(pos, tgt, rng.normal(0, np.radians(jitter_deg / 2)))
        cams.append(SimCamera(f"cam{k + 1}", T, preset.depth_K(image_scale),
                              preset.color_K(image_scale if color_scale is None else color_scale),
                              D.copy()))
    return cams


def preset_dict(p: SensorPreset) -> dict:
    return asdict(p)
