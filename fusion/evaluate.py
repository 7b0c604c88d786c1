"""Grade a fused skeleton against the simulator's ground truth.

    python -m fusion evaluate FUSED.csv TAKE_DIR [--json OUT]

Metrics (``evaluate_positions``), all over the joint-frames where both the prediction and the
truth exist:

- ``mpjpe_mm``: mean per-joint position error after ONE rigid alignment (Kabsch, rotation +
  translation, no scale) of the whole sequence onto the truth. The fusion's world frame is
  its reference camera's, so a global rigid alignment is needed and fair; one per sequence
  (not per frame) keeps a drifting or jumping world frame visible in the error.
- ``mpjpe_raw_mm``: the same without any alignment (meaningful when both share a frame).
- ``pa_mpjpe_mm``: per-frame Procrustes (rotation, translation and scale per frame): the
  pose error alone.
- ``p95_mm``: 95th percentile of the aligned per-joint errors.
- ``groups_mm`` / ``joints_mm``: aligned MPJPE per joint group (fusion.joints.GROUPS) and
  per joint.
- ``lr_swap_fraction``: fraction of frames whose arm/leg joints lie closer to the truth with
  left and right exchanged than as labelled.
- ``jitter_mps2``: mean |acceleration - true acceleration| (m/s^2, second differences at the
  output rate) over joints valid in three consecutive frames.
- ``coverage``: fraction of the truth's joint-frames that have a predicted position.

``evaluate_take`` reports the fused result next to every single sensor (its raw actor
skeleton put on the take's timeline and mapped to the world with the TRUE rig) and their
naive average, so every report reads "fused vs best single sensor".
"""
from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass

import numpy as np

from .errors import TakeError
from .joints import GROUPS, JointSet, get_joint_set
from .rigid import kabsch

MAX_GT_BYTES = 2_000_000_000
GT_HEADER = ["frame", "timestamp_us", "joint", "x", "y", "z"]


@dataclass
class GroundTruth:
    joint_set: JointSet
    timestamps_us: np.ndarray     # (N,) int64, strictly increasing, the cameras' clock
    positions: np.ndarray         # (N, J, 3) world, metres, y up
    rig: dict                     # rig.json
    folder: str                   # the ground_truth folder

    @property
    def camera_names(self) -> list:
        return [c["name"] for c in self.rig.get("cameras", [])]

    def camera_to_world(self, name: str) -> np.ndarray:
        for c in self.rig.get("cameras", []):
            if c.get("name") == name:
                return np.asarray(c["cam_to_world"], np.float64)
        raise TakeError(f"no camera {name!r} in the ground truth rig (cameras: "
                        f"{', '.join(self.camera_names)})", os.path.join(self.folder, "rig.json"))

    def at(self, timestamps_us) -> np.ndarray:
        """(T, J, 3) truth linearly interpolated at ``timestamps_us``; NaN outside its span."""
        ts = np.asarray(timestamps_us, np.float64)
        src = self.timestamps_us.astype(np.float64)
        N = len(src)
        out = np.full((len(ts),) + self.positions.shape[1:], np.nan)
        if N == 0:
            return out
        inside = (ts >= src[0]) & (ts <= src[-1])
        if N == 1:
            out[inside] = self.positions[0]
            return out
        i = np.clip(np.searchsorted(src, ts[inside], side="right") - 1, 0, N - 2)
        w = ((ts[inside] - src[i]) / (src[i + 1] - src[i]))[:, None, None]
        out[inside] = self.positions[i] * (1 - w) + self.positions[i + 1] * w
        return out

    def frames(self, name: str) -> dict:
        """The simulator's per-frame record of camera ``name`` (``<name>_frames.csv``)."""
        p = os.path.join(self.folder, f"{name}_frames.csv")
        try:
            with open(p, newline="", encoding="utf-8") as f:
                rows = list(csv.reader(f))
        except OSError as e:
            raise TakeError(f"cannot read: {e.strerror}", p) from None
        if not rows:
            raise TakeError("empty file", p)
        head = rows[0]
        try:
            cols = np.array([[float(v) for v in r] for r in rows[1:]]).reshape(-1, len(head))
        except ValueError:
            raise TakeError("expected numbers in every column", p) from None
        return {h: cols[:, k] for k, h in enumerate(head)}


