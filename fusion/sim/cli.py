"""``python -m fusion simulate``: a simulated multi-Kinect take with ground truth."""
from __future__ import annotations

import sys
import time

from ..errors import TakeError
from ..joints import JOINT_SETS
from .motion import BUILTINS
from .rig import PRESETS
from .sensor_model import DIFFICULTY, SensorModel


def add_arguments(p):
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--motion", metavar="FILE.bvh", help="a BVH motion capture file")
    src.add_argument("--builtin", choices=sorted(BUILTINS), help="a procedural motion")
    p.add_argument("-o", "--out", required=True, metavar="TAKE_DIR", help="output take folder")
    p.add_argument("--mapping", metavar="JSON", help="bone-name mapping for unknown BVH rigs")
    p.add_argument("--sensors", type=int, default=4, help="1-8 sensors (default 4)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--frames", type=int, default=None,
                   help="frames per sensor (default: 200 for builtins, the whole BVH clip)")
    p.add_argument("--joint-set", default="kinect_v1", choices=sorted(JOINT_SETS))
    p.add_argument("--difficulty", default="normal", choices=list(DIFFICULTY))
    p.add_argument("--preset", default="kinect_v1", choices=sorted(PRESETS),
                   help="sensor model: resolution, intrinsics, range, depth noise")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override one sensor-model parameter, e.g. --set glitch_rate=0.1 "
                        "(see docs/simulator.md)")
    p.add_argument("--no-depth", action="store_true", help="no depth frames")
    p.add_argument("--no-color", action="store_true", help="no colour frames")
    p.add_argument("--extrinsics", action="store_true",
                   help="write the true extrinsics into take.json (default: none, the "
                        "fusion registers the sensors itself)")
    p.add_argument("--radius", type=float, default=2.5, help="rig circle radius, m")
    p.add_argument("--height", type=float, default=1.0, help="sensor height, m")
    p.add_argument("--turn360", action="store_true",
                   help="add a smooth 360-degree turn of the actor over the take")
    p.add_argument("--turn", type=float, default=0.0, metavar="DEG",
                   help="add a smooth turn of the actor by DEG degrees over the take (e.g. "
                   "420; overrides --turn360)")
    p.add_argument("--in-place", action="store_true",
                   help="remove the motion's horizontal travel (a walk on the spot)")
    p.add_argument("--face-yaw", type=float, default=0.0,
                   help="the actor's initial facing, degrees (0: towards sensor 1)")
    p.add_argument("--center", default="0,0", metavar="X,Z",
                   help="where the actor's mean position is put, metres (default 0,0)")
    p.add_argument("--second-person", action="store_true",
                   help="a second person walks through the room for half the take")
    p.add_argument("--face-image", metavar="IMAGE",
                   help="face photo for the head (default: scikit-image's astronaut)")
    p.add_argument("--face-poster", action="store_true",
                   help="hang a face poster on a wall (a false positive for detectors)")
    p.add_argument("--image-scale", type=float, default=1.0,
                   help="shrink depth (and colour) images by this factor (0.05-1)")
    p.add_argument("--clock-offset", action="append", default=[], metavar="NAME=SECONDS",
                   help="camera NAME's clock runs SECONDS ahead of the shared one (its "
                        "timestamps rewritten; truth in ground_truth/clock.json; repeatable)")
    p.add_argument("--clock-drift", action="append", default=[], metavar="NAME=PPM",
                   help="camera NAME's clock runs PPM parts per million fast (-1000: a 30 fps "
                        "camera really running at 29.97; repeatable)")
    p.add_argument("--force", action="store_true", help="replace a non-empty TAKE_DIR")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _overrides(items) -> dict:
    types = {k: type(v) for k, v in SensorModel().as_dict().items()}
    out = {}
    for it in items:
        k, eq, v = it.partition("=")
        k = k.strip().replace("-", "_")
        if not eq or k not in types:
            raise TakeError(f"--set {it!r}: expected NAME=VALUE with NAME one of "
                            f"{', '.join(types)}")
        try:
            if types[k] is tuple:
                out[k] = tuple(float(x) for x in v.split(","))
                if len(out[k]) != 2:
                    raise ValueError
            else:
                out[k] = float(v)
        except ValueError:
            raise TakeError(f"--set {it!r}: expected a number"
                            + (" pair like 0.1,0.4" if types[k] is tuple else "")) from None
    return out


def _pair(text):
    try:
        x, z = (float(v) for v in text.split(","))
    except ValueError:
        raise TakeError(f"--center {text!r}: expected X,Z in metres, e.g. 0.5,-0.3") from None
    return x, z


def run(args) -> int:
    from . import simulate
    from .sensor_model import get_model
    model = get_model(args.difficulty, **_overrides(args.set))
    frames = args.frames if args.frames is not None else (200 if args.builtin else None)
    start = time.perf_counter()
    last = [0.0]

    def progress(frac, text):
        now = time.perf_counter()
        if args.quiet or (now - last[0] < 0.5 and frac < 1):
            return
        last[0] = now
        print(f"\r  {frac * 100:5.1f}%  {text:<30}", end="", file=sys.stderr, flush=True)

    info = simulate(args.out, args.builtin or args.motion, sensors=args.sensors,
                    seed=args.seed, frames=frames, joint_set=args.joint_set,
                    difficulty=args.difficulty, model=model, preset=args.preset,
                    depth=not args.no_depth, color=not args.no_color,
                    extrinsics=args.extrinsics, radius=args.radius, height=args.height,
                    turn360=args.turn360, in_place=args.in_place, face_yaw_deg=args.face_yaw,
                    turn_deg=args.turn,
                    center=_pair(args.center),
                    second_person=args.second_person, face_image=args.face_image,
                    face_poster=args.face_poster, image_scale=args.image_scale,
                    mapping=args.mapping, force=args.force, progress=progress)
    if not args.quiet:
        print(file=sys.stderr)
    if args.clock_offset or args.clock_drift:
        from .clock import shift_clocks, parse_assignments, MAX_OFFSET_S, MAX_DRIFT_PPM
        shift_clocks(info.take_dir,
                     parse_assignments(args.clock_offset, "--clock-offset", MAX_OFFSET_S),
                     parse_assignments(args.clock_drift, "--clock-drift", MAX_DRIFT_PPM))
    for n in info.notes:
        print(f"note: {n}", file=sys.stderr)
    for w in info.warnings:
        print(f"warning: {w}", file=sys.stderr)
    dt = time.perf_counter() - start
    print(f"wrote {info.take_dir}: {len(info.cameras)} sensors x {info.frames} frames at "
          f"{info.fps:g} fps ({info.joint_set}), ground truth in "
          f"{info.take_dir}/ground_truth ({dt:.1f} s)")
    return 0
