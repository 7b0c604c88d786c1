"""The take session: what every operator and the panel share, between bpy and the engine.

- :data:`CACHE`: the engine's last result per take (with its evidence, for Re-fuse), keyed by
  the take's source files, never by bpy datablocks; lost on reload (Re-fuse then re-reads);
- parameters from the stored settings (:func:`params_from_settings`) and back
  (:func:`write_settings`), both generated from ``fusion.params.SPEC``;
- :func:`read_and_fuse`, the one read -> check -> fuse path (import, modal worker, Re-fuse
  after a reload);
- :func:`bake_result` and :func:`refuse_armature`;
- :class:`Rollback` and :func:`guarded`: every operator's ``execute``/``invoke``/``modal``
  runs under ``guarded``, so a TakeError is an error report, any other exception an
  "internal error, please report" with the traceback on stderr, and either way the datablocks
  and scene settings are restored and the operator returns ``{'CANCELLED'}``.
"""
from __future__ import annotations

import functools
import json
import os
import sys
import time
import traceback

import bpy
import numpy as np

from ..fusion.result import provenance_label
from . import bake as B
from . import param_props

# fusion hash -> {"take": Take, "result": FusionResult, "key": take key}. Keyed by the hash
# of (take, parameters) that every bake stores on its armature (``sf_fusion_hash``): an undo
# or redo brings back the armature's hash together with its keys and parameters, so the
# panel's terms always describe the fusion that was baked. A few fusions per take are kept
# (what undo typically goes back to); older ones are dropped.
CACHE: dict = {}
CACHE_PER_TAKE = 6
ID_KINDS = ("objects", "meshes", "actions", "collections", "cameras", "armatures")


def cache_key(paths) -> str:
    return json.dumps(sorted(os.path.abspath(os.fspath(p)) for p in paths))


def fusion_hash(paths, params) -> str:
    """Identity of one fusion: the take's files and every parameter (result = f(both))."""
    import hashlib
    blob = json.dumps([cache_key(paths), repr(params)], sort_keys=True)
    return hashlib.sha1(blob.encode("utf-8")).hexdigest()[:16]


def remember(paths, take, result) -> str:
    """Cache ``result`` under its fusion hash (and forget the take's oldest fusions)."""
    key = cache_key(paths)
    h = fusion_hash(paths, result.params)
    CACHE.pop(h, None)
    CACHE[h] = {"take": take, "result": result, "key": key}
    same = [k for k, v in CACHE.items() if v["key"] == key]
    for old in same[:-CACHE_PER_TAKE]:
        del CACHE[old]
    return h


def latest(paths):
    """The take's most recent cache entry (any parameters: its evidence serves Re-fuse)."""
    key = cache_key(paths)
    hits = [v for v in CACHE.values() if v["key"] == key]
    return hits[-1] if hits else None


def cached(ob):
    """The cache entry of the fusion baked on armature ``ob`` (its ``sf_fusion_hash``), or
    None when that fusion is not in memory (after a reload, or an undo past the cache)."""
    return CACHE.get(ob.get("sf_fusion_hash", ""))


# -- the take on the scene's timeline ------------------------------------------------------------
def frame_ratio(ob) -> float:
    """Take frames per scene frame of fused armature ``ob`` (1.0: the scene runs at the
    take's rate). Fixed when the take is imported: its keys were placed with it."""
    return float(ob.get("sf_frame_ratio", 1.0))


def take_frame_at(ob, scene_frame) -> int:
    """The take frame shown at ``scene_frame`` on ``ob``'s timeline."""
    from ..fusion import scene_time
    return int(scene_time.take_frame(int(scene_frame) - ob.skeleton_fusion.frame_start,
                                     frame_ratio(ob)))