def _gt_folder(path) -> str:
    path = os.fspath(path)
    if os.path.isfile(path):
        path = os.path.dirname(path)
    if os.path.isdir(os.path.join(path, "ground_truth")):
        path = os.path.join(path, "ground_truth")
    if not os.path.isfile(os.path.join(path, "joints.csv")):
        raise TakeError("no ground truth here (expected a simulated take folder or its "
                        "ground_truth folder with joints.csv and rig.json)", path)
    return path


def load_ground_truth(path) -> GroundTruth:
    """Read ``ground_truth/joints.csv`` and ``rig.json`` of a simulated take (``path``: the
    take folder or its ground_truth folder)."""
    folder = _gt_folder(path)
    rp = os.path.join(folder, "rig.json")
    try:
        if os.path.getsize(rp) > 50_000_000:
            raise TakeError("rig.json is larger than 50 MB", rp)
        with open(rp, encoding="utf-8") as f:
            rig = json.load(f)
    except FileNotFoundError:
        raise TakeError("missing rig.json beside joints.csv", rp) from None
    except (OSError, ValueError) as e:
        raise TakeError(f"not a readable JSON file ({e})", rp) from None
    if not isinstance(rig, dict) or not isinstance(rig.get("cameras"), list):
        raise TakeError("expected an object with a 'cameras' list", rp)
    for k, c in enumerate(rig["cameras"]):
        try:
            T = np.asarray(c["cam_to_world"], np.float64)
            ok = T.shape == (4, 4) and np.isfinite(T).all() and isinstance(c["name"], str)
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            raise TakeError("expected 'name' and a 4x4 numeric 'cam_to_world'", rp,
                            f"cameras[{k}]")
    js = get_joint_set(rig.get("joint_set"))
    jp = os.path.join(folder, "joints.csv")
    if os.path.getsize(jp) > MAX_GT_BYTES:
        raise TakeError(f"joints.csv is larger than {MAX_GT_BYTES} bytes", jp)
    J = len(js)
    frames, stamps, pos = [], [], []
    try:
        with open(jp, newline="", encoding="utf-8") as f:
            r = csv.reader(f)
            head = next(r, None)
            if head is None or [h.strip() for h in head] != GT_HEADER:
                raise TakeError(f"header is {head}, expected {','.join(GT_HEADER)}", jp,
                                "line 1")
            for n, row in enumerate(r, start=2):
                if len(row) != 6:
                    raise TakeError(f"{len(row)} columns, expected 6", jp, f"line {n}")
                j = js.index.get(row[2])
                if j is None:
                    raise TakeError(f"unknown joint {row[2]!r} for {js.name}", jp, f"line {n}")
                k = (n - 2) % J
                if j != k:
                    raise TakeError(f"joint {row[2]!r} out of order (expected "
                                    f"{js.names[k]}: all joints of a frame in SDK order)",
                                    jp, f"line {n}")
                try:
                    fr, ts = int(row[0]), int(row[1])
                    xyz = (float(row[3]), float(row[4]), float(row[5]))
                except ValueError:
                    raise TakeError("frame/timestamp must be integers, x,y,z numbers", jp,
                                    f"line {n}") from None
                if not all(math.isfinite(v) for v in xyz):
                    raise TakeError("non-finite position", jp, f"line {n}")
                if k == 0:
                    frames.append(fr)
                    stamps.append(ts)
                elif fr != frames[-1] or ts != stamps[-1]:
                    raise TakeError("frame/timestamp changes inside a frame's joints", jp,
                                    f"line {n}")
                pos.append(xyz)
    except (UnicodeDecodeError, csv.Error) as e:
        raise TakeError(f"not a readable CSV ({e})", jp) from None
    if len(pos) % J:
        raise TakeError(f"the last frame has {len(pos) % J} of {J} joints", jp)
    ts = np.asarray(stamps, np.int64)
    if len(ts) > 1 and not (np.diff(ts) > 0).all():
        raise TakeError("timestamps must increase strictly from frame to frame", jp)
    P = np.asarray(pos, np.float64).reshape(-1, J, 3)
    return GroundTruth(js, ts, P, rig, folder)


# ----------------------------------------------------------------------------------------
# Alignment

def _apply(R, t, s, P):
    return s[..., None, None] * np.einsum("...ij,...nj->...ni", R, P) + t[..., None, :]


# ----------------------------------------------------------------------------------------
# Metrics

