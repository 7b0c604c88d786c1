"""The Kinect's skeleton failure modes (and the depth-image artefacts), as named parameters.

:class:`SensorModel` is the documented list of everything that goes wrong; ``DIFFICULTY``
gives the ``easy`` / ``normal`` / ``hard`` presets of ``--difficulty``. docs/simulator.md
explains every field. :func:`simulate_skeleton` turns the true motion of one body, seen by one
sensor at that sensor's frame times, into what the SDK would report.
"""
from __future__ import annotations

from dataclasses import dataclass, asdict, replace, fields

import numpy as np

from ..errors import TakeError
from ..take import NOT_TRACKED, INFERRED, TRACKED
from . import body as bodymod


@dataclass(frozen=True)
class SensorModel:
    # -- skeleton, front-facing -------------------------------------------------------
    noise_m: float = 0.008              # per-joint Gaussian jitter (1 sigma, per axis)
    noise_corr_frames: float = 2.0      # its temporal correlation (AR(1) time constant)
    bias_towards_sensor_m: float = 0.02  # joints pulled along the viewing ray to the sensor
    # -- hidden joints -> INFERRED -----------------------------------------------------
    hidden_tol_m: float = 0.06          # covered when another body part is this far in front
    inferred_error_m: float = 0.12      # size of the inferred joints' slowly drifting error
    inferred_corr_frames: float = 10.0
    # -- back-facing: mirrored labels, still TRACKED -----------------------------------
    back_angle_deg: float = 90.0        # actor yaw away from the sensor beyond this: mirrored
    side_band_deg: float = 15.0         # threshold wanders +- this: flicker when side-on
    back_noise_m: float = 0.02          # extra jitter of a back-facing fit
    # -- glitches in fast motion ------------------------------------------------------
    glitch_rate: float = 0.02           # glitch starts per joint-frame at fast_speed_mps
    fast_speed_mps: float = 2.0         # joint speed where glitch_rate applies (linear below)
    glitch_size_m: tuple = (0.10, 0.40)  # jump size range
    glitch_frames: tuple = (1, 4)       # duration range (frames, inclusive)
    glitch_tracked_prob: float = 0.7    # fraction of glitched joints still reported TRACKED
    # -- field of view / range --------------------------------------------------------
    edge_margin_px: int = 2             # joints this close to the image border: NOT_TRACKED
    # -- timing ------------------------------------------------------------------------
    start_offset_max_s: float = 0.3     # each sensor starts uniformly in [0, this] late
    timestamp_jitter_us: float = 1500.0  # Gaussian jitter of each frame's timestamp
    drop_rate: float = 0.01             # fraction of frames dropped (no skeleton, no images)
    # -- depth image ------------------------------------------------------------------
    depth_edge_dropout: float = 0.6     # probability a pixel at a depth edge has no reading
    interference_holes: float = 3.0     # holes per frame per other sensor (structured light)
    interference_radius_px: tuple = (2, 9)
    speckle_rate: float = 0.002         # isolated missing pixels
    # -- colour image -----------------------------------------------------------------
    color_noise: float = 3.0            # Gaussian pixel noise (8-bit levels)

    def validate(self) -> "SensorModel":
        for f in fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            for x in vals:
                if not (isinstance(x, (int, float)) and np.isfinite(x) and x >= 0):
                    raise TakeError(f"sensor model parameter {f.name} must be finite and "
                                    f">= 0, got {v!r}")
        for name in ("glitch_size_m", "glitch_frames", "interference_radius_px"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise TakeError(f"sensor model parameter {name}: {lo} > {hi}")
        for name in ("glitch_tracked_prob", "drop_rate", "depth_edge_dropout", "speckle_rate"):
            if getattr(self, name) > 1:
                raise TakeError(f"sensor model parameter {name} is a probability, got "
                                f"{getattr(self, name)}")
        if self.drop_rate > 0.5:
            raise TakeError(f"drop_rate {self.drop_rate} is too high (at most 0.5)")
        return self

    def as_dict(self) -> dict:
        return asdict(self)


DIFFICULTY = {
    "easy": SensorModel(noise_m=0.004, bias_towards_sensor_m=0.01, inferred_error_m=0.06,
                        side_band_deg=5.0, back_noise_m=0.01, glitch_rate=0.005,
                        start_offset_max_s=0.05, timestamp_jitter_us=500.0, drop_rate=0.0,
                        depth_edge_dropout=0.3, interference_holes=1.0, speckle_rate=0.0005,
                        color_noise=2.0),
    "normal": SensorModel(),
    "hard": SensorModel(noise_m=0.015, bias_towards_sensor_m=0.03, inferred_error_m=0.2,
                        side_band_deg=25.0, back_noise_m=0.04, glitch_rate=0.05,
                        start_offset_max_s=1.0, timestamp_jitter_us=4000.0, drop_rate=0.04,
                        depth_edge_dropout=0.8, interference_holes=8.0, speckle_rate=0.01,
                        color_noise=6.0),
}


def get_model(difficulty: str = "normal", **overrides) -> SensorModel:
    if difficulty not in DIFFICULTY:
        raise TakeError(f"unknown difficulty {difficulty!r} (expected one of: "
                        f"{', '.join(DIFFICULTY)})")
    m = DIFFICULTY[difficulty]
    try:
        m = replace(m, **overrides)
    except TypeError as e:
        raise TakeError(f"unknown sensor model parameter ({e})") from None
    return m.validate()


def ar1(rng: np.random.Generator, shape: tuple, corr_frames: float) -> np.ndarray:
    """Unit-variance Gaussian noise along axis 0, correlated over ``corr_frames`` frames."""
    e = rng.standard_normal(shape)
    if corr_frames <= 0 or shape[0] < 2:
        return e
    a = float(np.exp(-1.0 / corr_frames))
    b = np.sqrt(1 - a * a)
    out = np.empty(shape)
    out[0] = e[0]
    for t in range(1, shape[0]):      # a short loop over frames; each step is a whole array
        out[t] = a * out[t - 1] + b * e[t]
    return out


def facing_angle_deg(forward: np.ndarray, pelvis: np.ndarray, sensor_pos: np.ndarray):
    """(F,) angle in degrees between the actor's horizontal forward and the horizontal
    direction from the actor to the sensor: 0 facing it, 180 back to it."""
    v = sensor_pos[None] - pelvis
    v[:, 1] = 0
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
    c = np.clip((forward * v).sum(1), -1, 1)
    return np.degrees(np.arccos(c))


@dataclass
class SkeletonSim:
    positions: np.ndarray     # (F, J, 3) camera space, NaN where not tracked
    states: np.ndarray        # (F, J) int8
    present: np.ndarray       # (F,) bool
    mirrored: np.ndarray      # (F,) bool: labels swapped (back-facing fit)
    hidden: np.ndarray        # (F, J) bool: covered by another body part (before mirroring)
    glitched: np.ndarray      # (F, J) bool
    facing_deg: np.ndarray    # (F,)


def simulate_skeleton(truth_world: np.ndarray, forward: np.ndarray, bodies_cam, body_index,
                      canon_idx: np.ndarray, mirror: np.ndarray, world_to_cam: np.ndarray,
                      K, fps: float, min_range: float, max_range: float,
                      model: SensorModel, rng: np.random.Generator) -> SkeletonSim:
    """What one sensor's SDK reports for one body.

    truth_world (F, J, 3) the body's true joints at this sensor's frame times; forward (F, 3)
    its horizontal facing direction; bodies_cam: :class:`fusion.sim.body.Bodies` of every
    body in this camera's space at the same times (the occluders); canon_idx (J,) canonical
    point of each joint; mirror (J,) the joint set's left/right counterparts.
    """
    F, J = truth_world.shape[:2]
    R, t = world_to_cam[:3, :3], world_to_cam[:3, 3]
    cam_pos = -R.T @ t
    p_true = truth_world @ R.T + t
    dist = np.linalg.norm(p_true, axis=-1)
    rd = p_true / np.maximum(dist[..., None], 1e-9)

    # Hidden: another part of the body (or another body) covers the joint.
    attached = bodymod.attached_mask()[canon_idx]
    excl = bodies_cam.exclusion(attached, body_index)
    # in chunks of frames: the test makes (frames, joints, primitives, 3) temporaries
    t_surf = np.empty((F, J))
    for f0 in range(0, F, 256):
        sl = slice(f0, f0 + 256)
        t_surf[sl] = bodymod.surface_t(rd[sl], _frames(bodies_cam, sl), excl)
    hidden = t_surf < dist - model.hidden_tol_m

    pelvis = truth_world[:, 0]
    facing = facing_angle_deg(forward, pelvis, cam_pos)
    wander = np.tanh(ar1(rng, (F,), fps * 0.5)) * model.side_band_deg
    mirrored = facing > model.back_angle_deg + wander

    pos = p_true + model.noise_m * ar1(rng, (F, J, 3), model.noise_corr_frames)
    pos = pos - model.bias_towards_sensor_m * rd
    pos = pos + (model.back_noise_m * mirrored)[:, None, None] * rng.standard_normal((F, J, 3))
    inf_err = model.inferred_error_m * ar1(rng, (F, J, 3), model.inferred_corr_frames) / np.sqrt(3)
    pos = np.where(hidden[..., None], pos + inf_err, pos)
    states = np.where(hidden, INFERRED, TRACKED).astype(np.int8)

    # Glitches where joints move fast; the jump holds for a few frames.
    speed = np.zeros((F, J))
    if F > 1:
        speed[1:] = np.linalg.norm(np.diff(truth_world, axis=0), axis=-1) * fps
    p_start = model.glitch_rate * np.clip(speed / max(model.fast_speed_mps, 1e-6), 0, 3)
    starts = np.argwhere(rng.random((F, J)) < p_start)
    glitched = np.zeros((F, J), bool)
    for f0, j in starts:
        n = int(rng.integers(model.glitch_frames[0], model.glitch_frames[1] + 1))
        d = rng.standard_normal(3)
        d *= rng.uniform(*model.glitch_size_m) / max(np.linalg.norm(d), 1e-9)
        sl = slice(f0, min(F, f0 + n))
        pos[sl, j] += d
        glitched[sl, j] = True
        if rng.random() >= model.glitch_tracked_prob:
            states[sl, j] = INFERRED

    # Back-facing: the SDK fits a front-facing person, so the actor's right is labelled left.
    m = mirrored
    pos[m] = pos[m][:, mirror]
    states[m] = states[m][:, mirror]

    # Outside the field of view or the depth range: NOT_TRACKED.
    uv = K.project(pos)
    z = pos[..., 2]
    e = model.edge_margin_px
    with np.errstate(invalid="ignore"):
        inside = ((uv[..., 0] >= e) & (uv[..., 0] <= K.width - 1 - e) & (uv[..., 1] >= e)
                  & (uv[..., 1] <= K.height - 1 - e) & (z >= min_range) & (z <= max_range))
    states = np.where(inside, states, NOT_TRACKED).astype(np.int8)
    # The SDK tracks a body only while its trunk is in view and most of it is.
    uvp = K.project(p_true[:, 0])
    with np.errstate(invalid="ignore"):
        root_in = ((uvp[:, 0] >= 0) & (uvp[:, 0] <= K.width - 1) & (uvp[:, 1] >= 0)
                   & (uvp[:, 1] <= K.height - 1) & (p_true[:, 0, 2] >= min_range)
                   & (p_true[:, 0, 2] <= max_range))
    present = root_in & ((states > 0).sum(1) >= J // 2)
    states[~present] = NOT_TRACKED
    pos = np.where((states > 0)[..., None], pos, np.nan)
    return SkeletonSim(pos, states, present, mirrored, hidden, glitched, facing)


def _frames(b, sl):
    from dataclasses import replace as _r
    return _r(b, cap_a=b.cap_a[sl], cap_b=b.cap_b[sl], ell_c=b.ell_c[sl],
              ell_Minv=b.ell_Minv[sl], ell_rad=b.ell_rad[sl])


def frame_times(rng: np.random.Generator, n_frames: int, fps: float, t0_us: int,
                offset_us: int, model: SensorModel):
    """(frame indices, timestamps_us) of one sensor: frame k at t0 + offset + k/fps with
    jitter (plus a quarter period, so no jittered frame falls before t0, where the ground
    truth starts); dropped frames are left out (their indices skipped)."""
    period = 1e6 / fps
    k = np.arange(n_frames)
    jit = np.clip(rng.normal(0, model.timestamp_jitter_us, n_frames), -period / 4, period / 4)
    ts = np.round(t0_us + period / 4 + offset_us + k * period + jit).astype(np.int64)
    keep = rng.random(n_frames) >= model.drop_rate
    keep[0] = True
    return k[keep], ts[keep]