def source_strip(ob) -> list:
    """[(first scene frame, last scene frame, sensor name)]: the baked take's ranges in which
    one sensor provides most joints (what the markers mark), short ranges merged."""
    from ..fusion.scene_time import source_ranges
    shape = ob.get("sf_source_shape")
    if not shape or len(shape) != 2 or not shape[0]:
        return []
    src = np.asarray(ob["sf_source"], dtype=np.int64).reshape(shape)
    sensors = list(ob.get("sf_sensors", []))
    fps = float(ob.get("sf_scene_fps", 0.0) or ob.skeleton_fusion.fps)
    start = ob.skeleton_fusion.frame_start
    out = []
    for first, last, code in source_ranges(src, max(1, int(round(fps * B.MARKER_MIN_S)))):
        name = provenance_label(code, sensors) if code < len(sensors) else "none"
        out.append((start + first, start + last, name))
    return out


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def rate_conflict(scene, fps: float) -> str:
    """Why the scene must not be set to ``fps`` ('' if it may): another take in it was placed
    at another rate, and its keys would then play at the wrong speed."""
    for o in scene.objects:
        s = getattr(o, "skeleton_fusion", None)
        other = o.get("sf_scene_fps")
        if s is not None and s.is_take and other is not None and abs(other - fps) > 1e-6:
            return (f"kept the scene at {scene_fps(scene):g} fps (take {s.take_name} in it "
                    f"was placed at {other:g} fps); this take is resampled to it")
    return ""


def set_scene_rate(scene, fps: float) -> None:
    scene.render.fps = max(1, int(round(fps)))
    scene.render.fps_base = scene.render.fps / float(fps)


def plan_rate(scene, take_fps: float, rate: str):
    """(ratio take/scene frames, set the scene's rate?, warning) for import option ``rate``:
    'KEEP' the scene's rate (keys resampled) or 'TAKE' (the scene gets the take's rate,
    unless another take already depends on the current one)."""
    if rate == 'TAKE':
        why = rate_conflict(scene, take_fps)
        if not why:
            return 1.0, True, ""
        return float(take_fps) / scene_fps(scene), False, why
    return float(take_fps) / scene_fps(scene), False, ""


def extend_range(scene, first: int, last: int) -> None:
    """Grow the scene's frame range to include first..last; never shrink it."""
    if first < scene.frame_start:
        scene.frame_start = int(first)
    if last > scene.frame_end:
        scene.frame_end = int(last)


def fused_armature(context):
    """The active fused armature, else the first one in the scene."""
    ob = getattr(context, "active_object", None)
    if ob is not None and ob.type == 'ARMATURE' and ob.skeleton_fusion.is_take:
        return ob
    for o in context.scene.objects:
        if o.type == 'ARMATURE' and o.skeleton_fusion.is_take:
            return o
    return None


# -- parameters -------------------------------------------------------------------------------
def overrides_from_settings(s) -> tuple:
    """The panel's enabled rules as ``fusion.params.Override`` (scene -> take frames)."""
    from ..fusion.errors import TakeError
    from ..fusion.params import Override
    out = []
    for k, r in enumerate(s.overrides):
        if not r.enabled:
            continue
        if not r.sensor:
            raise TakeError(f"override rule {k + 1} names no sensor")
        if r.scope == 'ALL':
            joints = "all"
        elif r.scope == 'GROUP':
            joints = r.group
        elif r.scope == 'JOINT':
            joints = r.joint
        else:
            joints = tuple(x.strip() for x in r.joint.split(",") if x.strip())
            if not joints:
                raise TakeError(f"override rule {k + 1} lists no joints")
        first, last = sorted((int(r.first), int(r.last)))
        ob = s.id_data
        out.append(Override(first=take_frame_at(ob, first), last=take_frame_at(ob, last),
                            sensor=r.sensor, mode=r.mode, joints=joints))
    return tuple(out)


def rules_outside_take(s) -> list:
    """1-based numbers of the enabled rules with no frame inside the take (they would do
    nothing: the panel warns about them)."""
    last = s.frame_start + (s.n_frames_scene or s.n_frames) - 1
    return [k + 1 for k, r in enumerate(s.overrides)
            if r.enabled and (max(r.first, r.last) < s.frame_start or min(r.first, r.last) > last)]


def params_from_settings(s):
    """FusionParams from a take's settings (every SPEC parameter, the enabled sensors and
    override rules). Bad values: TakeError, before anything changes."""
    from ..fusion.errors import TakeError
    from ..fusion.params import SPEC, FusionParams
    used = [x.name for x in s.sensors if x.use]
    if not used:
        raise TakeError("no sensor is enabled: enable at least one in the Mocap panel")
    sensors = () if len(used) == len(s.sensors) else tuple(used)
    last = json.loads(s.id_data.get("sf_params", "{}"))
    kw = {p.name: param_props.exact(p, getattr(s, p.name), *([last[p.name]] if p.name in last
                                                              else []))
          for p in SPEC}
    # locked clocks are used as given; the others are estimated again
    offsets = tuple((x.name, float(x.time_offset_s)) for x in s.sensors
                    if getattr(x, "lock_time_offset", False))
    return FusionParams(**kw, sensors=sensors, overrides=overrides_from_settings(s),
                        time_offsets=offsets).validate()