def evaluate_positions(pred, truth, joint_set: JointSet, fps: float = 30.0) -> dict:
    """Metrics of predicted positions (T, J, 3) against the truth (T, J, 3), world metres,
    NaN where absent. See the module docstring; distances in mm, jitter in m/s^2."""
    pred = np.asarray(pred, np.float64)
    truth = np.asarray(truth, np.float64)
    if pred.shape != truth.shape or pred.ndim != 3 or pred.shape[2] != 3 \
            or pred.shape[1] != len(joint_set):
        raise TakeError(f"prediction {pred.shape} and truth {truth.shape} must both be "
                        f"(T, {len(joint_set)}, 3) for {joint_set.name}")
    have_t = np.isfinite(truth).all(-1)
    have_p = np.isfinite(pred).all(-1)
    valid = have_t & have_p
    T, J = valid.shape
    out = dict(frames=int(T), joint_frames=int(have_t.sum()),
               coverage=float(valid.sum() / max(have_t.sum(), 1)))
    nan = float("nan")
    if valid.sum() < 3:
        out.update(mpjpe_mm=nan, mpjpe_raw_mm=nan, pa_mpjpe_mm=nan, p95_mm=nan,
                   groups_mm={g: nan for g in GROUPS},
                   joints_mm={n: nan for n in joint_set.names}, lr_swap_fraction=nan,
                   jitter_mps2=nan, alignment=None)
        return out
    raw = np.linalg.norm(pred - truth, axis=-1)
    out["mpjpe_raw_mm"] = float(raw[valid].mean() * 1000)
    R, t, s = kabsch(pred.reshape(-1, 3), truth.reshape(-1, 3), valid.reshape(-1).astype(float))
    al = _apply(R, t, s, pred.reshape(-1, 3)).reshape(pred.shape)
    err = np.linalg.norm(al - truth, axis=-1)
    e = err[valid]
    out["mpjpe_mm"] = float(e.mean() * 1000)
    out["p95_mm"] = float(np.percentile(e, 95) * 1000)
    ang = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    out["alignment"] = dict(rotation_deg=ang, translation_m=[float(x) for x in t])
    per_joint = np.where(valid, err, 0).sum(0) / np.maximum(valid.sum(0), 1) * 1000
    out["joints_mm"] = {n: (float(per_joint[j]) if valid[:, j].any() else nan)
                        for j, n in enumerate(joint_set.names)}
    out["groups_mm"] = {}
    for g in GROUPS:
        idx = list(joint_set.groups[g])
        m = valid[:, idx]
        out["groups_mm"][g] = float(err[:, idx][m].mean() * 1000) if m.any() else nan
    # per-frame Procrustes (with scale), frames with at least 3 valid joints
    ok = valid.sum(1) >= 3
    if ok.any():
        Rf, tf, sf = kabsch(pred[ok], truth[ok], valid[ok].astype(float), scale=True)
        alf = _apply(Rf, tf, sf, np.nan_to_num(pred[ok]))
        ef = np.linalg.norm(alf - truth[ok], axis=-1)
        out["pa_mpjpe_mm"] = float(ef[valid[ok]].mean() * 1000)
    else:
        out["pa_mpjpe_mm"] = nan
    # left/right swaps: the lateral joints closer to the truth mirrored than as labelled
    mir = np.array(joint_set.mirror)
    lat = np.flatnonzero(mir != np.arange(J))
    vl = valid[:, lat] & valid[:, mir[lat]]
    d_ok = np.where(vl, err[:, lat], 0).sum(1)
    d_sw = np.where(vl, np.linalg.norm(al[:, lat] - truth[:, mir[lat]], axis=-1), 0).sum(1)
    judged = vl.sum(1) >= 4
    out["lr_swap_fraction"] = float((d_sw < d_ok)[judged].mean()) if judged.any() else nan
    # jitter: second differences against the truth's
    if T >= 3:
        acc_p = al[2:] - 2 * al[1:-1] + al[:-2]
        acc_t = truth[2:] - 2 * truth[1:-1] + truth[:-2]
        v3 = valid[2:] & valid[1:-1] & valid[:-2]
        da = np.linalg.norm(acc_p - acc_t, axis=-1)[v3] * fps * fps
        out["jitter_mps2"] = float(da.mean()) if da.size else nan
    else:
        out["jitter_mps2"] = nan
    return out


def _fused_arrays(fused, js):
    """(timestamps_us, positions) from a fused.csv path, a FusionResult or a pair."""
    if isinstance(fused, (str, os.PathLike)):
        from .fused_csv import read_fused_csv
        ts, pos, _ = read_fused_csv(fused, js)
        return ts, pos, None
    if hasattr(fused, "positions") and hasattr(fused, "timestamps_us"):
        return (np.asarray(fused.timestamps_us), np.asarray(fused.positions),
                getattr(fused, "fps", None))
    try:
        ts, pos = fused
    except (TypeError, ValueError):
        raise TakeError("fused must be a fused.csv path, a FusionResult or "
                        "(timestamps_us, positions)") from None
    return np.asarray(ts), np.asarray(pos, np.float64), None


