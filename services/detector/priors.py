"""What the tracker already knows, fed back to the detector: where each established object should be now.

One revolution cannot tell some things apart that the track's history can:
- a car driving away seen end-on shows one 1.8 m face, cyclist-sized (and one partly hidden, a piece);
  its track knows it is a 4.5 m car and where it should be, so the face is completed to that car,
  not reported as a cyclist 2 m off;
- a pedestrian a few decimetres from a car joins the car's cluster; the two tracks' predicted footprints
  split the cluster between them again.
Priors are established tracks (``min_hits``, so that a wrong detection cannot confirm itself) predicted
to the revolution's time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.detector.boxes import ExpectedCar
from shared.schemas import PointCloud, TrackList

MIN_SPEED_FOR_HEADING_MPS = 1.0  # slower than this the velocity's direction is noise; the box's yaw is kept


@dataclass(frozen=True)
class Priors:
    """Predicted footprints (N rectangles in the ground plane) of established tracks."""

    center_xy: np.ndarray  # (N, 2)
    yaw: np.ndarray  # (N,)
    length_width: np.ndarray  # (N, 2)
    is_car: np.ndarray  # (N,) bool
    velocity_xy: np.ndarray  # (N, 2)
    t_s: float = 0.0  # the time the centres are predicted to

    def __len__(self) -> int:
        return len(self.yaw)

    def distances(self, xy: np.ndarray) -> np.ndarray:
        """(P, N) distance of each point from each footprint (0 inside)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        d = xy[:, None, :] - self.center_xy[None, :, :]
        along = np.abs(c * d[..., 0] + s * d[..., 1]) - self.length_width[:, 0] / 2
        across = np.abs(-s * d[..., 0] + c * d[..., 1]) - self.length_width[:, 1] / 2
        return np.asarray(np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0)))


NO_PRIORS = Priors(np.empty((0, 2)), np.empty(0), np.empty((0, 2)), np.empty(0, bool), np.empty((0, 2)))


def priors_from(
    tracks: TrackList | None, t: float, min_hits: int = 5, max_age_s: float = 0.5, max_misses: int = 3
) -> Priors:
    """The established tracks of ``tracks`` (if not older than ``max_age_s`` at ``t``) predicted to ``t``:
    confirmed ones, and coasting ones unseen for at most ``max_misses`` revolutions (a car hidden for a
    moment by another crossing in front of it; its first pieces seen again are completed from it)."""
    if tracks is None or not tracks.tracks or not 0.0 <= t - tracks.stamp_s <= max_age_s:
        return NO_PRIORS
    kept = [
        tr
        for tr in tracks.tracks
        if tr.state != "tentative" and tr.misses <= max_misses and tr.hits >= min_hits
    ]
    if not kept:
        return NO_PRIORS
    dt = t - tracks.stamp_s
    pos = np.array([tr.position_m[:2] for tr in kept]) + dt * np.array([tr.velocity_mps[:2] for tr in kept])
    vel = np.array([tr.velocity_mps[:2] for tr in kept])
    moving = np.hypot(vel[:, 0], vel[:, 1]) > MIN_SPEED_FOR_HEADING_MPS
    yaw = np.where(moving, np.arctan2(vel[:, 1], vel[:, 0]), [tr.box.yaw_rad for tr in kept])
    size = np.array([tr.box.size_m[:2] for tr in kept])
    return Priors(pos, yaw, size, np.array([tr.object_class == "car" for tr in kept]), vel, t)


RIDER_SPEED_MPS = 2.5  # faster than a brisk walk: someone upright going this fast rides something
RIDER_MATCH_M = 0.3  # the object's points lie this close to the track's predicted footprint


def riding(distance: np.ndarray, priors: Priors) -> bool:
    """Whether an object (its points' ``distances`` to each prior's footprint, (P, N)) lies on a track
    that is not a car and moves faster than anyone walks: the track its points are nearest on average
    (a walker beside a scooter, both tracked, is on its own track)."""
    if not len(priors) or not len(distance):
        return False
    k = int(distance.mean(axis=0).argmin())
    speed = float(np.hypot(*priors.velocity_xy[k]))
    return bool(distance[:, k].min() <= RIDER_MATCH_M and speed >= RIDER_SPEED_MPS and not priors.is_car[k])


