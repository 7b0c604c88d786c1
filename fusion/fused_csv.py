"""fused.csv, exactly as the take-format spec's "Fused output" section says.

    frame,timestamp_us,joint,x,y,z,source

one row per joint per output frame; x,y,z metres in the world frame, empty where no sensor
saw the joint usably (then ``source`` is ``none``); ``source`` a camera name or ``blend``.
"""
from __future__ import annotations

import csv
import io
import os

import numpy as np

from .errors import TakeError
from .joints import JointSet
from .files import open_regular       # a FIFO or a device is refused, not read
from .outpath import atomic_output

HEADER = ["frame", "timestamp_us", "joint", "x", "y", "z", "source"]


def write_fused_csv(path, joint_set: JointSet, timestamps_us, positions, sources):
    """positions (T, J, 3) metres with NaN for missing; sources (T, J) of str."""
    positions = np.asarray(positions, dtype=np.float64)
    T, J = positions.shape[:2]
    if J != len(joint_set):
        raise TakeError(f"{J} joints given for joint set {joint_set.name} ({len(joint_set)})")
    # never a half-written file under the real name, never through a link (outpath)
    with atomic_output(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(HEADER)
        for t in range(T):
            ts = int(timestamps_us[t])
            for j in range(J):
                p = positions[t, j]
                if np.isfinite(p).all():
                    w.writerow([t, ts, joint_set.names[j], f"{p[0]:.5f}", f"{p[1]:.5f}",
                                f"{p[2]:.5f}", sources[t][j]])
                else:
                    w.writerow([t, ts, joint_set.names[j], "", "", "", "none"])


def read_fused_csv(path, joint_set: JointSet):
    """-> (timestamps_us (T,), positions (T, J, 3) with NaN, sources (T, J) object array)."""
    path = os.fspath(path)
    f = io.TextIOWrapper(open_regular(path, "fused output"), encoding="utf-8", newline="")
    rows = {}
    with f:
        r = csv.reader(f)
        try:
            header = next(r)
        except (StopIteration, UnicodeDecodeError, csv.Error):
            raise TakeError("empty or unreadable file, expected a fused.csv header", path) from None
        if [h.strip() for h in header] != HEADER:
            raise TakeError(f"header is {header}, expected {','.join(HEADER)}", path, "line 1")
        try:
            for n, row in enumerate(r, start=2):
                if len(row) != 7:
                    raise TakeError(f"{len(row)} columns, expected 7", path, f"line {n}")
                try:
                    t, ts = int(row[0]), int(row[1])
                    xyz = [float(v) if v != "" else np.nan for v in row[3:6]]
                except ValueError:
                    raise TakeError("frame/timestamp must be integers and x,y,z numbers",
                                    path, f"line {n}") from None
                if t < 0 or t > 10_000_000:
                    raise TakeError(f"frame {t} out of range", path, f"line {n}")
                j = joint_set.index.get(row[2])
                if j is None:
                    raise TakeError(f"unknown joint {row[2]!r} for {joint_set.name}", path,
                                    f"line {n}")
                rows[(t, j)] = (ts, xyz, row[6])
        except (UnicodeDecodeError, csv.Error) as e:
            raise TakeError(f"not a readable CSV ({e})", path) from None
    if not rows:
        return np.zeros(0, np.int64), np.zeros((0, len(joint_set), 3)), np.zeros((0, len(joint_set)), object)
    T = max(t for t, _ in rows) + 1
    pos = np.full((T, len(joint_set), 3), np.nan)
    src = np.full((T, len(joint_set)), "none", dtype=object)
    ts = np.zeros(T, np.int64)
    for (t, j), (stamp, xyz, s) in rows.items():
        pos[t, j] = xyz
        src[t, j] = s
        ts[t] = stamp
    return ts, pos, src
