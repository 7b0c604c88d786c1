"""Mutational fuzzing of every reader and of ``fuse`` end to end (``make fuzz``).

    python tools/fuzz.py [--n 10000] [--targets take_json,skeleton_csv,...] [--workers 2]
                         [--timeout 10] [--budget-s 0] [--out fuzz_out] [--seed 0]
    python tools/fuzz.py --one TARGET INDEX      # rerun one input in this process

Targets: ``take_json``, ``skeleton_csv``, ``depth_png``, ``ntu``, ``azure``; ``--n`` (or
``$FUZZ_N``, default 10,000) inputs each. Input *i* of a target is a pure function of
(``--seed``, target, *i*): a seed file chosen from the corpus, mutated by 1-3 operations
(byte flips, truncation, deletions, splices with another seed, interesting integers and
strings, plus format-aware ones: JSON values replaced/removed/added for take.json and Azure,
lines and fields for CSV and NTU, PNG chunks re-lengthed, re-typed, dropped, duplicated,
their IHDR fields or inflated rows changed with valid CRCs). So any finding can be rebuilt.

Seed corpus: small takes written by the simulator (``python -m fusion simulate`` into a
temporary folder) and, where present, the real data of ``../shared/data`` (or
``$SKELETON_FUSION_DATA``): ``nwucla/`` and ``second_model/`` takes, ``ntu/`` and ``ntu3/``
files, ``rgbd/`` depth frames, each cut to a few frames so one input costs milliseconds.
Azure Kinect JSON seeds are converted from simulated azure_kinect skeletons.

Each input goes through the reader (load, the inspect summary, a frame read per camera) and
then end to end through the CLI: ``fuse TAKE -o out/fused.csv --report out/report.json
--force``. Expected: the reader returns or raises TakeError; the CLI exits 0, or 2 with
exactly one ``error:`` line on stderr. Also checked after every input: no file of the take
changed, no temporary left in the output folder or the take.

Workers are subprocesses (``--workers``, default 2) with an address-space limit
(RLIMIT_AS: what they hold after start-up + ``--alloc-mb``, default 600 MB, so a giant
allocation fails loudly instead of swapping); an input running longer than ``--timeout``
seconds (default 10) is a hang: the worker is killed and replaced. Peak memory is the
largest sum of resident set sizes of this process and its workers, sampled every 0.2 s,
next to each worker's own ru_maxrss.

Findings (unexpected exceptions, hangs, worker crashes, multi-line messages, changed inputs,
stray temporaries, memory jumps) are saved with a reproducer under ``OUT/repro/``; the
summary goes to stdout and ``OUT/summary.json``. Exit status 1 if anything was found.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import select
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import zlib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TARGETS = ("take_json", "skeleton_csv", "depth_png", "ntu", "azure")
DATA = os.environ.get("SKELETON_FUSION_DATA", os.path.join(os.path.dirname(ROOT), "shared",
                                                           "data"))
MAX_INPUT = 256 << 10            # mutations never grow an input past this

# ---------------------------------------------------------------------------------------
# interesting values

INT_EDGES = [0, 1, -1, 2, 7, 8, 16, 24, 25, 32, 64, 255, 256, 4096, 65535, 65536,
             2 ** 31 - 1, 2 ** 31, 2 ** 32, 2 ** 53 + 1, 2 ** 63 - 1, 2 ** 63, 2 ** 64,
             -2 ** 63, -2 ** 63 - 1, 10 ** 17, 10 ** 18, 1_000_000_000, 12_000_001]
NASTY = [b"nan", b"NaN", b"-nan", b"inf", b"-inf", b"Infinity", b"1e999", b"-1e999", b"1e-999",
         b"-0", b"0x10", b"1_000", b"\xd9\xa1\xd9\xa2", b" ", b"", b",", b",,", b",,,,", b"\n",
         b"\r\n", b"\r", b"\x00", b"\xff\xfe", b"\xef\xbb\xbf", b"\"", b"'", b"{", b"}", b"[",
         b"]", b"..", b"../..", b"/etc/passwd", b"/dev/zero", b"C:\\x", b"\\", b"{frame}",
         b"{frame:06d\n}", b"{frame.__class__}", b"{frame:99999999d}", b"{0}", b"{frame!r}",
         b"cam1\n", b"true", b"null", b"HEAD", b"SpineBase", b"Nose", b"9" * 400,
         b"-" + b"9" * 400, b"1" * 5000, b"1." + b"0" * 400]
JSON_VALUES = [None, True, False, 0, -1, 0.5, -0.0, 1e308, -1e308, 5e-324, "", "x", "cam1\n",
               "../x", "/dev/zero", "{frame:06d}", "{frame:06d\n}.png", "a/{frame}.png",
               [], {}, [[]], [0, 0, 0, 1], [[1, 0, 0, 0]] * 4, "multi-kinect-take",
               "kinect_v1", "kinect_v2", "azure_kinect", 30, 30.0, 1]


def _json_interesting(rng):
    r = rng.random()
    if r < 0.3:
        return rng.choice(INT_EDGES) * rng.choice((1, 1, -1))
    if r < 0.4:
        return int("9" * rng.choice((19, 20, 21, 309, 400, 4000)))
    if r < 0.5:
        return rng.choice((float("nan"), float("inf"), -float("inf"), 1e300, -1e-300))
    if r < 0.6:   # nesting (bounded: the known 100k-deep case is in the regression tests)
        v = rng.choice(JSON_VALUES)
        for _ in range(rng.choice((2, 50, 2000))):
            v = [v]
        return v
    if r < 0.65:
        return [rng.choice(JSON_VALUES)] * rng.choice((3, 25, 32, 33, 1000))
    return rng.choice(JSON_VALUES)


# ---------------------------------------------------------------------------------------
# mutators: bytes, JSON, lines, PNG chunks

def m_bytes(data, rng, others):
    n = len(data)
    op = rng.randrange(8)
    p = rng.randrange(n + 1) if n else 0
    if op == 0 and n:                                     # byte set
        p = min(p, n - 1)
        return data[:p] + bytes([rng.randrange(256)]) + data[p + 1:]
    if op == 1 and n:                                     # bit flip
        p = min(p, n - 1)
        return data[:p] + bytes([data[p] ^ (1 << rng.randrange(8))]) + data[p + 1:]
    if op == 2:                                           # truncate
        return data[:p]
    if op == 3:                                           # delete a range
        return data[:p] + data[p + rng.choice((1, 2, 8, 64, 512)):]
    if op == 4:                                           # insert a nasty token
        return data[:p] + rng.choice(NASTY) + data[p:]
    if op == 5:                                           # integer edge as text
        return data[:p] + str(rng.choice(INT_EDGES)).encode() + data[p:]
    if op == 6 and n:                                     # duplicate a range
        q = min(n, p + rng.choice((1, 16, 256, 4096)))
        return data[:q] + data[p:q] + data[q:]
    other = rng.choice(others) if others else data        # splice with another seed
    q = rng.randrange(len(other) + 1)
    return data[:p] + other[q:]


def _paths(node, path=()):
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, path + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node[:64]):
            yield from _paths(v, path + (i,))


def m_json(data, rng, others):
    try:
        doc = json.loads(data)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return m_bytes(data, rng, others)
    nodes = list(_paths(doc))
    path, node = rng.choice(nodes)
    op = rng.randrange(9)
    if op >= 6:
        # plausible edits that keep a file loadable, so the fusion sees odd but valid takes:
        # numbers nudged, optional keys dropped, keys reordered
        nums = [(p, v) for p, v in nodes if p and isinstance(v, (int, float))
                and not isinstance(v, bool)]
        if op == 6 and nums:
            p, v = rng.choice(nums)
            parent = doc
            for k in p[:-1]:
                parent = parent[k]
            parent[p[-1]] = type(v)(v * rng.choice((0.5, 0.99, 1.01, 2, -1))) if v else 1
        elif op == 7:
            opt = [(p, v) for p, v in nodes if p and p[-1] in (
                "depth", "color", "extrinsics", "depth_intrinsics", "color_intrinsics",
                "depth_to_color", "camera_calibration", "joint_confidences", "frame_id")]
            if opt:
                p, _ = rng.choice(opt)
                parent = doc
                for k in p[:-1]:
                    parent = parent[k]
                del parent[p[-1]]
        elif isinstance(doc, dict):
            items = list(doc.items())
            rng.shuffle(items)
            doc = dict(items)
        return json.dumps(doc, indent=rng.choice((None, 1, 2))).encode()
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if not path:
        doc = _json_interesting(rng) if op == 0 else doc
    elif op <= 1:                                        # replace the value
        parent[path[-1]] = _json_interesting(rng)
    elif op == 2:                                        # delete it
        del parent[path[-1]]
    elif op == 3 and isinstance(node, dict):             # add an unknown / known key
        node[rng.choice(("zz", "name", "fps", "frames", "bodies", "depth", "color",
                         "extrinsics", "body_id", "skeleton"))] = _json_interesting(rng)
    elif op == 4 and isinstance(node, list) and node:    # duplicate / drop list items
        if rng.random() < 0.5:
            node.append(node[rng.randrange(len(node))])
        else:
            del node[rng.randrange(len(node)):]
    else:                                                # type swap
        parent[path[-1]] = (str(node) if not isinstance(node, str) else
                            rng.choice((0, [node], {"x": node})))
    try:
        text = json.dumps(doc, indent=rng.choice((None, 1)), allow_nan=True)
    except (ValueError, RecursionError):
        return m_bytes(data, rng, others)
    if rng.random() < 0.1:   # a literal the json module never writes (huge exponent)
        text = text.replace("1e+300", "1e999", 1)
    return text.encode()


def m_lines(data, rng, others, sep=None):
    lines = data.split(b"\n")
    n = len(lines)
    i = rng.randrange(n)
    op = rng.randrange(8)
    if op == 0:
        del lines[i]
    elif op == 1:
        lines.insert(i, lines[rng.randrange(n)])
    elif op == 2:
        j = rng.randrange(n)
        lines[i], lines[j] = lines[j], lines[i]
    elif op == 3:
        lines.insert(i, b"")
    elif op == 4:
        return b"\r\n".join(lines)
    else:                                                # a field
        s = b"," if sep is None and b"," in lines[i] else (sep or b" ")
        f = lines[i].split(s)
        k = rng.randrange(len(f))
        if op == 5:
            f[k] = rng.choice(NASTY) if rng.random() < 0.6 else str(
                rng.choice(INT_EDGES)).encode()
        elif op == 6:
            f.insert(k, rng.choice((b"0", b"1", b"", b"2")))
        else:
            del f[k]
        lines[i] = s.join(f)
    return b"\n".join(lines)


def _chunk(ctype, body):
    return struct.pack(">I4s", len(body), ctype) + body + struct.pack(
        ">I", zlib.crc32(ctype + body))


def _split_png(data):
    out, i = [], 8
    while i + 12 <= len(data):
        n, t = struct.unpack(">I4s", data[i:i + 8])
        if i + 12 + n > len(data):
            break
        out.append([t, data[i + 8:i + 8 + n], data[i + 8 + n:i + 12 + n]])
        i += 12 + n
    return out


def m_png(data, rng, others):
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        return m_bytes(data, rng, others)
    ch = _split_png(data)
    if not ch:
        return m_bytes(data, rng, others)
    op = rng.randrange(9)
    k = rng.randrange(len(ch))
    fix_crc = rng.random() < 0.8
    if op == 0:                                    # a declared length (CRC left alone)
        t, b, c = ch[k]
        length = rng.choice((0, 1, len(b) + 1, len(b) - 1, 2 ** 31 - 1, 2 ** 32 - 1,
                             len(data), rng.randrange(2 ** 31)))
        raw = b"".join(struct.pack(">I4s", len(x[1]) if j != k else max(0, length), x[0])
                       + x[1] + x[2] for j, x in enumerate(ch))
        return data[:8] + raw
    if op == 1:                                    # chunk type
        ch[k][0] = rng.choice((b"IDAT", b"IEND", b"IHDR", b"PLTE", b"acTL", b"fcTL",
                               b"fdAT", b"ABCD", b"tEXt", b"iCCP", b"\x00\x00\x00\x00"))
    elif op == 2:                                  # drop
        del ch[k]
    elif op == 3:                                  # duplicate
        ch.insert(k, list(ch[k]))
    elif op == 4:                                  # swap order
        j = rng.randrange(len(ch))
        ch[k], ch[j] = ch[j], ch[k]
    elif op == 5:                                  # insert a chunk
        t = rng.choice((b"tEXt", b"acTL", b"fcTL", b"ABCD", b"IDAT", b"PLTE", b"gAMA",
                        b"sBIT", b"iCCP", b"zTXt"))
        ch.insert(k, [t, bytes(rng.randrange(256) for _ in range(rng.choice((0, 4, 8, 26,
                                                                            100)))), b""])
    elif op == 6 and ch[0][0] == b"IHDR" and len(ch[0][1]) == 13:   # IHDR fields
        f = list(struct.unpack(">IIBBBBB", ch[0][1]))
        j = rng.randrange(7)
        f[j] = rng.choice((0, 1, 2, 3, 4, 6, 8, 16, 255) if j >= 2 else
                          (0, 1, f[j] - 1, f[j] + 1, 2 ** 31 - 1, 100000, 2 ** 32 - 1))
        ch[0][1] = struct.pack(">IIBBBBB", *f)
    elif op == 7:                                  # change inflated rows, recompress
        idat = b"".join(b for t, b, _ in ch if t == b"IDAT")
        try:
            raw = bytearray(zlib.decompress(idat))
        except zlib.error:
            return m_bytes(data, rng, others)
        for _ in range(rng.choice((1, 4, 32))):
            if raw:
                raw[rng.randrange(len(raw))] = rng.randrange(256)
        if rng.random() < 0.3:
            raw = raw[:rng.randrange(len(raw) + 1)] if rng.random() < 0.5 else raw + raw[:64]
        new = zlib.compress(bytes(raw), rng.choice((0, 1, 9)))
        first = next(i for i, x in enumerate(ch) if x[0] == b"IDAT") if any(
            x[0] == b"IDAT" for x in ch) else len(ch) - 1
        ch = [x for x in ch if x[0] != b"IDAT"]
        parts = [new] if rng.random() < 0.7 else [new[:len(new) // 2], new[len(new) // 2:]]
        for j, p in enumerate(parts):
            ch.insert(first + j, [b"IDAT", p, b""])
    else:                                          # bytes inside one chunk body
        t, b, c = ch[k]
        ch[k][1] = m_bytes(b, rng, [])
    out = [data[:8]]
    for t, b, c in ch:
        out.append(_chunk(t, b) if (fix_crc or not c) else
                   struct.pack(">I4s", len(b), t) + b + c)
    return b"".join(out)


AWARE = {"take_json": m_json, "azure": m_json, "skeleton_csv": m_lines,
         "ntu": lambda d, r, o: m_lines(d, r, o, sep=b" "), "depth_png": m_png}


def mutate(target, data, rng, others):
    for _ in range(rng.choice((1, 1, 2, 3))):
        data = (AWARE[target] if rng.random() < 0.6 else m_bytes)(data, rng, others)
        if len(data) > MAX_INPUT:
            data = data[:MAX_INPUT]
    return data


# ---------------------------------------------------------------------------------------
# the seed corpus (built in a subprocess: this process stays free of numpy and OpenCV)

def build_seeds(work):
    """Write WORK/takes/* and WORK/seeds.json: target -> [{file, take?, rel?, extra?}]."""
    sys.path.insert(0, ROOT)
    import numpy as np
    from fusion.cli import main as cli
    takes = os.path.join(work, "takes")
    os.makedirs(takes, exist_ok=True)
    seeds = {t: [] for t in TARGETS}
    sims = [("sim_depth", ["--frames", "6", "--image-scale", "0.1", "--no-color", "--seed",
                           "1"]),
            ("sim_color", ["--frames", "4", "--image-scale", "0.1", "--seed", "2"]),
            ("sim_v2_ext", ["--frames", "6", "--no-depth", "--no-color", "--joint-set",
                            "kinect_v2", "--preset", "kinect_v2", "--extrinsics", "--seed",
                            "3", "--sensors", "3", "--second-person"]),
            ("sim_azure", ["--frames", "6", "--no-depth", "--no-color", "--joint-set",
                           "azure_kinect", "--preset", "azure_kinect", "--seed", "4"])]
    for name, extra in sims:
        d = os.path.join(takes, name)
        rc = cli(["simulate", "--builtin", "walk360", "--sensors", "2", *extra, "-o", d,
                  "--quiet"])
        if rc != 0:
            raise SystemExit(f"simulate {name} failed ({rc})")
        shutil.rmtree(os.path.join(d, "ground_truth"), ignore_errors=True)
    real = []
    for group in ("nwucla", "second_model"):
        g = os.path.join(DATA, group)
        if not os.path.isdir(g):
            continue
        for t in sorted(os.listdir(g)):
            src = os.path.join(g, t)
            if os.path.isfile(os.path.join(src, "take.json")):
                dst = os.path.join(takes, f"{group}_{t}")
                _copy_take_cut(src, dst, frames=6)
                real.append(f"{group}_{t}")
    for name in [n for n, _ in sims] + real:
        d = os.path.join(takes, name)
        seeds["take_json"].append({"file": os.path.join(d, "take.json"), "take": name,
                                   "rel": "take.json"})
        m = json.load(open(os.path.join(d, "take.json")))
        for c in m["cameras"][:2]:
            seeds["skeleton_csv"].append({"file": os.path.join(d, *c["skeleton"].split("/")),
                                          "take": name, "rel": c["skeleton"]})
    for k in range(4):
        rel = f"cam1/depth/{k:06d}.png"
        seeds["depth_png"].append({"file": os.path.join(takes, "sim_depth", rel),
                                   "take": "sim_depth", "rel": rel})
    rgbd = os.path.join(DATA, "rgbd")
    if os.path.isdir(rgbd):
        import cv2
        pngs = sorted(os.path.join(dp, f) for dp, _, fs in os.walk(rgbd) for f in fs
                      if f.endswith(".png"))
        for k, p in enumerate(pngs[:3]):
            img = cv2.imread(p, cv2.IMREAD_UNCHANGED)
            if img is None or img.dtype != np.uint16 or img.ndim != 2:
                continue
            small = cv2.resize(img, (64, 48), interpolation=cv2.INTER_NEAREST)
            out = os.path.join(work, f"rgbd_{k}.png")
            cv2.imwrite(out, small)
            seeds["depth_png"].append({"file": out, "take": "sim_depth",
                                       "rel": f"cam1/depth/{k + 1:06d}.png"})
    for group in ("ntu", "ntu3"):
        g = os.path.join(DATA, group)
        if not os.path.isdir(g):
            continue
        files = sorted(os.path.join(dp, f) for dp, _, fs in os.walk(g) for f in fs
                       if f.endswith(".skeleton"))
        cut = []
        for p in files:
            out = os.path.join(work, "ntu", group, os.path.basename(p))
            os.makedirs(os.path.dirname(out), exist_ok=True)
            _cut_ntu(p, out, frames=5)
            cut.append(out)
        for p in cut:
            extra = [q for q in cut if q != p] if group == "ntu3" else []
            seeds["ntu"].append({"file": p, "extra": extra, "name": os.path.basename(p)})
    for k, name in enumerate(("sim_azure",)):
        d = os.path.join(takes, name)
        for cam, calib in (("cam1", True), ("cam2", False)):
            out = os.path.join(work, f"azure_{cam}.json")
            _azure_from_csv(os.path.join(d, cam, "skeleton.csv"), out, calib)
            seeds["azure"].append({"file": out, "name": f"{cam}.json"})
    for t in TARGETS:
        if not seeds[t]:
            raise SystemExit(f"no seeds for {t}")
    with open(os.path.join(work, "seeds.json"), "w") as f:
        json.dump(seeds, f, indent=1)
    return seeds


def _copy_take_cut(src, dst, frames):
    """A copy of a skeleton-only take with each CSV cut to its first ``frames`` frames."""
    shutil.copytree(src, dst)
    m = json.load(open(os.path.join(dst, "take.json")))
    for c in m["cameras"]:
        p = os.path.join(dst, *c["skeleton"].split("/"))
        lines = open(p, "rb").read().split(b"\n")
        keep, seen = [lines[0]], []
        for ln in lines[1:]:
            if not ln:
                continue
            fr = ln.split(b",", 1)[0]
            if fr not in seen:
                if len(seen) == frames:
                    break
                seen.append(fr)
            keep.append(ln)
        open(p, "wb").write(b"\n".join(keep) + b"\n")


def _cut_ntu(src, dst, frames):
    lines = open(src, "rb").read().replace(b"\r\n", b"\n").split(b"\n")
    n = int(lines[0])
    i, out = 1, []
    for f in range(min(n, frames)):
        nb = int(lines[i])
        block = 1 + nb * 27
        out += lines[i:i + block]
        i += block
    open(dst, "wb").write(b"\n".join([str(min(n, frames)).encode()] + out) + b"\n")


def _azure_from_csv(csv_path, out, calib):
    """offline_processor-shaped JSON from a simulated azure_kinect skeleton.csv."""
    frames = {}
    for ln in open(csv_path).read().splitlines()[1:]:
        fr, ts, body, joint, x, y, z, st = ln.split(",")
        f = frames.setdefault(int(fr), {"timestamp_usec": int(ts), "frame_id": int(fr),
                                        "bodies": {}})
        b = f["bodies"].setdefault(int(body), ([], []))
        xyz = [0.0, 0.0, 0.0] if x == "" else [float(x), float(y), float(z)]
        b[0].append([round(-xyz[0] * 1000, 3), round(-xyz[1] * 1000, 3),
                     round(xyz[2] * 1000, 3)])
        b[1].append({0: 0, 1: 1, 2: 2}[int(st)] + (int(st) == 2))
    doc = {"k4abt_sdk_version": "1.1.2", "frames": []}
    for k in sorted(frames):
        f = frames[k]
        f["bodies"] = [{"body_id": bid, "joint_positions": p, "joint_confidences": c}
                       for bid, (p, c) in f["bodies"].items()]
        doc["frames"].append(f)
    if calib:
        doc["camera_calibration"] = {"depth_camera": {
            "resolution_width": 640, "resolution_height": 576,
            "intrinsics": {"parameters": {"fx": 504.0, "fy": 504.0, "cx": 320.0,
                                          "cy": 288.0}}}}
    with open(out, "w") as f:
        json.dump(doc, f)


def load_seeds(work):
    seeds = json.load(open(os.path.join(work, "seeds.json")))
    blobs = {t: [open(s["file"], "rb").read() for s in seeds[t]] for t in TARGETS}
    return seeds, blobs


def make_input(seed, target, i, seeds, blobs):
    """(seed index, mutated bytes) of input ``i`` of ``target``: deterministic."""
    rng = random.Random(f"{seed}:{target}:{i}")
    k = rng.randrange(len(blobs[target]))
    return k, mutate(target, blobs[target][k], rng, blobs[target])


# ---------------------------------------------------------------------------------------
# the worker

def _fingerprint(folder):
    out = {}
    for dp, dns, fns in os.walk(folder):
        for n in fns + dns:
            p = os.path.join(dp, n)
            try:
                st = os.lstat(p)
            except OSError:
                continue
            if os.path.isfile(p) and not os.path.islink(p):
                with open(p, "rb") as f:
                    out[os.path.relpath(p, folder)] = hashlib.sha1(f.read()).hexdigest()
            else:
                out[os.path.relpath(p, folder)] = st.st_mode
    return out


def _captured(fn, *args):
    """(fn(*args), lines written to the descriptor 2 meanwhile): C libraries included."""
    err = tempfile.TemporaryFile()
    sys.stderr.flush()
    saved = os.dup(2)
    os.dup2(err.fileno(), 2)
    try:
        out = fn(*args)
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        err.seek(0)
        lines = err.read(1 << 16).decode("utf-8", "replace").splitlines()
        err.close()
    return out, lines


class Worker:
    def __init__(self, work, scratch, seed):
        sys.path.insert(0, ROOT)
        os.environ["FUSION_DEBUG"] = "1"       # a bug raises, it is not an "internal error"
        from fusion.cli import main
        from fusion.cli_inspect import summary
        from fusion.errors import TakeError
        from fusion.readers import load_take
        from fusion.readers import images     # noqa: F401  (cv2 imported before the limit)
        images._cv2()
        self.main, self.summary, self.TakeError, self.load_take = main, summary, TakeError, \
            load_take
        self.work, self.scratch, self.seed = work, scratch, seed
        self.seeds, self.blobs = load_seeds(work)
        self.out = os.path.join(scratch, "out")
        os.makedirs(self.out, exist_ok=True)
        self.copies = {}

    def _take(self, name):
        if name not in self.copies:
            dst = os.path.join(self.scratch, "takes", name)
            shutil.copytree(os.path.join(self.work, "takes", name), dst)
            self.copies[name] = (dst, _fingerprint(dst))
        return self.copies[name]

    def place(self, target, k, data):
        """Write the input where it is read; (paths to load, take folder or None,
        restore callback)."""
        s = self.seeds[target][k]
        if target in ("take_json", "skeleton_csv", "depth_png"):
            d, _ = self._take(s["take"])
            p = os.path.join(d, *s["rel"].split("/"))
            orig = open(p, "rb").read()
            with open(p, "wb") as f:
                f.write(data)

            def restore():
                with open(p, "wb") as f:
                    f.write(orig)
            return d, d, restore
        folder = os.path.join(self.scratch, "files")
        shutil.rmtree(folder, ignore_errors=True)
        os.makedirs(folder)
        p = os.path.join(folder, s["name"])
        with open(p, "wb") as f:
            f.write(data)
        paths = [p]
        for q in s.get("extra", []):
            dst = os.path.join(folder, os.path.basename(q))
            shutil.copy(q, dst)
            paths.append(dst)
        return (paths if len(paths) > 1 else p), folder, lambda: None

    def reader_stage(self, paths):
        try:
            take = self.load_take(paths)
            if isinstance(paths, list):
                from fusion.engine import fuse
                fuse(take)
            json.dumps(self.summary(take))
            for cam in take.cameras:
                if len(cam.skeleton):
                    f = int(cam.skeleton.frames[0])
                    for read in (cam.depth_reader, cam.color_reader):
                        if read is not None:
                            read(f)
            take.aligned(0)
        except self.TakeError as e:
            if not str(e):
                raise AssertionError("TakeError without a message")
            return "refused"
        return "loaded"

    def cli_stage(self, paths):
        if isinstance(paths, list):
            # fuse takes one path: several NTU files go through inspect, and the engine
            # fuses them directly
            args = ["inspect", *paths]
        else:
            args = ["fuse", paths, "-o", os.path.join(self.out, "fused.csv"), "--report",
                    os.path.join(self.out, "report.json"), "--force", "--quiet"]
        return _captured(self.main, args)

    def run_one(self, target, i):
        import resource
        k, data = make_input(self.seed, target, i, self.seeds, self.blobs)
        rec = {"target": target, "i": i, "seed_file": self.seeds[target][k]["file"],
               "findings": []}
        paths, folder, restore = self.place(target, k, data)
        before = _fingerprint(folder)
        try:
            try:
                rec["reader"], lines = _captured(self.reader_stage, paths)
                if lines:      # the reader itself prints nothing, whatever the input
                    rec["findings"].append(["message", "reader stage: " + "\n".join(
                        lines[:10])])
                rc, lines = self.cli_stage(paths)
                rec["rc"] = rc
                if rc == 2:
                    if len(lines) != 1 or not lines[0].startswith("error: "):
                        rec["findings"].append(["message", "\n".join(lines[:10])])
                elif rc != 0:
                    rec["findings"].append(["exit", f"exit {rc}: " + "\n".join(lines[-5:])])
                else:
                    odd = [ln for ln in lines if not ln.startswith(("warning: ", "fused ",
                                                                    "take ", "  camera",
                                                                    "joint set",
                                                                    "timeline"))]
                    if odd:    # e.g. a numpy RuntimeWarning from the engine
                        rec["findings"].append(["noise", "\n".join(odd[:10])])
                    if rec["reader"] == "refused":   # the CLI fused what the reader refused
                        rec["findings"].append(["mismatch", "reader refused, fuse exit 0"])
            except Exception:
                rec["findings"].append(["exception", traceback.format_exc(limit=12)])
            after = _fingerprint(folder)
            if after != before:
                changed = sorted(set(after.items()) ^ set(before.items()))
                rec["findings"].append(["modified", repr(changed[:5])])
            stray = [n for n in os.listdir(self.out) if n not in ("fused.csv", "report.json")]
            if stray:
                rec["findings"].append(["stray", repr(stray)])
                for n in stray:
                    p = os.path.join(self.out, n)
                    shutil.rmtree(p) if os.path.isdir(p) else os.unlink(p)
        finally:
            restore()
        rec["maxrss_kb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        if rec["findings"]:
            self.save(rec, data)
        return rec

    def save(self, rec, data):
        d = os.path.join(OUT_DIR, "repro")
        os.makedirs(d, exist_ok=True)
        stem = os.path.join(d, f"{rec['target']}-{rec['i']}")
        with open(stem + ".input", "wb") as f:
            f.write(data)
        with open(stem + ".txt", "w") as f:
            json.dump(rec, f, indent=1)
            f.write(f"\nreplay: python tools/fuzz.py --seed {self.seed} --one "
                    f"{rec['target']} {rec['i']}\n")


OUT_DIR = "fuzz_out"


def worker_main(work, scratch, seed, alloc_mb):
    import resource
    w = Worker(work, scratch, seed)
    # the address-space limit: what start-up took plus a margin, so a giant allocation
    # raises MemoryError (an unexpected exception, saved) instead of swapping the machine
    vm = int(open("/proc/self/status").read().split("VmSize:")[1].split()[0]) * 1024 \
        if os.path.exists("/proc/self/status") else 0
    if vm:
        lim = vm + alloc_mb * (1 << 20)
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)                  # stdout of the code under test goes nowhere
    proto.write(json.dumps({"ready": True, "vm_limit_mb": (vm >> 20) + alloc_mb}) + "\n")
    for line in sys.stdin:
        target, i = line.split()
        try:
            rec = w.run_one(target, int(i))
        except BaseException:
            rec = {"target": target, "i": int(i), "findings": [
                ["harness", traceback.format_exc(limit=8)]]}
        proto.write(json.dumps(rec) + "\n")


# ---------------------------------------------------------------------------------------
# the parent

def _rss_kb(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for ln in f:
                if ln.startswith("VmRSS:"):
                    return int(ln.split()[1])
    except OSError:
        pass
    return 0


class Pool:
    def __init__(self, n, work, scratch_root, args):
        self.args, self.work, self.scratch_root = args, work, scratch_root
        self.procs = [None] * n
        self.spawned = 0
        self.peak_kb = 0
        self.vm_limit_mb = None
        self._stop = False
        self.sampler = threading.Thread(target=self._sample, daemon=True)
        self.sampler.start()

    def spawn(self, slot):
        self.spawned += 1
        scratch = os.path.join(self.scratch_root, f"w{slot}-{self.spawned}")
        os.makedirs(scratch)
        env = dict(os.environ, MALLOC_ARENA_MAX="2", OMP_NUM_THREADS="1",
                   OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", FUSION_DEBUG="1",
                   PYTHONDONTWRITEBYTECODE="1")
        p = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker",
                              self.work, scratch, "--seed", str(self.args.seed), "--out",
                              self.args.out, "--alloc-mb", str(self.args.alloc_mb)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                             text=True, bufsize=1, cwd=ROOT)
        hello = p.stdout.readline()
        if not hello:
            raise SystemExit("a fuzz worker failed to start")
        self.vm_limit_mb = json.loads(hello).get("vm_limit_mb")
        self.procs[slot] = (p, scratch)
        return p

    def kill(self, slot):
        p, scratch = self.procs[slot]
        p.kill()                           # our own worker, by its handle
        p.wait()
        shutil.rmtree(scratch, ignore_errors=True)
        self.procs[slot] = None

    def _sample(self):
        while not self._stop:
            total = _rss_kb(os.getpid())
            for e in list(self.procs):
                if e is not None:
                    total += _rss_kb(e[0].pid)
            self.peak_kb = max(self.peak_kb, total)
            time.sleep(0.2)

    def close(self):
        self._stop = True
        for slot, e in enumerate(self.procs):
            if e is not None:
                e[0].stdin.close()
                e[0].wait(timeout=30)
                shutil.rmtree(e[1], ignore_errors=True)
                self.procs[slot] = None


def run_parent(args):
    global OUT_DIR
    OUT_DIR = args.out
    os.makedirs(args.out, exist_ok=True)
    shutil.rmtree(os.path.join(args.out, "repro"), ignore_errors=True)
    targets = args.targets.split(",")
    work = tempfile.mkdtemp(prefix="skeleton-fusion-fuzz-")
    t_start = time.perf_counter()
    try:
        print(f"building the seed corpus in {work} (simulator + {DATA})", flush=True)
        p = subprocess.run([sys.executable, os.path.abspath(__file__), "--build-seeds", work],
                           cwd=ROOT, env=dict(os.environ, FUSION_DEBUG="1"))
        if p.returncode != 0:
            raise SystemExit("building the seed corpus failed")
        seeds, blobs = load_seeds(work)
        print("seeds: " + ", ".join(f"{t} {len(seeds[t])}" for t in targets), flush=True)
        tasks = [(t, i) for i in range(args.n) for t in targets]
        stats = {t: {"inputs": 0, "refused": 0, "loaded": 0, "fused": 0, "cli_refused": 0}
                 for t in targets}
        findings = []
        worker_rss = 0
        pool = Pool(args.workers, work, os.path.join(work, "scratch"), args)
        busy = {}                     # slot -> (task, deadline)
        it = iter(tasks)
        done = 0
        t0 = time.perf_counter()
        last_print = t0
        stop_at = t0 + args.budget_s if args.budget_s else None
        exhausted = False
        while True:
            for slot in range(args.workers):
                if slot in busy or exhausted:
                    continue
                if stop_at and time.perf_counter() > stop_at:
                    exhausted = True
                    break
                task = next(it, None)
                if task is None:
                    exhausted = True
                    break
                if pool.procs[slot] is None:
                    pool.spawn(slot)
                proc = pool.procs[slot][0]
                proc.stdin.write(f"{task[0]} {task[1]}\n")
                proc.stdin.flush()
                busy[slot] = (task, time.perf_counter() + args.timeout)
            if not busy:
                break
            fds = {pool.procs[s][0].stdout: s for s in busy}
            wait = max(0.0, min(d for _, d in busy.values()) - time.perf_counter())
            ready, _, _ = select.select(list(fds), [], [], wait)
            now = time.perf_counter()
            for f in ready:
                slot = fds[f]
                (target, i), _ = busy.pop(slot)
                line = f.readline()
                if not line:              # the worker died (a crash or the memory limit)
                    code = pool.procs[slot][0].poll()
                    findings.append(_parent_finding(args, seeds, blobs, target, i, "crash",
                                                    f"worker exited with {code}"))
                    pool.kill(slot)
                    rec = {"target": target, "i": i, "findings": [["crash", ""]]}
                else:
                    rec = json.loads(line)
                _count(stats, rec)
                done += 1
                prev = worker_rss
                worker_rss = max(worker_rss, rec.get("maxrss_kb", 0))
                if rec.get("maxrss_kb", 0) > prev + (100 << 10) and prev:
                    rec["findings"].append(["memory", f"worker ru_maxrss {prev} -> "
                                                      f"{rec['maxrss_kb']} kB on this input"])
                if rec.get("maxrss_kb", 0) > (args.mem_mb << 10) // max(1, args.workers):
                    pool.kill(slot)       # start afresh: the peak stays bounded
                for kind, detail in rec.get("findings", []):
                    if kind != "crash":
                        findings.append({"target": target, "i": i, "kind": kind,
                                         "detail": detail[:2000]})
            for slot, ((target, i), deadline) in list(busy.items()):
                if now > deadline:
                    busy.pop(slot)
                    pool.kill(slot)
                    findings.append(_parent_finding(args, seeds, blobs, target, i, "hang",
                                                    f"no answer within {args.timeout} s"))
                    stats[target]["inputs"] += 1
                    done += 1
            if now - last_print > 30:
                last_print = now
                rate = done / (now - t0)
                print(f"  {done}/{len(tasks)} inputs, {rate:.1f}/s, {len(findings)} "
                      f"findings, peak {pool.peak_kb >> 10} MB", flush=True)
        elapsed = time.perf_counter() - t0
        pool.close()
        summary = {
            "inputs": done, "planned": len(tasks), "per_target": stats,
            "unexpected_exceptions": sum(f["kind"] in ("exception", "exit", "harness")
                                         for f in findings),
            "hangs": sum(f["kind"] == "hang" for f in findings),
            "crashes": sum(f["kind"] == "crash" for f in findings),
            "multi_line_messages": sum(f["kind"] == "message" for f in findings),
            "modified_inputs": sum(f["kind"] == "modified" for f in findings),
            "stray_temporaries": sum(f["kind"] == "stray" for f in findings),
            "memory_jumps": sum(f["kind"] == "memory" for f in findings),
            "other_stderr_lines_on_success": sum(f["kind"] == "noise" for f in findings),
            "reader_cli_mismatches": sum(f["kind"] == "mismatch" for f in findings),
            "peak_total_rss_mb": round(pool.peak_kb / 1024, 1),
            "peak_worker_maxrss_mb": round(worker_rss / 1024, 1),
            "worker_address_space_limit_mb": pool.vm_limit_mb,
            "workers": args.workers, "timeout_s": args.timeout, "seed": args.seed,
            "elapsed_s": round(elapsed, 1), "total_s": round(time.perf_counter() - t_start, 1),
            "rate_per_s": round(done / elapsed, 2) if elapsed else None,
            "seeds": {t: len(seeds[t]) for t in targets},
            "findings": findings[:200],
        }
        with open(os.path.join(args.out, "summary.json"), "w") as f:
            json.dump(summary, f, indent=1)
        _print_summary(summary, args)
        bad = any(summary[k] for k in ("unexpected_exceptions", "hangs", "crashes",
                                       "multi_line_messages", "modified_inputs",
                                       "stray_temporaries", "memory_jumps"))
        return 1 if bad or summary["peak_total_rss_mb"] > args.mem_mb else 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _count(stats, rec):
    s = stats[rec["target"]]
    s["inputs"] += 1
    if rec.get("reader") == "refused":
        s["refused"] += 1
    elif rec.get("reader") == "loaded":
        s["loaded"] += 1
    if rec.get("rc") == 0:
        s["fused"] += 1
    elif rec.get("rc") == 2:
        s["cli_refused"] += 1


def _parent_finding(args, seeds, blobs, target, i, kind, detail):
    k, data = make_input(args.seed, target, i, seeds, blobs)
    d = os.path.join(args.out, "repro")
    os.makedirs(d, exist_ok=True)
    stem = os.path.join(d, f"{target}-{i}-{kind}")
    with open(stem + ".input", "wb") as f:
        f.write(data)
    with open(stem + ".txt", "w") as f:
        f.write(f"{kind}: {detail}\nseed file: {seeds[target][k]['file']}\nreplay: python "
                f"tools/fuzz.py --seed {args.seed} --one {target} {i}\n")
    return {"target": target, "i": i, "kind": kind, "detail": detail}


def _print_summary(s, args):
    print(f"\nfuzz summary (seed {s['seed']}, {s['workers']} workers, hang = > "
          f"{s['timeout_s']} s)")
    print(f"  {'target':<14}{'inputs':>8}{'loaded':>8}{'refused':>9}{'fused':>8}"
          f"{'exit 2':>8}")
    for t, v in s["per_target"].items():
        print(f"  {t:<14}{v['inputs']:>8}{v['loaded']:>8}{v['refused']:>9}{v['fused']:>8}"
              f"{v['cli_refused']:>8}")
    print(f"  inputs: {s['inputs']} of {s['planned']} planned in {s['elapsed_s']} s "
          f"({s['rate_per_s']}/s)")
    for k in ("unexpected_exceptions", "hangs", "crashes", "multi_line_messages",
              "modified_inputs", "stray_temporaries", "memory_jumps",
              "other_stderr_lines_on_success", "reader_cli_mismatches"):
        print(f"  {k.replace('_', ' ')}: {s[k]}")
    print(f"  peak memory: {s['peak_total_rss_mb']} MB in all (bound {args.mem_mb} MB), "
          f"largest worker ru_maxrss {s['peak_worker_maxrss_mb']} MB, address space "
          f"limit per worker {s['worker_address_space_limit_mb']} MB")
    if s["findings"]:
        print(f"  reproducers in {os.path.join(args.out, 'repro')}:")
        for f in s["findings"][:20]:
            print(f"    {f['kind']} {f['target']} #{f['i']}: "
                  f"{f['detail'].strip().splitlines()[-1][:150] if f['detail'].strip() else ''}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=int(os.environ.get("FUZZ_N", 10000)),
                    help="inputs per target (default $FUZZ_N or 10000)")
    ap.add_argument("--targets", default=",".join(TARGETS))
    ap.add_argument("--workers", type=int, default=int(os.environ.get("FUZZ_WORKERS", 2)))
    ap.add_argument("--timeout", type=float, default=10.0, help="hang: seconds per input")
    ap.add_argument("--budget-s", type=float, default=float(os.environ.get("FUZZ_BUDGET_S",
                                                                         0)),
                    help="stop handing out inputs after this many seconds (0: no limit)")
    ap.add_argument("--mem-mb", type=int, default=500, help="bound on the whole run's RSS")
    ap.add_argument("--alloc-mb", type=int, default=600,
                    help="address space a worker may add to its start-up size")
    ap.add_argument("--seed", type=int, default=int(os.environ.get("FUZZ_SEED", 0)))
    ap.add_argument("--out", default=os.environ.get("FUZZ_OUT", os.path.join(ROOT,
                                                                              "fuzz_out")))
    ap.add_argument("--worker", nargs=2, metavar=("WORK", "SCRATCH"), help=argparse.SUPPRESS)
    ap.add_argument("--build-seeds", metavar="WORK", help=argparse.SUPPRESS)
    ap.add_argument("--one", nargs=2, metavar=("TARGET", "INDEX"),
                    help="rebuild and run one input here (seed corpus rebuilt too)")
    args = ap.parse_args(argv)
    global OUT_DIR
    OUT_DIR = args.out
    if args.build_seeds:
        build_seeds(args.build_seeds)
        return 0
    if args.worker:
        worker_main(args.worker[0], args.worker[1], args.seed, args.alloc_mb)
        return 0
    if args.one:
        work = tempfile.mkdtemp(prefix="skeleton-fusion-fuzz-")
        try:
            subprocess.run([sys.executable, os.path.abspath(__file__), "--build-seeds", work],
                           cwd=ROOT, check=True)
            w = Worker(work, os.path.join(work, "scratch"), args.seed)
            rec = w.run_one(args.one[0], int(args.one[1]))
            print(json.dumps(rec, indent=1))
            return 1 if rec["findings"] else 0
        finally:
            shutil.rmtree(work, ignore_errors=True)
    return run_parent(args)


if __name__ == "__main__":
    sys.exit(main())
