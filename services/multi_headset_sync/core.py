"""Shared frames for headset groups, pure: poses, LiDAR transforms and group commands in, shared poses out.

A group's frame is the site frame when every member is calibrated to the LiDAR (nothing to do), else
the primary headset's SLAM frame. A member gets into the primary frame by (in order of preference) the
paper's procedure — everyone at one reference point facing about the same way (``anchor``: an initial
transform from the two reference poses), then a short motion with the headsets moved together and a
Procrustes fit of the synchronized poses (``shared.alignment``) — or, when both it and the primary
are LiDAR-calibrated, by composing their two site transforms. Each member's pose is then published in
the group frame at pose rate with a velocity from its recent poses; a SLAM reset (new session id, or
a jump) marks the member as needing re-anchoring. This is the paper's condition C: members are
hazards for each other with no LiDAR at all.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from shared.alignment import (
    AlignmentLimits,
    AlignmentRefused,
    ModeChoice,
    RigidTransform,
    align_streams,
    rotation_angle_deg,
)
from shared.schemas import FrameTransform, GroupCommand, HeadsetPose, SharedPose, TransformQuality
from shared.schemas.headset import CalibrationStatus

Output = list[SharedPose | FrameTransform]


@dataclass(frozen=True)
class SyncConfig:
    groups: dict[str, tuple[str, ...]] = field(default_factory=dict)  # group -> members, first is primary
    anchor_motion_s: float = 10.0  # the headsets move together this long after the anchor
    attempt_every_s: float = 1.0
    decimate: int = 2  # pair every 2nd member pose (36 Hz at 72 Hz): enough pairs, half the fitting time
    max_collect_s: float = 60.0
    max_rmse_m: float = 0.10
    anchor_tolerance_m: float = 2.0  # the fit may move a member this far from its reference-point estimate
    anchor_tolerance_deg: float = 45.0
    velocity_window_s: float = 0.3
    history_s: float = 40.0
    max_groups: int = 64  # groups made by commands beyond this are refused (a forged flood of ids)
    max_members: int = 32
    jump_m: float = 1.0
    jump_within_s: float = 0.5
    mode: ModeChoice = "auto"
    limits: AlignmentLimits = field(default_factory=lambda: AlignmentLimits(min_path_m=3.0))


@dataclass
class Member:
    headset_id: str
    slam_session_id: str | None = None
    poses: deque[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=deque)  # t, position, xyzw
    site_to_headset: RigidTransform | None = None
    anchored: RigidTransform | None = None  # member frame -> primary frame from the procedure
    anchor_status: CalibrationStatus = "uncalibrated"
    anchor_start_s: float | None = None
    last_attempt_s: float = -np.inf
    anchor_point: np.ndarray | None = None  # the member's SLAM position at the reference point
    anchor_quality: TransformQuality | None = None
    failure_reason: str | None = None
    needs_reanchor: bool = False


@dataclass
class Group:
    group_id: str
    primary: str | None = None
    members: dict[str, Member] = field(default_factory=dict)
    published: dict[str, tuple[str, tuple[float, ...] | None, CalibrationStatus]] = field(
        default_factory=dict
    )

    @property
    def frame(self) -> str:
        if self.members and all(m.site_to_headset is not None for m in self.members.values()):
            return "site"
        return self.primary or "site"


def heading(xyzw: np.ndarray) -> float:
    """Yaw of the headset's forward axis (body x, right-handed z up) in its SLAM frame."""
    forward = Rotation.from_quat(xyzw).apply([1.0, 0.0, 0.0])
    return float(np.arctan2(forward[1], forward[0]))


