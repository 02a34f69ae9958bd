"""KITTI's frames: the calibration file, the rectified camera frame the boxes are in, and the LiDAR frame
the tracker works in.

Camera (rectified): x right, y down, z forward; a box is ``(x, y, z)`` the centre of its bottom face,
``h w l`` and ``ry`` the yaw about the camera's y axis (0: the length axis along camera x). LiDAR
(Velodyne): x forward, y left, z up; a box is its centre, ``length width height`` and the yaw of its
length axis about z from x, counter-clockwise (the tracker's ``Box``).

    p_velo = Tr_velo_to_cam⁻¹ · R0_rect⁻¹ · p_cam        (homogeneous, both made 4 × 4)

The yaw: the length axis (cos ry, 0, −sin ry) in the camera is (−sin ry, −cos ry, 0) in the LiDAR frame
up to the calibration's fraction of a degree of tilt, so yaw = −ry − π/2 (and back ry = −yaw − π/2):
the mapping KITTI's tools use, exact both ways, so a box converted there and back is the same box. The
bottom centre is raised by h/2 along the camera's up (−y) before the points are moved, for the same
reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.errors import DataFileError

IMAGE_SIZE_PX = (1242.0, 375.0)  # the left colour image (width, height); a sequence's may be a few px less
_MIN_DEPTH_M = 0.1  # corners nearer the image plane than this do not project


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles in [−π, π)."""
    return np.asarray((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


def _homogeneous(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[: m.shape[0], : m.shape[1]] = m
    return out


@dataclass(frozen=True)
class Calibration:
    """One sequence's calibration. ``p2`` (3, 4) projects rectified camera points into the left colour
    image; ``rect_from_velo`` (4, 4) = R0_rect · Tr_velo_to_cam, ``velo_from_rect`` its inverse."""

    p2: np.ndarray
    rect_from_velo: np.ndarray
    velo_from_rect: np.ndarray

    @classmethod
    def from_matrices(cls, p2: np.ndarray, r0_rect: np.ndarray, velo_to_cam: np.ndarray) -> Calibration:
        rect_from_velo = _homogeneous(r0_rect) @ _homogeneous(velo_to_cam)
        return cls(np.asarray(p2, float), rect_from_velo, np.linalg.inv(rect_from_velo))

    @classmethod
    def read(cls, path: Path) -> Calibration:
        """A KITTI tracking calibration file: ``NAME: v v v ...`` per line (``NAME v v ...`` also taken)."""
        sizes = {"P2": 12, "R0_rect": 9, "Tr_velo_to_cam": 12}
        names = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam"}  # the older spelling
        found: dict[str, np.ndarray] = {}
        try:
            lines = path.read_text().splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise DataFileError(path, None, f"cannot read the calibration: {exc}") from exc
        for number, line in enumerate(lines, 1):
            fields = line.replace(":", " ", 1).split()
            if not fields:
                continue
            name = names.get(fields[0], fields[0])
            if name not in sizes:
                continue
            try:
                values = np.array([float(v) for v in fields[1:]])
            except ValueError as exc:
                raise DataFileError(path, number, f"{name}: {exc}") from exc
            if len(values) != sizes[name]:
                raise DataFileError(path, number, f"{name} has {len(values)} numbers, not {sizes[name]}")
            found[name] = values
        missing = sorted(set(sizes) - set(found))
        if missing:
            raise DataFileError(path, None, f"no {', '.join(missing)} in the calibration")
        return cls.from_matrices(
            found["P2"].reshape(3, 4), found["R0_rect"].reshape(3, 3), found["Tr_velo_to_cam"].reshape(3, 4)
        )

    def to_velo(self, points_rect: np.ndarray) -> np.ndarray:
        """(N, 3) rectified camera points in the LiDAR frame."""
        return _apply(self.velo_from_rect, points_rect)

    def to_rect(self, points_velo: np.ndarray) -> np.ndarray:
        """(N, 3) LiDAR points in the rectified camera frame."""
        return _apply(self.rect_from_velo, points_velo)

    def project(self, points_rect: np.ndarray) -> np.ndarray:
        """(N, 3) rectified camera points in pixels (N, 2); the points must be in front of the camera."""
        uvw = np.asarray(points_rect, float) @ self.p2[:, :3].T + self.p2[:, 3]
        return np.asarray(uvw[:, :2] / uvw[:, 2:3])


def _apply(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, float).reshape(-1, 3)
    return np.asarray(p @ m[:3, :3].T + m[:3, 3])


@dataclass(frozen=True)
class CameraBoxes:
    """KITTI boxes, one row each: ``bottom`` (N, 3) in the rectified camera frame, ``hwl``, ``ry``."""

    bottom: np.ndarray
    hwl: np.ndarray
    ry: np.ndarray


@dataclass(frozen=True)
class VeloBoxes:
    """The same boxes in the LiDAR frame: ``center`` (N, 3), ``lwh`` (N, 3), ``yaw`` (N,)."""

    center: np.ndarray
    lwh: np.ndarray
    yaw: np.ndarray


def camera_to_velo(boxes: CameraBoxes, calib: Calibration) -> VeloBoxes:
    h, w, length = boxes.hwl.T
    centre_rect = boxes.bottom - np.stack([np.zeros_like(h), h / 2, np.zeros_like(h)], axis=1)
    return VeloBoxes(
        calib.to_velo(centre_rect), np.stack([length, w, h], axis=1), wrap_angle(-boxes.ry - np.pi / 2)
    )


def velo_to_camera(boxes: VeloBoxes, calib: Calibration) -> CameraBoxes:
    length, w, h = boxes.lwh.T
    centre_rect = calib.to_rect(boxes.center)
    bottom = centre_rect + np.stack([np.zeros_like(h), h / 2, np.zeros_like(h)], axis=1)
    return CameraBoxes(bottom, np.stack([h, w, length], axis=1), wrap_angle(-boxes.yaw - np.pi / 2))


def corners_rect(boxes: CameraBoxes) -> np.ndarray:
    """(N, 8, 3) corners in the rectified camera frame: the bottom face's four, then the top's."""
    h, w, length = boxes.hwl.T
    x = np.array([1, 1, -1, -1, 1, 1, -1, -1]) / 2
    z = np.array([1, -1, -1, 1, 1, -1, -1, 1]) / 2
    y = np.array([0, 0, 0, 0, -1, -1, -1, -1])
    local = np.stack(
        [length[:, None] * x, h[:, None] * y, w[:, None] * z], axis=2
    )  # (N, 8, 3), length along x at ry = 0
    c, s = np.cos(boxes.ry)[:, None], np.sin(boxes.ry)[:, None]
    # rotation about the camera's y axis: x' = c x + s z, z' = −s x + c z
    rotated = np.stack(
        [c * local[..., 0] + s * local[..., 2], local[..., 1], -s * local[..., 0] + c * local[..., 2]], axis=2
    )
    return np.asarray(rotated + boxes.bottom[:, None, :])


def image_boxes(
    boxes: CameraBoxes, calib: Calibration, image_size: tuple[float, float] = IMAGE_SIZE_PX
) -> np.ndarray:
    """(N, 4) ``x1 y1 x2 y2``: each box's eight corners projected with P2 and the hull clipped to the
    image. Only corners in front of the camera are projected; a box with none gives (0, 0, 0, 0)."""
    corners = corners_rect(boxes)
    out = np.zeros((len(corners), 4))
    width, height = image_size
    for i, box in enumerate(corners):
        front = box[box[:, 2] > _MIN_DEPTH_M]
        if not len(front):
            continue
        uv = calib.project(front)
        x1, y1 = np.clip(uv.min(axis=0), 0, [width, height])
        x2, y2 = np.clip(uv.max(axis=0), 0, [width, height])
        out[i] = x1, y1, x2, y2
    return out
