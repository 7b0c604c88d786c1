"""Turn a Z-up BVH (what Blender's BVH exporter writes: its armature space as it is) into the
Y-up BVH every other tool expects, and back.

A rigid change of axes, exact: offsets and position channels are rotated, and every joint's
rotation ``L`` becomes ``C L C^T`` written back in the joint's own channel order. Blender's
BVH importer (forward -Z, up Y by default) then reads the file back as it was in Blender.
"""
from __future__ import annotations

import numpy as np

from .errors import TakeError
from .retarget import euler_from_matrix, matrix_from_euler

# Blender (x, y, z), Z up and -Y forward  ->  BVH (x, z, -y): Y up, +Z forward
Z_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _convert(text: str, C: np.ndarray, scale: float = 1.0, shift=None) -> str:
    """Rotate by C (3x3 rotation), scale lengths by ``scale`` and move the root's position
    channels by ``shift`` (after the rotation and scale)."""
    C = np.asarray(C, dtype=np.float64)
    shift = np.zeros(3) if shift is None else np.asarray(shift, dtype=np.float64)
    lines = text.splitlines()
    out = []
    channels = []        # per joint: list of channel names
    i = 0
    while i < len(lines):
        ln = lines[i]
        tok = ln.split()
        if tok and tok[0] == "OFFSET":
            if len(tok) != 4:
                raise TakeError(f"BVH line {i + 1}: OFFSET needs 3 numbers")
            v = scale * (C @ np.array([float(x) for x in tok[1:]]))
            indent = ln[:len(ln) - len(ln.lstrip())]
            out.append(f"{indent}OFFSET {v[0]:.6f} {v[1]:.6f} {v[2]:.6f}")
        elif tok and tok[0] == "CHANNELS":
            channels.append(tok[2:2 + int(tok[1])])
            out.append(ln)
        elif tok and tok[0] == "MOTION":
            out.append(ln)
            break
        else:
            out.append(ln)
        i += 1
    i += 1
    while i < len(lines) and not lines[i].strip().startswith("Frame Time"):
        out.append(lines[i])
        i += 1
    if i >= len(lines):
        raise TakeError("BVH has no 'Frame Time' line")
    out.append(lines[i])
    rows = [ln for ln in lines[i + 1:] if ln.strip()]
    n = sum(len(c) for c in channels)
    data = np.zeros((len(rows), n))
    for r, ln in enumerate(rows):
        try:
            vals = [float(x) for x in ln.split()]
        except ValueError:
            raise TakeError(f"BVH motion row {r + 1}: not a list of numbers") from None
        if len(vals) != n:
            raise TakeError(f"BVH motion row {r + 1} has {len(vals)} values, the hierarchy "
                            f"declares {n} channels")
        data[r] = vals
    col = 0
    for ji, ch in enumerate(channels):
        pos = [k for k, c in enumerate(ch) if c.lower().endswith("position")]
        rot = [k for k, c in enumerate(ch) if c.lower().endswith("rotation")]
        if len(pos) == 3:
            cols = [col + k for k in sorted(pos, key=lambda k: ch[k][0].upper())]
            data[:, cols] = scale * (data[:, cols] @ C.T) + (shift if ji == 0 else 0.0)
        if len(rot) == 3:
            axes = [ch[k][0].upper() for k in rot]
            order = "".join(reversed(axes))          # first listed = applied last
            cols = [col + k for k in rot]
            ang = np.zeros((data.shape[0], 3))
            for k, a in zip(cols, axes):
                ang[:, "XYZ".index(a)] = np.radians(data[:, k])
            M = C @ matrix_from_euler(ang, order) @ C.T
            new = np.degrees(euler_from_matrix(M, order))
            for k, a in zip(cols, axes):
                data[:, k] = new[:, "XYZ".index(a)]
        col += len(ch)
    out.extend(" ".join(f"{v:.6f}" for v in r) for r in data)
    return "\n".join(out) + "\n"


def z_up_to_y_up(text: str) -> str:
    return _convert(text, Z_TO_Y)


def to_world_y_up(text: str, matrix_world, unit_scale: float = 1.0) -> str:
    """A BVH of an armature's own space (Blender's exporter) -> the object's world, Y up,
    lengths times ``unit_scale``. The object's scale must be uniform."""
    W = np.asarray(matrix_world, dtype=np.float64).reshape(4, 4)
    sc = np.linalg.norm(W[:3, :3], axis=0)
    if not np.allclose(sc, sc[0], rtol=1e-4):
        raise TakeError(f"BVH export needs a uniform object scale, the armature has {sc}")
    Rw = W[:3, :3] / sc[0]
    return _convert(text, Z_TO_Y @ Rw, float(sc[0]) * unit_scale,
                    unit_scale * (Z_TO_Y @ W[:3, 3]))


def y_up_to_z_up(text: str) -> str:
    return _convert(text, Z_TO_Y.T)