def params_from_options(op, names, preset, **extra):
    """FusionParams from an operator's options ``names`` on top of ``preset``: an option the
    user set wins over the preset; an option left alone takes the preset's value."""
    from ..fusion.params import BY_NAME, PRESETS, FusionParams, preset_values
    values = preset_values(preset)
    kw = dict(PRESETS[preset])
    for name in names:
        if op.properties.is_property_set(name) or name not in PRESETS[preset]:
            kw[name] = param_props.exact(BY_NAME[name], getattr(op, name), values[name])
    return FusionParams(**kw, **extra).validate()


def summary_texts(result) -> dict:
    res = "; ".join(f"{k}: {v:.1f} mm" for k, v in sorted(result.residuals_mm.items()))
    return {"residuals": res or "single sensor / none",
            "warnings": "\n".join(str(w) for w in result.warnings)}


def registration_texts(result) -> list:
    """Per sensor of result: (state, one line of figures or the reason it was refused)."""
    info = getattr(result, "registration_info", None) or {}
    clocks = (getattr(result, "sync", None) or {}).get("clocks", {})
    out = []
    for c, name in enumerate(result.sensor_names):
        pick = lambda k, d: (info.get(k) or [d] * (c + 1))[c]
        st = pick("state", "") or "registered"
        if st in ("refused", "unreachable"):
            out.append((st, pick("reason", "")))
            continue
        res = pick("residual_mm", float("nan"))
        r = f"{res:.0f} mm" if res == res else "-"
        off = clocks.get(name, {}).get("time_offset_s")
        o = f", offset {float(off):+.3f} s" if off is not None else ""
        out.append((st, f"{r}, {pick('inlier_frames', 0)} frames, bias "
                        f"{1000 * pick('bias_m', 0.0):.0f} mm{o}"))
    return out


def coverage(result) -> list:
    faced = np.asarray(result.faced, dtype=bool)
    if faced.size == 0:
        return [0.0] * len(result.sensor_names)
    return [float(x) for x in faced.mean(axis=1)]


def write_settings(ob, take, result, paths, frame_start, *, keep_params=False):
    """Store the take's identity, summary and (unless ``keep_params``) the parameters the
    result was computed with on ``ob.skeleton_fusion``."""
    from ..fusion.params import SPEC
    s = ob.skeleton_fusion
    s.is_take = True
    s.take_name = take.name
    s.source = json.dumps([os.path.abspath(os.fspath(p)) for p in paths])
    s.joint_set = take.joint_set.name
    s.fps = float(take.fps)
    s.n_frames = int(result.n_frames)
    s.frame_start = int(frame_start)
    txt = summary_texts(result)
    s.residuals_text = txt["residuals"]
    s.warnings_text = txt["warnings"]
    cov = coverage(result)
    regs = registration_texts(result)
    used = {x.name: x.use for x in s.sensors}
    locks = {x.name: (x.lock_time_offset, x.time_offset_s) for x in s.sensors}
    clocks = (getattr(result, "sync", None) or {}).get("clocks", {})
    refused = (getattr(result, "sync", None) or {}).get("refused", {})
    s.sensors.clear()
    for cam in take.cameras:
        it = s.sensors.add()
        it.name = cam.name
        it.use = used.get(cam.name, cam.name in result.sensor_names)
        if cam.name in result.sensor_names:
            k = list(result.sensor_names).index(cam.name)
            it.coverage = cov[k]
            it.palette = B.palette_for(k)
            it.reg_state, it.reg_text = regs[k]
        else:
            it.coverage = 0.0
            it.palette = ""
            it.reg_state, it.reg_text = (("refused", refused[cam.name]) if cam.name in refused
                                         else ("not used", ""))
        # the clock in use (estimated, given or recorded); a locked value stays the user's
        lock, value = locks.get(cam.name, (False, 0.0))
        k = clocks.get(cam.name, {})
        it.lock_time_offset = lock
        it.time_offset_s = value if lock else float(k.get("time_offset_s", 0.0))
        it.clock_source = k.get("source", "")
    p = result.params
    # the exact values, so float32 fields map back to them (param_props.exact)
    ob["sf_params"] = json.dumps({q.name: getattr(p, q.name) for q in SPEC})
    if not keep_params:
        for q in SPEC:
            setattr(s, q.name, getattr(p, q.name))


