"""The simulator's orchestration: check the arguments, build the rig, the motion and the
sensor clocks into a ``SimConfig``, render every camera into a ``TakeWriter``, write the ground
truth, and rename the finished take into place (see the package docstring for the output).
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import TakeError, Cancelled
from ..joints import get_joint_set
from . import body as bodymod
from .motion import Motion, builtin, BUILTINS, walk360
from .rig import get_preset, make_rig, preset_dict
from .render import Room, room_hits
from .sensor_model import SensorModel, get_model, simulate_skeleton, frame_times

T0_US = 1_000_000          # the shared clock starts here (timestamps stay positive)
MOCAP_FPS_BUILTIN = 120.0
MAX_FRAMES = 100_000


@dataclass
class SimInfo:
    take_dir: str
    joint_set: str
    fps: float
    frames: int
    cameras: list
    warnings: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)     # time spent: skeleton, depth, color
    notes: list = field(default_factory=list)       # what was detected (rig, unit), not problems


@dataclass
class SimConfig:
    """Everything a run renders, after the arguments are checked and the seeds drawn."""
    joint_set: object            # fusion.joints.JointSet
    fps: float
    cameras: list                # rig.SimCamera per sensor
    preset: object               # rig.SensorPreset
    model: SensorModel
    motion: Motion               # the actor, placed (and turned) in the room
    extra: "Motion | None"       # the second person, or None
    n_frames: int                # frames per camera requested
    offsets_us: np.ndarray       # (C,) start offsets on the shared clock
    cam_seeds: list              # (C,) SeedSequence per camera
    depth: bool = True
    color: bool = True
    extrinsics: bool = False     # write the true extrinsics into take.json
    face: "np.ndarray | None" = None   # the face photo for the head
    face_poster: bool = False


def _load_motion(motion, duration_s, seed, mapping, warnings, notes) -> Motion:
    if isinstance(motion, Motion):
        return motion
    if not isinstance(motion, (str, os.PathLike)):
        raise TakeError(f"motion must be a builtin name ({', '.join(BUILTINS)}), a .bvh path "
                        f"or a Motion, got {type(motion).__name__}")
    s = os.fspath(motion)
    if s in BUILTINS:
        return builtin(s, duration_s, MOCAP_FPS_BUILTIN, seed)
    if s.lower().endswith(".bvh"):
        from .mapping import motion_from_bvh
        m = motion_from_bvh(s, mapping=mapping)
        warnings.extend(m.warnings)
        notes.extend(m.notes)
        return m
    raise TakeError(f"unknown motion {s!r}: expected a builtin ({', '.join(BUILTINS)}) or a "
                    f".bvh file")


def _check_out(out_dir, force, inputs=()):
    from ..outpath import check_output_folder   # no link, no input of the run inside
    out_dir = os.path.abspath(check_output_folder(out_dir, force=force, inputs=inputs))
    if os.path.exists(out_dir):
        if not os.path.isdir(out_dir):
            raise TakeError("the output exists and is not a folder", out_dir)
        content = os.listdir(out_dir)
        if content and not force:
            raise TakeError("the output folder is not empty (use --force / force=True to "
                            "replace it)", out_dir)
        # --force only ever deletes an earlier take, never an arbitrary folder
        if content and not ({"take.json", "ground_truth"} & set(content)):
            raise TakeError("the output folder is not empty and holds no take (no take.json "
                            "or ground_truth); refusing to replace it even with --force",
                            out_dir)
    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    return out_dir


def simulate(out_dir, motion="walk360", *, sensors: int = 4, seed: int = 0,
             frames: "int | None" = 200, joint_set: str = "kinect_v1",
             difficulty: str = "normal", model: "SensorModel | None" = None,
             preset: str = "kinect_v1", depth: bool = True, color: bool = True,
             extrinsics: bool = False, radius: float = 2.5, height: float = 1.0,
             turn360: bool = False, in_place: bool = False, face_yaw_deg: float = 0.0,
             center=(0.0, 0.0), turn_deg: float = 0.0,
             second_person: bool = False, face_image=None, face_poster: bool = False,
             image_scale: float = 1.0, color_scale: "float | None" = None,
             mapping=None, fps: "float | None" = None, force: bool = False,
             progress=None, cancel=None) -> SimInfo:
    """Simulate a take into ``out_dir``; returns a :class:`SimInfo` (warnings included).

    ``motion``: "walk360", "boxing", a .bvh path or a :class:`Motion`. ``frames``: sensor
    frames per camera (None: as many as the motion allows). ``model``: a SensorModel (else
    the ``difficulty`` preset). ``preset``: kinect_v1 | kinect_v2 | azure_kinect sensor.
    ``image_scale`` / ``color_scale`` shrink the images (fast tests). ``turn360`` adds a
    smooth 360-degree yaw ramp (``turn_deg``: of that many degrees instead); ``in_place`` removes the walk's travel; the actor's mean
    position is put at ``center`` (x, z metres; default the rig's centre), facing
    ``face_yaw_deg`` (0: camera 1) in the first frame. ``progress(fraction, text)`` and
    ``cancel() -> bool`` are optional callbacks.
    """
    warnings: list = []
    notes: list = []
    js = get_joint_set(joint_set)
    pre = get_preset(preset)
    fps = float(fps or pre.fps)
    model = _check_args(fps, model, difficulty, sensors, frames, image_scale, color_scale,
                        height)
    out_dir = _check_out(out_dir, force, inputs=(motion, mapping, face_image))
    cfg = _configure(js, pre, fps, model, motion, sensors=sensors, seed=seed, frames=frames,
                     radius=radius, height=height, image_scale=image_scale,
                     color_scale=color_scale, center=center, face_yaw_deg=face_yaw_deg,
                     in_place=in_place, turn360=turn360, turn_deg=turn_deg,
                     second_person=second_person,
                     mapping=mapping, warnings=warnings, notes=notes)
    cfg.depth, cfg.color, cfg.extrinsics, cfg.face_poster = (depth, color, extrinsics,
                                                             face_poster)
    if color:
        from .color import load_face_image
        cfg.face = load_face_image(face_image, warnings)
    record = dict(
        motion=cfg.motion.source, motion_name=cfg.motion.name, seed=int(seed),
        sensors=int(sensors), frames=int(cfg.n_frames), joint_set=js.name,
        difficulty=difficulty, preset=pre.name, fps=fps, depth=bool(depth),
        color=bool(color), extrinsics=bool(extrinsics), radius=float(radius),
        height=float(height), turn360=bool(turn360), turn_deg=float(turn_deg),
        in_place=bool(in_place),
        face_yaw_deg=float(face_yaw_deg), center=[float(v) for v in center],
        second_person=bool(second_person), face_poster=bool(face_poster),
        face_image=(os.fspath(face_image) if isinstance(face_image, (str, os.PathLike))
                    else ("user array" if face_image is not None else
                          ("skimage.data.astronaut" if cfg.face is not None else None))),
        image_scale=float(image_scale),
        color_scale=None if color_scale is None else float(color_scale))

    tmp = tempfile.mkdtemp(prefix=".sim-", dir=os.path.dirname(out_dir))
    try:
        info = run(tmp, cfg, progress, cancel, warnings)
        _write_ground_truth(tmp, cfg, info, record)
        if os.path.isdir(out_dir):
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    info.take_dir = out_dir
    info.warnings = warnings
    info.notes = notes
    return info


def _check_args(fps, model, difficulty, sensors, frames, image_scale, color_scale,
                height) -> SensorModel:
    """The checks that need nothing built yet; returns the sensor model to use."""
    if not (1 <= fps <= 120):
        raise TakeError(f"fps must be 1-120, got {fps}")
    if model is None:
        model = get_model(difficulty)
    else:
        model = model.validate()
    if not isinstance(sensors, (int, np.integer)) or not 1 <= sensors <= 8:
        raise TakeError(f"sensors must be 1-8, got {sensors!r}")
    if frames is not None and not (2 <= int(frames) <= MAX_FRAMES):
        raise TakeError(f"frames must be 2-{MAX_FRAMES}, got {frames}")
    if not (0.05 <= image_scale <= 1.0) or (color_scale is not None and
                                            not 0.05 <= color_scale <= 1.0):
        raise TakeError("image_scale / color_scale must be in [0.05, 1]")
    if not (0.2 <= height <= 2.8):
        raise TakeError(f"sensor height must be 0.2-2.8 m (the room is 3 m high), got {height}")
    return model


def _configure(js, pre, fps, model, motion, *, sensors, seed, frames, radius, height,
               image_scale, color_scale, center, face_yaw_deg, in_place, turn360,
               second_person, turn_deg=0.0, mapping, warnings, notes) -> SimConfig:
    """The rig, the sensor clocks and the placed motion, from the seed (the order the
    random streams are drawn in is part of what makes a seed reproducible)."""
    ss = np.random.SeedSequence(int(seed))
    r_rig, r_time, r_motion, r_cams = [np.random.default_rng(s) for s in ss.spawn(4)]
    cam_seeds = np.random.SeedSequence(int(r_cams.integers(2 ** 63))).spawn(sensors)

    cams = make_rig(sensors, pre, r_rig, radius=radius, height=height,
                    image_scale=image_scale, color_scale=color_scale)
    offsets = r_time.uniform(0, model.start_offset_max_s, sensors)
    offsets -= offsets.min()
    offsets_us = np.round(offsets * 1e6).astype(np.int64)
    for c, o in zip(cams, offsets_us):
        c.start_offset_us = int(o)
    margin = float(offsets.max()) + 2.0 / fps
    n_req = int(frames) if frames is not None else None
    dur = (n_req - 1) / fps + margin if n_req else 10.0
    mot = _load_motion(motion, dur, int(r_motion.integers(2 ** 31)), mapping, warnings, notes)
    try:
        cx, cz = (float(v) for v in center)
    except (TypeError, ValueError):
        raise TakeError(f"center must be two numbers (x, z in metres), got {center!r}") from None
    if not (abs(cx) <= radius and abs(cz) <= radius):
        raise TakeError(f"center ({cx}, {cz}) lies outside the rig circle of radius {radius}")
    mot = mot.placed(center=(cx, cz), face_yaw_deg=face_yaw_deg, in_place=in_place)
    if turn360 or turn_deg:
        # turn_deg: any turn (e.g. 420 degrees, the actor never facing two sensors at once
        # for long); turn360 is the same with 360
        mot = mot.turned(float(turn_deg) if turn_deg else 360.0)
    avail = int(np.floor((mot.duration_s - margin) * fps)) + 1
    if avail < 2:
        raise TakeError(f"the motion lasts {mot.duration_s:.2f} s, too short for a take at "
                        f"{fps} fps", mot.source)
    if n_req is None:
        n_req = min(avail, MAX_FRAMES)
    elif n_req > avail:
        warnings.append(f"the motion lasts {mot.duration_s:.2f} s: {avail} frames per "
                        f"camera instead of {n_req}")
        n_req = avail
    extra = None
    if second_person:
        # a slow walk on a 1.3 m circle round the rig's centre: between actor and sensors
        extra = walk360(len(mot), fps=mot.fps, radius=1.3, laps=0.3, seed=int(seed) + 7)
    return SimConfig(joint_set=js, fps=fps, cameras=cams, preset=pre, model=model,
                     motion=mot, extra=extra, n_frames=n_req, offsets_us=offsets_us,
                     cam_seeds=cam_seeds)


def run(folder, cfg: SimConfig, progress=None, cancel=None, warnings=None) -> SimInfo:
    """Render every camera of ``cfg`` into a take in ``folder`` (which must exist)."""
    from ..writer import TakeWriter
    js = cfg.joint_set
    secs = dict(skeleton=0.0, depth=0.0, color=0.0, write=0.0)
    per_cam = []
    w = TakeWriter(folder, js.name, cfg.fps)
    with w:
        for c in cfg.cameras:
            w.add_camera(c.name, depth_intrinsics=c.depth_K, color_intrinsics=c.color_K,
                         depth_to_color=c.depth_to_color,
                         extrinsics=c.cam_to_world if cfg.extrinsics else None,
                         depth=cfg.depth, color=cfg.color)
        total = len(cfg.cameras) * cfg.n_frames
        done = 0
        room = Room()
        for ci, c in enumerate(cfg.cameras):
            per_cam.append(_camera(w, cfg, ci, room, secs, progress, cancel, done, total))
            done += cfg.n_frames
    return SimInfo(folder, js.name, cfg.fps, cfg.n_frames, per_cam,
                   warnings if warnings is not None else [], secs)


def _camera(w, cfg: SimConfig, ci, room, secs, progress, cancel, done, total) -> dict:
    """Simulate and write one camera's skeletons, depth and colour frames; returns what the
    simulator did to its frames (the ground truth's per-camera table)."""
    from .motion import canon_index
    js, fps, mot, extra, pre, model = (cfg.joint_set, cfg.fps, cfg.motion, cfg.extra,
                                       cfg.preset, cfg.model)
    c = cfg.cameras[ci]
    cidx = canon_index(js)
    mirror = np.array(js.mirror)
    rs = [np.random.default_rng(s) for s in cfg.cam_seeds[ci].spawn(4)]
    r_time, r_skel, r_depth, r_color = rs
    t0 = time.perf_counter()
    fr, ts = frame_times(r_time, cfg.n_frames, fps, T0_US, int(cfg.offsets_us[ci]), model)
    ts_s = (ts - T0_US) / 1e6
    sm = mot.sample(ts_s)
    bodies_w = [bodymod.build(sm.points, sm.head_fwd, sm.head_up)]
    people = [sm]
    if extra is not None:
        se = extra.sample(ts_s)
        # the second person is only in the room for the middle half of the take
        span = ts_s[-1] if len(ts_s) else 1.0
        inside = (ts_s > 0.25 * span) & (ts_s < 0.75 * span)
        se.points = np.where(inside[:, None, None], se.points, se.points + 50.0)
        bodies_w.append(bodymod.build(se.points, se.head_fwd, se.head_up))
        people.append(se)
    allb = bodymod.Bodies.concat(bodies_w)
    bc = allb.to_camera(c.world_to_cam)
    body_ids = [int(r_skel.integers(1, 2 ** 31)) for _ in people]
    sims = []
    for bi, p in enumerate(people):
        sims.append(simulate_skeleton(
            p.points[:, cidx], p.forward(), bc, bi, cidx, mirror, c.world_to_cam,
            c.depth_K, fps, pre.min_range_m, pre.max_range_m, model, r_skel))
    secs["skeleton"] += time.perf_counter() - t0
    actor = sims[0]
    dren = cren = None
    if cfg.depth:
        from .depth import DepthRenderer
        rt, _, _ = room_hits(c.depth_K, c.cam_to_world, room)
        dren = DepthRenderer(c.depth_K, rt, pre, model, len(cfg.cameras))
    if cfg.color:
        from .color import ColorRenderer
        cren = ColorRenderer(c, room, cfg.face, model, face_poster=cfg.face_poster)
    for k in range(len(fr)):
        if cancel is not None and cancel():
            raise Cancelled()
        t1 = time.perf_counter()
        for bi, s in enumerate(sims):
            if s.present[k]:
                w.write_skeleton(c.name, int(fr[k]), int(ts[k]), body_ids[bi],
                                 s.positions[k], s.states[k])
        t2 = time.perf_counter()
        secs["write"] += t2 - t1
        if dren is not None:
            d = dren.render(bc.frame(k), r_depth)
            t3 = time.perf_counter()
            secs["depth"] += t3 - t2
            w.write_depth(c.name, int(fr[k]), d)
            t2 = time.perf_counter()
            secs["write"] += t2 - t3
        if cren is not None:
            img = cren.render(bodies_w, k, r_color)
            t3 = time.perf_counter()
            secs["color"] += t3 - t2
            w.write_color(c.name, int(fr[k]), img)
            secs["write"] += time.perf_counter() - t3
        done += 1
        if progress is not None and (done % 10 == 0 or done == total):
            progress(done / total, f"{c.name} frame {k + 1}/{len(fr)}")
    return dict(name=c.name, frames=fr, timestamps_us=ts, facing_deg=actor.facing_deg,
                mirrored=actor.mirrored, present=actor.present, hidden=actor.hidden.sum(1),
                glitched=actor.glitched.sum(1))


def _write_ground_truth(folder, cfg: SimConfig, info, params):
    js, mot, cams, pre, model = cfg.joint_set, cfg.motion, cfg.cameras, cfg.preset, cfg.model
    gt = os.path.join(folder, "ground_truth")
    os.makedirs(gt, exist_ok=True)
    # the ground truth covers every camera's span, at the mocap rate
    last = max(int(c["timestamps_us"][-1]) for c in info.cameras)
    n = int(np.floor((last - T0_US) / 1e6 * mot.fps)) + 2
    n = min(n, len(mot))
    J = mot.joints(js)[:n]
    ts = T0_US + np.round(np.arange(n) * 1e6 / mot.fps).astype(np.int64)
    names = js.names
    with open(os.path.join(gt, "joints.csv"), "w", encoding="utf-8") as f:
        f.write("frame,timestamp_us,joint,x,y,z\n")
        for i0 in range(0, n, 1000):        # bounded memory for long takes
            lines = []
            for i in range(i0, min(n, i0 + 1000)):
                pre_ = f"{i},{int(ts[i])},"
                lines.extend(f"{pre_}{names[j]},{J[i, j, 0]:.6f},{J[i, j, 1]:.6f},"
                             f"{J[i, j, 2]:.6f}\n" for j in range(len(names)))
            f.write("".join(lines))
    for c in info.cameras:
        with open(os.path.join(gt, f"{c['name']}_frames.csv"), "w", encoding="utf-8") as f:
            f.write("frame,timestamp_us,facing_deg,mirrored,present,hidden_joints,"
                    "glitched_joints\n")
            for k in range(len(c["frames"])):
                f.write(f"{int(c['frames'][k])},{int(c['timestamps_us'][k])},"
                        f"{c['facing_deg'][k]:.2f},{int(c['mirrored'][k])},"
                        f"{int(c['present'][k])},{int(c['hidden'][k])},"
                        f"{int(c['glitched'][k])}\n")
    rig = dict(format="skeleton-fusion-ground-truth", version=1, joint_set=js.name,
               mocap_fps=float(mot.fps), t0_us=T0_US, world="y up, metres, floor y = 0",
               cameras=[c.as_dict() for c in cams], sensor_preset=preset_dict(pre),
               sensor_model=model.as_dict(), params=params,
               seconds={k: round(v, 3) for k, v in info.seconds.items()})
    with open(os.path.join(gt, "rig.json"), "w", encoding="utf-8") as f:
        json.dump(rig, f, indent=2)
        f.write("\n")