def revolution_priors(tracks: TrackList | None, cloud: PointCloud) -> Priors:
    """``priors_from`` the latest track list, predicted to the middle of this cloud's revolution."""
    if tracks is None or not len(cloud.points):
        return NO_PRIORS
    return priors_from(tracks, cloud.stamp_s + 0.5 * float(cloud.points["time_s"][-1]))


TOUCH_M = 0.3  # a point this close to a predicted footprint may belong to it
CAR_HOLDS_M = 0.5


def split_by_priors(
    members: list[np.ndarray], distance: np.ndarray, priors: Priors, min_points: int
) -> list[np.ndarray]:
    """Clusters touched by two or more established tracks whose footprints do not overlap (a pedestrian
    beside a car) are split between them, each point to the nearest footprint; points more than 1 m from
    all of them stay together as something else. ``distance``: (points, priors), from ``Priors``."""
    out = []
    for m in members:
        d = distance[m]
        touching = np.nonzero((d <= TOUCH_M).sum(axis=0) >= min_points)[0]
        if len(touching) < 2 or _overlapping(priors, touching):
            out.append(m)
            continue
        owner = touching[np.argmin(d[:, touching], axis=1)]
        owner = np.where(d[np.arange(len(m)), owner] <= 1.0, owner, -1)
        groups = [m[owner == k] for k in np.unique(owner)]
        big = [g for g in groups if len(g) >= min_points]
        if len(big) < 2:
            out.append(m)
            continue
        small = [g for g in groups if len(g) < min_points]
        big.sort(key=len, reverse=True)
        big[0] = np.concatenate([big[0], *small])  # no point is lost
        out.extend(big)
    return out


BESIDE_M = 1.0  # a group off a car's footprint no larger than this across (a person, not a piece of car)
UPRIGHT_M = 1.2  # and this tall above the car's lowest point: a person stands, a car's piece lies low


def split_off_cars(
    members: list[np.ndarray], distance: np.ndarray, priors: Priors, xyz: np.ndarray, min_points: int
) -> list[np.ndarray]:
    """A cluster mostly on one established car's predicted footprint with an upright, person-sized group
    of its points beyond ``CAR_HOLDS_M`` of it is the car and someone a step from it: a pedestrian
    coming out from behind the car's end, whose own track was lost while the car hid them (so
    ``split_by_priors``, which needs both tracks, kept them together, and the car's box stretched over
    both, its centre up to 0.9 m off). The group is split off; a piece of the car beyond a lagging
    prediction is low or as wide as the car, and stays."""
    cars = np.nonzero(priors.is_car)[0]
    if not len(cars):
        return members
    out = []
    for m in members:
        d = distance[m][:, cars]
        on = (d <= TOUCH_M).mean(axis=0)
        k = int(np.argmax(on))
        beyond = d[:, k] > CAR_HOLDS_M
        if on[k] < 0.5 or np.count_nonzero(beyond) < min_points:
            out.append(m)
            continue
        yaw = float(priors.yaw[cars[k]])
        axes = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        group = xyz[m[beyond]]
        spread = np.ptp(group[:, :2] @ axes, axis=0)
        upright = group[:, 2].max() - xyz[m, 2].min() >= UPRIGHT_M
        if spread.max() <= BESIDE_M and upright:
            out += [m[~beyond], m[beyond]]
        else:
            out.append(m)
    return out


def _overlapping(priors: Priors, which: np.ndarray) -> bool:
    """Whether any two of these footprints overlap (two tracks on one object: not a reason to split)."""
    sub = Priors(
        priors.center_xy[which],
        priors.yaw[which],
        priors.length_width[which],
        priors.is_car[which],
        priors.velocity_xy[which],
    )
    d = sub.distances(sub.center_xy)  # [i, j]: centre i from footprint j
    np.fill_diagonal(d, np.inf)
    return bool((d < 0.2).any())