# -- read, fuse, bake ---------------------------------------------------------------------------
def check_joint_set(take, expected: str):
    from ..fusion.errors import TakeError
    if expected != "AUTO" and take.joint_set.name != expected:
        raise TakeError(f"the take's joint set is {take.joint_set.name}, expected {expected} "
                        "(Import option 'Joint Set')", take.source)


def read_and_fuse(paths, params, progress=None, cancel=None, joint_set="AUTO"):
    """Read the take at ``paths``, check its joint set, fuse it. Returns (take, result).
    Never touches bpy, so it also runs in the modal import's worker thread."""
    from ..fusion.engine import fuse
    from ..fusion.readers import load_take
    take = load_take(paths)
    check_joint_set(take, joint_set)
    if progress is not None:
        progress(0.0, f"fusing {take.name}")
    return take, fuse(take, params, progress=progress, cancel=cancel)


def scene_rate_arrays(result, ratio: float):
    """(positions, source) of ``result`` at the scene's frames (resampled when ratio != 1)."""
    from ..fusion import scene_time
    return (scene_time.resample_linear(result.positions, ratio),
            scene_time.resample_nearest(result.source, ratio))


def bake_result(context, ob, result, take_name, frame_start):
    """(Re-)bake ``result`` onto fused armature ``ob`` keeping its rest pose and floor, at
    the scene's frames (``frame_ratio``), every frame or only the keys the motion needs
    (Lean Keys), and mark it with its fusion hash."""
    from ..fusion import armature as A
    from ..fusion import keyreduce
    s = ob.skeleton_fusion
    lengths = np.asarray(ob["sf_lengths"], dtype=np.float64)
    world = np.asarray(ob["sf_world"], dtype=np.float64).reshape(4, 4)
    positions, source = scene_rate_arrays(result, frame_ratio(ob))
    b = A.bake(positions, result.joint_set, lengths=lengths, world=world,
               residuals=bool(ob.get("sf_residuals", True)))
    plan = keyreduce.reduce_keys(b, s.key_tolerance_m) if s.lean_keys else None
    action, reused = B.write_action(ob, b, take_name, frame_start, plan=plan)
    s.n_frames_scene = int(b.n_frames)
    s.keys_text = (f"{plan.n_keys} of {plan.n_keys_full(b)} keys "
                   f"(within {plan.max_error * 1000:.2f} mm)" if plan is not None else
                   f"{b.n_frames} frames keyed")
    B.store_provenance(ob, result, frame_start, source=source)
    B.set_markers(context.scene, ob, source, list(result.sensor_names), frame_start,
                  mode=s.markers, min_frames=max(1, int(round(scene_fps(context.scene)
                                                             * B.MARKER_MIN_S))))
    B.colour_bones(ob, context.scene.frame_current)
    ob["sf_fusion_hash"] = fusion_hash(json.loads(s.source or "[]"), result.params)
    return b, action, reused


def _needs_files(entry, params) -> str:
    """Why the cached evidence cannot serve ``params`` ('' if it can)."""
    from ..fusion.params import IMAGE_PARAMS
    ev = entry["result"].evidence if entry else None
    if ev is None:
        return "the evidence cache was empty"
    if params.sensors and not set(params.sensors) <= set(ev.sensor_names):
        return "a sensor was enabled that the cached evidence lacks"
    changed = [n for n in IMAGE_PARAMS if getattr(params, n) != getattr(ev, n)]
    if changed:
        return f"{', '.join(changed)} changed (needs the images)"
    from ..fusion.engine.core import needs_face_search
    if needs_face_search(params, ev):
        return f"the {params.method} method needs the face search (the images)"
    sync = getattr(ev, "sync", None) or {}
    if sync and (sync.get("mode") != params.clock_sync
                 or sync.get("max_offset_s") != params.clock_max_offset_s
                 or sync.get("time_offsets") != [list(t) for t in params.time_offsets]):
        return "the clocks changed (another timeline)"
    return ""