class MultiHeadsetCore:
    def __init__(self, config: SyncConfig | None = None) -> None:
        self.config = config or SyncConfig()
        self.groups: dict[str, Group] = {}
        self.counters: dict[str, int] = {}
        for group_id, members in self.config.groups.items():
            group = self.groups[group_id] = Group(group_id, members[0] if members else None)
            for headset_id in members:
                group.members[headset_id] = Member(headset_id)

    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    def _memberships(self, headset_id: str) -> list[tuple[Group, Member]]:
        return [(g, g.members[headset_id]) for g in self.groups.values() if headset_id in g.members]

    # --- inputs -------------------------------------------------------------------------------------

    def on_command(self, command: GroupCommand) -> Output:
        group = self.groups.get(command.group_id)
        if group is None:
            if command.action != "join" or len(self.groups) >= self.config.max_groups:
                self._count("commands_refused")
                return []
            group = self.groups[command.group_id] = Group(command.group_id)
        hid = command.headset_id
        if command.action == "join":
            if hid not in group.members and len(group.members) >= self.config.max_members:
                self._count("commands_refused")
                return []
            group.members.setdefault(hid, Member(hid))
            if command.primary or group.primary is None:
                group.primary = hid
            return self._transforms(group, command.stamp_s)
        if command.action == "leave":
            group.members.pop(hid, None)
            group.published.pop(hid, None)
            if group.primary == hid:
                group.primary = next(iter(group.members), None)
            return self._transforms(group, command.stamp_s)
        return self._anchor(group, command.stamp_s)

    def on_transform(self, transform: FrameTransform) -> Output:
        """A LiDAR calibration result from the calibration service (site -> headset)."""
        if transform.source_frame != "site":
            return []
        out: Output = []
        for group, member in self._memberships(transform.headset_id):
            same_map = member.slam_session_id is None or transform.slam_session_id in (
                None,
                member.slam_session_id,
            )
            if transform.status == "calibrated" and same_map:
                member.site_to_headset = RigidTransform.from_quaternion(
                    transform.rotation_xyzw, transform.translation_m
                )
                member.needs_reanchor = False
            elif transform.status in ("uncalibrated", "collecting", "failed"):
                member.site_to_headset = None
            out += self._transforms(group, transform.stamp_s)
        return out

    def on_pose(self, pose: HeadsetPose) -> Output:
        out: Output = []
        position = np.asarray(pose.position_m, dtype=np.float64)
        orientation = np.asarray(pose.orientation_xyzw, dtype=np.float64)
        for group, member in self._memberships(pose.headset_id):
            reset = member.slam_session_id is not None and pose.slam_session_id != member.slam_session_id
            if not reset and member.poses:
                t_last, p_last, _ = member.poses[-1]
                dt = pose.stamp_s - t_last
                if dt < 0:
                    self._count("poses_out_of_order")
                    continue
                reset = (
                    dt <= self.config.jump_within_s
                    and float(np.linalg.norm(position - p_last)) > self.config.jump_m
                )
            if reset:
                out += self._slam_reset(group, member, pose.stamp_s)
            member.slam_session_id = pose.slam_session_id
            if pose.tracking_state != "lost":
                member.poses.append((pose.stamp_s, position, orientation))
                while member.poses and member.poses[0][0] < pose.stamp_s - self.config.history_s:
                    member.poses.popleft()
            out += self._try_fit(group, pose.stamp_s)
            shared = self._shared_pose(group, member, pose.stamp_s)
            if shared is not None:
                out.append(shared)
        return out

    # --- the reference-point procedure --------------------------------------------------------------

    def _anchor(self, group: Group, now: float) -> Output:
        primary = group.members.get(group.primary or "")
        if primary is None or not primary.poses:
            return []
        _, p1, q1 = primary.poses[-1]
        for member in group.members.values():
            if member is primary:
                continue
            if not member.poses:
                member.anchor_status, member.failure_reason = (
                    "failed",
                    "no_pose: no pose at the reference point",
                )
                continue
            _, pj, qj = member.poses[-1]
            initial = RigidTransform.from_yaw(heading(q1) - heading(qj), [0.0, 0.0, 0.0])
            member.anchored = RigidTransform(initial.rotation, p1 - initial.rotation @ pj)
            member.anchor_point = pj
            member.anchor_status, member.anchor_start_s, member.last_attempt_s = "collecting", now, -np.inf
            member.failure_reason, member.needs_reanchor, member.anchor_quality = None, False, None
        self._count("anchors")
        return self._transforms(group, now)

    def _try_fit(self, group: Group, now: float) -> Output:
        primary = group.members.get(group.primary or "")
        if primary is None:
            return []
        out: Output = []
        cfg = self.config
        for member in group.members.values():
            if member is primary or member.anchor_status != "collecting" or member.anchor_start_s is None:
                continue
            start = member.anchor_start_s
            if now - start < cfg.anchor_motion_s or now - member.last_attempt_s < cfg.attempt_every_s:
                continue
            member.last_attempt_s = now
            # Only the motion window: afterwards the headsets are free to part.
            end = start + cfg.anchor_motion_s
            src = [(t, p) for t, p, _ in member.poses if start <= t <= end][:: cfg.decimate]
            dst = [(t, p) for t, p, _ in primary.poses if start <= t <= end]
            try:
                if len(src) < 2 or len(dst) < 2:
                    raise AlignmentRefused("no_overlap", "no synchronized poses since the anchor")
                result = align_streams(
                    np.array([t for t, _ in src]),
                    np.array([p for _, p in src]),
                    np.array([t for t, _ in dst]),
                    np.array([p for _, p in dst]),
                    cfg.mode,
                    cfg.limits,
                )
                assert member.anchored is not None
                # Compared where it matters, at the reference point (a translation alone mixes in the yaw).
                assert member.anchor_point is not None
                moved = float(
                    np.linalg.norm(
                        result.transform.apply(member.anchor_point)
                        - member.anchored.apply(member.anchor_point)
                    )
                )
                turned = rotation_angle_deg(result.transform.rotation, member.anchored.rotation)
                if result.rmse_m > cfg.max_rmse_m:
                    raise AlignmentRefused(
                        "residual_too_high", f"rmse {result.rmse_m:.3f} m: were the headsets moved together?"
                    )
                if moved > cfg.anchor_tolerance_m or turned > cfg.anchor_tolerance_deg:
                    raise AlignmentRefused(
                        "disagrees_with_anchor",
                        f"the motion fit is {moved:.2f} m / {turned:.0f}° from the reference point",
                    )
            except AlignmentRefused as exc:
                if now - start > cfg.max_collect_s:
                    member.anchor_status, member.failure_reason = "failed", str(exc)
                    self._count("anchor_failures")
                    out += self._transforms(group, now)
                continue
            member.anchored = result.transform
            member.anchor_status, member.failure_reason = "calibrated", None
            member.anchor_quality = TransformQuality(
                rmse_m=result.rmse_m,
                samples=result.samples,
                path_length_m=result.path_length_m,
                mode=result.mode,
                singular_values=result.singular_values,
            )
            self._count("anchored")
            out += self._transforms(group, now)
        return out

    def _slam_reset(self, group: Group, member: Member, now: float) -> Output:
        self._count("slam_resets")
        last_good = self._shared_pose(group, member, now)
        member.poses.clear()
        member.site_to_headset = None  # the calibration service will publish the new one
        affected = list(group.members.values()) if member.headset_id == group.primary else [member]
        for m in affected:
            if m.headset_id != group.primary:
                m.anchored, m.anchor_status, m.anchor_quality = None, "uncalibrated", None
            m.needs_reanchor = True
            m.failure_reason = f"slam_reset of {member.headset_id}: stand at the reference point again"
        out: Output = self._transforms(group, now)
        if last_good is not None:  # tell the group its last good position is all it will get for now
            out.append(last_good.model_copy(update={"needs_reanchor": True}))
        return out

    # --- outputs ------------------------------------------------------------------------------------

    def to_group(self, group: Group, member: Member) -> tuple[RigidTransform | None, CalibrationStatus]:
        """Member frame -> group frame, and how it was obtained."""
        if group.frame == "site":
            assert member.site_to_headset is not None
            return member.site_to_headset.inverse(), "calibrated"
        if member.headset_id == group.primary:
            return (
                (None, "uncalibrated") if member.needs_reanchor else (RigidTransform.identity(), "calibrated")
            )
        primary = group.members[group.primary or ""]
        if member.anchored is not None and member.anchor_status in ("collecting", "calibrated"):
            return member.anchored, member.anchor_status
        if member.site_to_headset is not None and primary.site_to_headset is not None:
            return primary.site_to_headset.compose(member.site_to_headset.inverse()), "calibrated"
        return None, member.anchor_status if member.anchor_status == "failed" else "uncalibrated"

    def _transforms(self, group: Group, now: float) -> Output:
        """Transform messages of the members whose transform or status changed."""
        out: Output = []
        frame = group.frame
        for member in group.members.values():
            transform, status = self.to_group(group, member)
            key = (
                frame,
                None if transform is None else (*transform.quaternion_xyzw(), *transform.translation_tuple()),
                status,
            )
            if group.published.get(member.headset_id) == key:
                continue
            group.published[member.headset_id] = key
            transform = transform or RigidTransform.identity()
            out.append(
                FrameTransform(
                    stamp_s=now,
                    frame_id=frame,
                    headset_id=member.headset_id,
                    source_frame=member.headset_id,
                    group_id=group.group_id,
                    slam_session_id=member.slam_session_id,
                    status=status,
                    progress=1.0 if status == "calibrated" else 0.0,
                    rotation_xyzw=transform.quaternion_xyzw(),
                    translation_m=transform.translation_tuple(),
                    quality=member.anchor_quality if status == "calibrated" and frame != "site" else None,
                    failure_reason=member.failure_reason,
                )
            )
        return out

    def _shared_pose(self, group: Group, member: Member, now: float) -> SharedPose | None:
        transform, _ = self.to_group(group, member)
        if transform is None or not member.poses:
            return None
        t, p, q = member.poses[-1]
        window = [(tt, pp) for tt, pp, _ in member.poses if tt >= t - self.config.velocity_window_s]
        velocity = np.zeros(3)
        if len(window) >= 2 and window[-1][0] > window[0][0]:
            times = np.array([tt for tt, _ in window])
            points = np.array([pp for _, pp in window])
            centred = times - times.mean()
            velocity = (centred[:, None] * (points - points.mean(axis=0))).sum(axis=0) / (centred**2).sum()
        orientation = Rotation.from_matrix(transform.rotation) * Rotation.from_quat(q)
        x, y, z, w = orientation.as_quat()
        return SharedPose(
            stamp_s=t,
            frame_id=group.frame,
            group_id=group.group_id,
            headset_id=member.headset_id,
            position_m=transform.apply(p).tolist(),
            orientation_xyzw=(float(x), float(y), float(z), float(w)),
            velocity_mps=transform.rotate(velocity).tolist(),
            needs_reanchor=member.needs_reanchor,
        )
