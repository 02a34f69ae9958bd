"""What the tracker already knows, fed back to the detector: where each established object should be now.

One revolution cannot tell some things apart that the track's history can:
- a car driving away seen end-on shows one 1.8 m face, cyclist-sized; its track knows it is a 4.5 m car
  heading along the beam, so the face is completed to a car behind it, not reported as a cyclist 2 m off;
- a pedestrian a few decimetres from a car joins the car's cluster; the two tracks' predicted footprints
  split the cluster between them again.
Priors are confirmed tracks predicted to the revolution's time; only established ones (``min_hits``)
are used, so a wrong detection cannot confirm itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.schemas import PointCloud, TrackList

MIN_SPEED_FOR_HEADING_MPS = 1.0  # slower than this the velocity's direction is noise; the box's yaw is kept


@dataclass(frozen=True)
class Priors:
    """Predicted footprints (N rectangles in the ground plane) of established tracks."""

    center_xy: np.ndarray  # (N, 2)
    yaw: np.ndarray  # (N,)
    length_width: np.ndarray  # (N, 2)
    is_car: np.ndarray  # (N,) bool

    def __len__(self) -> int:
        return len(self.yaw)

    def distances(self, xy: np.ndarray) -> np.ndarray:
        """(P, N) distance of each point from each footprint (0 inside)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        d = xy[:, None, :] - self.center_xy[None, :, :]
        along = np.abs(c * d[..., 0] + s * d[..., 1]) - self.length_width[:, 0] / 2
        across = np.abs(-s * d[..., 0] + c * d[..., 1]) - self.length_width[:, 1] / 2
        return np.asarray(np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0)))


NO_PRIORS = Priors(np.empty((0, 2)), np.empty(0), np.empty((0, 2)), np.empty(0, bool))


def priors_from(tracks: TrackList | None, t: float, min_hits: int = 5, max_age_s: float = 0.5) -> Priors:
    """The confirmed tracks of ``tracks`` (if not older than ``max_age_s`` at ``t``) predicted to ``t``."""
    if tracks is None or not tracks.tracks or not 0.0 <= t - tracks.stamp_s <= max_age_s:
        return NO_PRIORS
    kept = [tr for tr in tracks.tracks if tr.state == "confirmed" and tr.hits >= min_hits]
    if not kept:
        return NO_PRIORS
    dt = t - tracks.stamp_s
    pos = np.array([tr.position_m[:2] for tr in kept]) + dt * np.array([tr.velocity_mps[:2] for tr in kept])
    vel = np.array([tr.velocity_mps[:2] for tr in kept])
    moving = np.hypot(vel[:, 0], vel[:, 1]) > MIN_SPEED_FOR_HEADING_MPS
    yaw = np.where(moving, np.arctan2(vel[:, 1], vel[:, 0]), [tr.box.yaw_rad for tr in kept])
    size = np.array([tr.box.size_m[:2] for tr in kept])
    return Priors(pos, yaw, size, np.array([tr.object_class == "car" for tr in kept]))


def revolution_priors(tracks: TrackList | None, cloud: PointCloud) -> Priors:
    """``priors_from`` the latest track list, predicted to the middle of this cloud's revolution."""
    if tracks is None or not len(cloud.points):
        return NO_PRIORS
    return priors_from(tracks, cloud.stamp_s + 0.5 * float(cloud.points["time_s"][-1]))
