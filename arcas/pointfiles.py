"""Point files of one revolution, in the formats point-cloud tools open: PCD (PCL, Open3D, CloudCompare),
PLY (Open3D, CloudCompare, MeshLab) and NumPy's .npy, all binary. The writers are short and checked in
the tests against independent readers (pypcd4, plyfile, numpy): Open3D, which has both, is not a
dependency of the package.

Fields: x, y, z (float32, metres, sensor frame), intensity and ring (uint8), time (float32, seconds from
the revolution's start); the .npy file keeps every field of the cloud message (``POINT_DTYPE``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

FILE_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "u1"), ("ring", "u1"), ("time", "<f4")]
)


def _table(points: np.ndarray) -> np.ndarray:
    out = np.empty(len(points), FILE_DTYPE)
    for name in ("x", "y", "z", "intensity", "ring"):
        out[name] = points[name]
    out["time"] = points["time_s"]
    return out


_PCD_TYPES = {"f": "F", "u": "U", "i": "I"}


def write_pcd(path: Path, points: np.ndarray) -> None:
    """PCD v0.7, ``DATA binary``: a header of text lines, then the packed records."""
    table = _table(points)
    fields = FILE_DTYPE.names or ()
    kinds = [FILE_DTYPE[name] for name in fields]
    header = "\n".join(
        [
            "# .PCD v0.7 - Point Cloud Data file format",
            "VERSION 0.7",
            "FIELDS " + " ".join(fields),
            "SIZE " + " ".join(str(k.itemsize) for k in kinds),
            "TYPE " + " ".join(_PCD_TYPES[k.kind] for k in kinds),
            "COUNT " + " ".join("1" for _ in fields),
            f"WIDTH {len(table)}",
            "HEIGHT 1",
            "VIEWPOINT 0 0 0 1 0 0 0",
            f"POINTS {len(table)}",
            "DATA binary",
        ]
    )
    path.write_bytes(header.encode("ascii") + b"\n" + table.tobytes())


_PLY_TYPES = {("f", 4): "float", ("u", 1): "uchar"}


def write_ply(path: Path, points: np.ndarray, comment: str = "") -> None:
    """PLY 1.0, ``binary_little_endian``, one ``vertex`` element."""
    table = _table(points)
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {comment}"] if comment else []
    lines.append(f"element vertex {len(table)}")
    for name in FILE_DTYPE.names or ():
        kind = FILE_DTYPE[name]
        lines.append(f"property {_PLY_TYPES[(kind.kind, kind.itemsize)]} {name}")
    lines.append("end_header")
    path.write_bytes(("\n".join(lines) + "\n").encode("ascii") + table.tobytes())


def write_npy(path: Path, points: np.ndarray) -> None:
    np.save(path, points, allow_pickle=False)


WRITERS = {"pcd": write_pcd, "ply": write_ply, "npy": write_npy}