def fused_quality(fused, pos, js, fps) -> dict:
    """The quality figures that need no ground truth (fusion.cleanup.quality): the fusion's
    own summary where ``fused`` is a robust FusionResult; otherwise what the positions alone
    tell (jitter, bone-length variation, foot skate over detected contacts; no inter-sensor
    disagreement without the sensors)."""
    summ = getattr(fused, "quality_summary", None)
    if summ is not None:
        return summ
    from .cleanup import feet as FT
    from .cleanup.quality import quality, summarise
    from .engine.robust.orientation import estimate_up
    pos = np.asarray(pos, np.float64)
    ok = np.isfinite(pos).all(axis=(1, 2))
    if ok.sum() < 3:
        return {}
    p = pos[ok]
    up = estimate_up(p[None], np.isfinite(p).all(-1)[None], js)
    contact, _ = FT.detect_contacts(p, js, fps, up)
    q = quality(p, js, fps, disagreement_m=np.full(p.shape[:2], np.nan), contact=contact,
                up=up)
    out = summarise(q, js, contact=contact)
    out.pop("disagreement_per_joint_mm", None)
    out["disagreement_mm"] = None
    return out


def evaluate_take(fused, take_dir, *, sensors: bool = True) -> dict:
    """Report for a fused result (fused.csv path, FusionResult or (timestamps_us,
    positions (T, J, 3))) against the ground truth of the simulated take ``take_dir``."""
    gt = load_ground_truth(take_dir)
    js = gt.joint_set
    ts, pos, fps = _fused_arrays(fused, js)
    if pos.ndim != 3 or pos.shape[1:] != (len(js), 3) or len(ts) != len(pos):
        raise TakeError(f"fused positions {pos.shape} with {len(ts)} timestamps, expected "
                        f"(T, {len(js)}, 3)")
    if fps is None:
        fps = float(np.median(1e6 / np.diff(ts))) if len(ts) > 1 else 30.0
    report = dict(joint_set=js.name, ground_truth=gt.folder,
                  fused=evaluate_positions(pos, gt.at(ts), js, fps),
                  quality=fused_quality(fused, pos, js, fps))
    take_dir = os.path.dirname(gt.folder)
    if sensors and not os.path.isfile(os.path.join(take_dir, "take.json")):
        report["sensors_skipped"] = f"no take.json beside {gt.folder}"
        sensors = False
    if sensors:
        from .readers import load_take
        take = load_take(take_dir)
        tl = take.timeline
        tts = tl.timestamps_us
        truth = gt.at(tts)
        per, worlds = {}, []
        for c, cam in enumerate(take.cameras):
            cam.skeleton.pick_actor()
            p, _, _ = take.aligned(c)
            T = gt.camera_to_world(cam.name)
            w = p @ T[:3, :3].T + T[:3, 3]
            worlds.append(w)
            per[cam.name] = evaluate_positions(w, truth, js, take.fps)
        report["sensors"] = per
        finite = [k for k, v in per.items() if np.isfinite(v["mpjpe_mm"])]
        report["best_sensor"] = best = (min(finite, key=lambda k: per[k]["mpjpe_mm"])
                                        if finite else None)
        if best is not None:
            # Like for like: the fused result on exactly the joint-frames the best sensor
            # covers. The fused output also fills frames that sensor lost (dropped frames,
            # joints it did not track), which the sensor's own MPJPE never pays for.
            names = [cam.name for cam in take.cameras]
            has_b = np.isfinite(worlds[names.index(best)]).all(-1)          # (T_take, J)
            k = np.clip(np.searchsorted(tts, ts), 0, len(tts) - 1)
            k0 = np.clip(k - 1, 0, len(tts) - 1)
            k = np.where(np.abs(tts[k0] - ts) < np.abs(tts[k] - ts), k0, k)
            near = np.abs(tts[k] - ts) <= 0.5e6 / take.fps
            mask = has_b[k] & near[:, None]
            report["fused_on_best_frames"] = evaluate_positions(
                np.where(mask[..., None], pos, np.nan), gt.at(ts), js, fps)
        with np.errstate(invalid="ignore"):
            W = np.stack(worlds)
            cnt = np.isfinite(W).all(-1).sum(0)
            avg = np.where((cnt > 0)[..., None], np.nansum(W, 0) / np.maximum(cnt, 1)[..., None],
                           np.nan)
        report["average"] = evaluate_positions(avg, truth, js, take.fps)
    return report