def known_car(distance: np.ndarray, priors: Priors, t_s: float) -> ExpectedCar | None:
    """The car track whose predicted footprint holds (almost) all these points (within
    ``CAR_HOLDS_M``: the prediction is a revolution old), unless another established object (a
    pedestrian behind the car) holds most of them; its centre predicted on to ``t_s``, the points' time
    (a car scanned at the start of the revolution is 0.4 m behind its mid-revolution prediction at
    8 m/s, and completing the piece toward that prediction pushed the track's speed up, revolution after
    revolution)."""
    held = (distance <= CAR_HOLDS_M).mean(axis=0)
    if ((distance <= TOUCH_M).mean(axis=0)[~priors.is_car] >= 0.5).any():
        return None
    held = np.where(priors.is_car, held, 0.0)
    best = int(np.argmax(held))
    if held[best] < 0.9:
        return None
    length, width = priors.length_width[best]
    centre = priors.center_xy[best] + priors.velocity_xy[best] * (t_s - priors.t_s)
    return ExpectedCar(float(priors.yaw[best]), float(length), float(width), centre)


def known_other(distance: np.ndarray, priors: Priors) -> bool:
    """Whether these points lie (almost) all within one established non-car track's predicted footprint
    and in no car's: a pedestrian or a cyclist seen in part, whatever its shape says."""
    held = (distance <= CAR_HOLDS_M).mean(axis=0)
    return bool((held[~priors.is_car] >= 0.9).any() and not (held[priors.is_car] >= 0.5).any())


def deskew_seam(
    members: list[np.ndarray],
    xyz: np.ndarray,
    times: np.ndarray,
    revolution_s: float,
    distance: np.ndarray | None,
    priors: Priors,
) -> None:
    """Objects on the revolution's seam (the azimuth where one revolution ends and the next begins) are
    seen in two parts a revolution apart: a car at 8 m/s has moved 0.8 m between them, and one box over
    both is stretched and off, its mean time meaningless. The part seen earlier is moved on by the
    velocity of the established track holding the cluster; ``xyz`` and ``times`` are changed in place, so
    that the cluster's points describe the object at the later part's time. With no such track the
    cluster is left as it is (keeping only its larger part instead made fragments: busy, 10 seeds, 12
    more false positives). A cluster is on the seam when its points' times span more than half a
    revolution."""
    if distance is None or not len(priors):
        return
    for m in members:
        t = times[m]
        t_min, t_max = float(t.min()), float(t.max())
        if t_max - t_min <= 0.5 * revolution_s:
            continue
        held = (distance[m] <= CAR_HOLDS_M).mean(axis=0)
        owner = int(np.argmax(held))
        if held[owner] < 0.5:
            continue
        target = float(t[t > 0.5 * (t_min + t_max)].mean())
        xyz[m, :2] += priors.velocity_xy[owner] * (target - t)[:, None]
        times[m] = target


def join_by_priors(members: list[np.ndarray], distance: np.ndarray, priors: Priors) -> list[np.ndarray]:
    """Clusters that all lie within one established cyclist's or pedestrian's predicted footprint (and
    no other's) are pieces of it — a cyclist cut in two by a pedestrian crossing in front, whose shadow
    the range image did not show — and are joined. Cars' pieces are joined by their completed box."""
    if len(members) < 2:
        return members
    held = np.array([(distance[m] <= CAR_HOLDS_M).mean(axis=0) >= 0.9 for m in members])  # (C, N)
    held[:, priors.is_car] = False
    owner = np.where(held.sum(axis=1) == 1, held.argmax(axis=1), -1)
    out, joined = [], set()
    for k in np.unique(owner[owner >= 0]):
        parts = np.nonzero(owner == k)[0]
        if len(parts) >= 2:
            out.append(np.concatenate([members[i] for i in parts]))
            joined.update(parts.tolist())
    return out + [m for i, m in enumerate(members) if i not in joined]