def refuse_armature(context, ob):
    """Re-fuse and re-bake ``ob``: from the cached evidence when it serves the parameters,
    else from the take's files. Returns (result, how: 'cache' | 'files', seconds)."""
    from ..fusion.engine import refuse
    s = ob.skeleton_fusion
    t0 = time.perf_counter()
    params = params_from_settings(s)          # bad parameters: TakeError before any change
    paths = json.loads(s.source or "[]")
    entry = CACHE.get(fusion_hash(paths, params)) or latest(paths)
    why = _needs_files(entry, params)
    if why:
        take, result = read_and_fuse(paths, params)
    else:
        take, result = entry["take"], refuse(entry["result"], params)
    remember(paths, take, result)
    write_settings(ob, take, result, paths, s.frame_start, keep_params=True)
    bake_result(context, ob, result, s.take_name, s.frame_start)
    dt = time.perf_counter() - t0
    s.last_fuse = (f"re-fused from the cached evidence in {dt:.2f} s" if not why else
                   f"{why}: re-read and fused the take files in {dt:.1f} s")
    return result, ("files" if why else "cache"), dt


# -- failures -----------------------------------------------------------------------------------
class Rollback:
    """Names of the datablocks that exist now, so everything made later can be removed,
    plus the scene settings an import changes (frame range, fps, markers)."""

    def __init__(self, scene):
        self.names = {k: set(getattr(bpy.data, k).keys()) for k in ID_KINDS}
        self.scene = scene
        if scene is not None:
            self.frame = (scene.frame_start, scene.frame_end, scene.frame_current,
                          scene.render.fps, scene.render.fps_base)
            self.markers = [(m.name, m.frame) for m in scene.timeline_markers]

    def restore(self):
        for kind in reversed(ID_KINDS):
            coll = getattr(bpy.data, kind)
            for name in [n for n in coll.keys() if n not in self.names[kind]]:
                block = coll.get(name)
                if block is not None:
                    coll.remove(block)
        sc = self.scene
        if sc is None:
            return
        sc.frame_start, sc.frame_end = self.frame[0], self.frame[1]
        sc.render.fps, sc.render.fps_base = self.frame[3], self.frame[4]
        sc.frame_current = self.frame[2]
        if [(m.name, m.frame) for m in sc.timeline_markers] != self.markers:
            sc.timeline_markers.clear()
            for name, frame in self.markers:
                sc.timeline_markers.new(name, frame=frame)


INTERNAL = "Skeleton Fusion internal error, please report"


def fail(op, exc, rollback=None) -> set:
    """Report ``exc`` on operator ``op`` and undo what the run changed. A TakeError is the
    user's problem (its message); anything else is our bug (traceback on stderr)."""
    from ..fusion.errors import Cancelled, TakeError
    cleanup = getattr(op, "cleanup", None)
    for step in (cleanup, rollback.restore if rollback is not None else None):
        if step is None:
            continue
        try:
            step()
        except Exception:      # keep going: the report below matters more
            traceback.print_exc(file=sys.stderr)
    if isinstance(exc, Cancelled):
        op.report({'WARNING'}, "Cancelled: the scene is unchanged")
    elif isinstance(exc, TakeError):
        op.report({'ERROR'}, str(exc))
    else:
        print(f"{INTERNAL}, with this traceback:", file=sys.stderr)
        traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)
        short = f"{type(exc).__name__}: {exc}".splitlines()[0][:200]
        op.report({'ERROR'}, f"{INTERNAL}: {short} (traceback in the system console)")
    return {'CANCELLED'}


def guarded(method=None, *, rollback=True):
    """Decorator for an operator's ``execute``/``invoke``/``modal``: see the module docstring.
    An operator with a ``cleanup()`` method (a modal one's timer) has it called first.
    ``rollback=False`` skips the snapshot, for a method called many times a second that
    writes the scene only through a function with its own Rollback (the modal import)."""
    if method is None:
        return functools.partial(guarded, rollback=rollback)

    def call(self, context, *args):
        snap = Rollback(getattr(context, "scene", None)) if rollback else None
        try:
            return method(self, context, *args)
        except Exception as exc:
            return fail(self, exc, snap)
        except BaseException:
            if snap is not None:
                snap.restore()
            raise

    # Blender checks the argument count of these methods, so the wrapper keeps it
    if method.__code__.co_argcount == 2:
        def run(self, context):
            return call(self, context)
    else:
        def run(self, context, event):
            return call(self, context, event)
    return functools.wraps(method)(run)