# ----------------------------------------------------------------------------------------
# CLI

def add_arguments(p):
    p.add_argument("fused", help="fused.csv written by `python -m fusion fuse`")
    p.add_argument("ground_truth", help="the simulated take folder (or its ground_truth "
                   "folder)")
    p.add_argument("--json", metavar="OUT", help="also write the report as JSON")
    p.add_argument("--no-sensors", action="store_true",
                   help="skip the single-sensor baselines")


def _fmt(v, pct=False):
    if v is None or not np.isfinite(v):
        return "-"
    return f"{v * 100:.1f}%" if pct else f"{v:.1f}"


def format_report(rep: dict) -> str:
    cols = ("MPJPE", "PA-MPJPE", "P95", "raw", "L/R swap", "jitter", "coverage")
    rows = [("fused", rep["fused"])]
    best = rep.get("best_sensor")
    if best:
        rows.append((f"best single ({best})", rep["sensors"][best]))
    if "average" in rep:
        rows.append(("naive average", rep["average"]))
    for k, v in rep.get("sensors", {}).items():
        rows.append((f"  {k}", v))
    w = max(len(r[0]) for r in rows) + 2
    out = [f"{'':<{w}}" + "".join(f"{c:>10}" for c in cols) + "   (mm; jitter m/s^2)"]
    for name, m in rows:
        out.append(f"{name:<{w}}" + "".join(f"{x:>10}" for x in (
            _fmt(m["mpjpe_mm"]), _fmt(m["pa_mpjpe_mm"]), _fmt(m["p95_mm"]),
            _fmt(m["mpjpe_raw_mm"]), _fmt(m["lr_swap_fraction"], True),
            _fmt(m["jitter_mps2"]), _fmt(m["coverage"], True))))
    if best:
        f, b = rep["fused"]["mpjpe_mm"], rep["sensors"][best]["mpjpe_mm"]
        if np.isfinite(f) and np.isfinite(b) and b > 0:
            out.append(f"fused vs best single sensor ({best}): MPJPE {f:.1f} vs {b:.1f} mm "
                       f"({(f - b) / b * 100:+.0f} %)")
        fb = rep.get("fused_on_best_frames", {}).get("mpjpe_mm", float("nan"))
        if np.isfinite(fb) and np.isfinite(b) and b > 0:
            out.append(f"  on {best}'s own joint-frames only: fused {fb:.1f} vs {b:.1f} mm "
                       f"({(fb - b) / b * 100:+.0f} %)")
    q = rep.get("quality") or {}
    if q:
        g = lambda k, s="mean": (q.get(k) or {}).get(s)       # noqa: E731
        bs = [v for v in (q.get("bone_std_mm") or {}).values() if v is not None]
        out.append("quality without ground truth: disagreement "
                   f"{_fmt(g('disagreement_mm'))} mm, jitter {_fmt(g('jitter_mps2'))} m/s^2, "
                   f"bone length std max {_fmt(max(bs) if bs else None)} mm, foot skate in "
                   f"contact {_fmt(q.get('skate_in_contact_mm_per_frame'))} mm/frame, "
                   f"filled {_fmt(q.get('filled_fraction'), True)}")
    if rep.get("sensors_skipped"):
        out.append(f"single sensors skipped: {rep['sensors_skipped']}")
    g = rep["fused"].get("groups_mm", {})
    out.append("fused per group (mm): " + ", ".join(f"{k} {_fmt(v)}" for k, v in g.items()))
    return "\n".join(out)


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def run(args) -> int:
    rep = evaluate_take(args.fused, args.ground_truth, sensors=not args.no_sensors)
    print(format_report(rep))
    if args.json:
        from .outpath import Protected, atomic_output, check_output
        # an earlier report is replaced (as always), but never an input of the evaluation
        protect = Protected(files=[args.fused] + _files_of(args.ground_truth),
                            folders=[args.ground_truth])
        check_output(args.json, force=True, protect=protect, what="report")
        with atomic_output(args.json, "w", what="report") as f:
            json.dump(_clean(rep), f, indent=2)
            f.write("\n")
    return 0


def _files_of(folder):
    """The files at the top of a take folder and of its ground_truth folder."""
    out = []
    for d in (folder, os.path.join(folder, "ground_truth")):
        try:
            out += [e.path for e in os.scandir(d) if e.is_file()]
        except OSError:
            pass
    return out
