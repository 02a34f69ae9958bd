"""Calibration and multi-headset sync: the pure cores on seeded walks, then both services on a real bus."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from evaluation.calibration import _pose, calibration_walk, multi_headset_trial
from services.calibration.core import CalibrationConfig, CalibrationCore, site_transform_message
from services.calibration.store import TransformStore
from services.multi_headset_sync.core import MultiHeadsetCore, SyncConfig
from shared.alignment import RigidTransform, rotation_angle_deg
from shared.schemas import (
    CalibrationCommand,
    FrameTransform,
    GroupCommand,
    HeadsetPose,
    SharedPose,
    TrackList,
    decode,
)


def run(core: CalibrationCore, events: list) -> list[FrameTransform]:
    out: list[FrameTransform] = []
    for _, message in events:
        out += core.on_pose(message) if isinstance(message, HeadsetPose) else core.on_tracks(message)
    return out


def last_calibrated(messages: list[FrameTransform]) -> FrameTransform:
    calibrated = [m for m in messages if m.status == "calibrated"]
    assert calibrated, (
        f"never calibrated; last states: {[(m.status, m.failure_reason) for m in messages[-3:]]}"
    )
    return calibrated[-1]


def errors(message: FrameTransform, truth: RigidTransform) -> tuple[float, float]:
    got = RigidTransform.from_quaternion(message.rotation_xyzw, message.translation_m)
    return rotation_angle_deg(got.rotation, truth.rotation), float(
        np.linalg.norm(got.translation - truth.translation)
    )


def test_the_wearer_is_found_among_five_walkers() -> None:
    truth, events = calibration_walk("five_walkers", 3)
    out = run(CalibrationCore(), events)
    final = last_calibrated(out)
    assert final.quality is not None and final.quality.ego_track_id == 0
    rot, trans = errors(final, truth)
    assert rot < 0.5 and trans < 0.05
    progress = [m.progress for m in out if m.status == "collecting"]
    assert progress == sorted(progress) and 0.5 < max(progress) < 1.0  # "keep walking — 60 %"


def test_two_tracks_that_fit_equally_well_are_not_guessed_between() -> None:
    _, events = calibration_walk("clean", 4)
    doubled = []
    for t, message in events:
        if isinstance(message, TrackList):
            twin = message.tracks[0].model_copy(update={"track_id": 7})
            message = message.model_copy(update={"tracks": [*message.tracks, twin]})
        doubled.append((t, message))
    out = run(CalibrationCore(), doubled)
    assert not [m for m in out if m.status == "calibrated"]
    assert any((m.failure_reason or "").startswith("ambiguous_ego") for m in out)


def test_a_restart_serves_the_stored_transform_for_the_same_slam_session(tmp_path: Path) -> None:
    _, events = calibration_walk("clean", 5)
    final = last_calibrated(run(CalibrationCore(store=TransformStore(tmp_path)), events))
    again = CalibrationCore(store=TransformStore(tmp_path))
    first = again.on_pose(_pose("hs1", 100.0, np.zeros(3), 0.0, session="s1"))
    assert first[0].status == "calibrated" and first[0].rotation_xyzw == final.rotation_xyzw
    other_map = CalibrationCore(store=TransformStore(tmp_path)).on_pose(
        _pose("hs1", 100.0, np.zeros(3), 0.0, session="s2")
    )
    assert other_map[0].status == "collecting"


def test_a_slam_reset_or_a_pose_jump_starts_a_new_walk() -> None:
    _, events = calibration_walk("clean", 6)
    core = CalibrationCore()
    last_calibrated(run(core, events))
    t = events[-1][0]
    reset = core.on_pose(_pose("hs1", t + 0.02, np.zeros(3), 0.0, session="s2"))
    assert reset[0].status == "collecting" and reset[0].failure_reason.startswith("slam_reset")

    core = CalibrationCore()
    last_calibrated(run(core, events))
    last_pose = next(m for _, m in reversed(events) if isinstance(m, HeadsetPose))
    jumped = core.on_pose(_pose("hs1", last_pose.stamp_s + 0.014, np.array(last_pose.position_m) + 3.0, 0.0))
    assert jumped[0].status == "collecting" and jumped[0].failure_reason.startswith("pose_jump")
    assert core.counters["pose_jumps"] == 1


def _replayed(events: list, dt: float, headset_shift: np.ndarray) -> list:
    """The walk's second half again, ``dt`` later: the wearer is back mid-walk (a looped scenario).
    ``headset_shift`` moves the headset's SLAM positions only (its frame moved, the wearer did not)."""
    half = events[len(events) // 2 :]
    out = []
    for t, message in half:
        update: dict = {"stamp_s": message.stamp_s + dt}
        if isinstance(message, HeadsetPose):
            update["position_m"] = tuple(np.array(message.position_m) + headset_shift)
        out.append((t + dt, message.model_copy(update=update)))
    return out


def test_after_a_pose_jump_the_old_transform_is_used_again_once_the_lidar_confirms_the_wearer_moved() -> None:
    _, events = calibration_walk("clean", 6)
    core = CalibrationCore()
    before = last_calibrated(run(core, events))
    dt = events[-1][0] - events[len(events) // 2][0] + 0.1
    out = run(core, _replayed(events, dt, np.zeros(3)))
    assert out[0].status == "collecting" and out[0].failure_reason.startswith("pose_jump")
    restored = [m for m in out if m.status == "calibrated"]
    assert restored and core.counters["jump_verified"] == 1
    assert restored[0].rotation_xyzw == before.rotation_xyzw
    assert restored[0].stamp_s - out[0].stamp_s < 2.5  # a second of checks, not a new 8 s walk


def test_a_jump_that_moved_the_slam_frame_is_not_taken_for_a_move_of_the_wearer() -> None:
    _, events = calibration_walk("clean", 6)
    core = CalibrationCore()
    last_calibrated(run(core, events))
    dt = events[-1][0] - events[len(events) // 2][0] + 0.1
    out = run(core, _replayed(events, dt, np.array([1.5, -1.0, 0.0])))
    assert core.counters.get("jump_verified", 0) == 0
    assert out[0].failure_reason.startswith("pose_jump")
    assert core.counters["jump_refuted"] == 1
    assert all(m.status == "collecting" for m in out) and out[-1].progress > 0.5  # a new walk instead


def test_drift_between_headset_and_ego_track_is_flagged() -> None:
    _, events = calibration_walk("clean", 8)
    core = CalibrationCore(CalibrationConfig(full_refines=0))
    last_calibrated(run(core, events[: len(events) * 2 // 3]))
    drifted = []
    for t, message in events[len(events) * 2 // 3 :]:
        if isinstance(message, HeadsetPose):  # the SLAM map slides away slowly, no jump
            shift = np.array([0.3, 0.3, 0.0]) * (t - events[len(events) * 2 // 3][0])
            message = message.model_copy(update={"position_m": tuple(np.array(message.position_m) + shift)})
        drifted.append((t, message))
    out = run(core, drifted)
    assert any(m.status == "drifting" and m.failure_reason.startswith("drift") for m in out)


@pytest.mark.parametrize(("tilt_deg", "accepted"), [(1.0, True), (5.0, False)])
def test_a_transform_tilted_between_two_gravity_aligned_frames_is_refused(
    tilt_deg: float, accepted: bool
) -> None:
    """A headset's SLAM frame is gravity aligned, as the site is: a 6-DoF fit that tilts one against the
    other by more than 2° is wrong whatever its residual (here the frame really is tilted, as no real
    headset's is, so the 6-DoF fit finds the tilt exactly)."""
    _, events = calibration_walk("clean", 5)
    tilt = RigidTransform(
        np.array(
            [[1, 0, 0], [0, np.cos(np.radians(tilt_deg)), -np.sin(np.radians(tilt_deg))],
             [0, np.sin(np.radians(tilt_deg)), np.cos(np.radians(tilt_deg))]]
        ),
        np.zeros(3),
    )  # fmt: skip
    tilted = [
        (t, m.model_copy(update={"position_m": tuple(tilt.apply(np.array([m.position_m]))[0])}))
        if isinstance(m, HeadsetPose)
        else (t, m)
        for t, m in events
    ]
    out = run(CalibrationCore(CalibrationConfig(mode="6dof")), tilted)
    assert bool([m for m in out if m.status == "calibrated"]) is accepted
    if not accepted:
        assert any((m.failure_reason or "").startswith("tilted") for m in out)


def test_a_transform_comes_with_an_uncertainty_that_covers_its_error() -> None:
    truth, events = calibration_walk("outliers", 2)
    final = last_calibrated(run(CalibrationCore(), events))
    assert final.quality is not None and final.quality.uncertainty_m is not None
    _, trans = errors(final, truth)
    # outliers included, the RMS over every pair is far above the inliers' and above the error
    assert final.quality.uncertainty_m >= 2 * final.quality.rmse_m and final.quality.uncertainty_m > trans


def test_commands_start_cancel_and_reset() -> None:
    _, events = calibration_walk("clean", 9)
    core = CalibrationCore(CalibrationConfig(auto_start=False))
    assert core.on_pose(events[0][1])[0].status == "uncalibrated"  # type: ignore[arg-type]
    command = CalibrationCommand(stamp_s=0.1, frame_id="hs1", headset_id="hs1", action="start")
    assert core.on_command(command)[0].status == "collecting"
    cancel = command.model_copy(update={"action": "cancel"})
    assert core.on_command(cancel)[0].status == "uncalibrated"


# --- multi-headset -----------------------------------------------------------------------------------


def test_a_member_is_aligned_to_the_primary_by_the_reference_point_procedure() -> None:
    result = multi_headset_trial(2)
    assert result["ok"] and result["pose_err_m"] < 0.05 and result["rot_err_deg"] < 0.5


def site_transform(headset: str, transform: RigidTransform, stamp: float = 0.0) -> FrameTransform:
    return site_transform_message(headset, transform, stamp_s=stamp, slam_session_id="s1")


def test_when_every_member_is_lidar_calibrated_the_group_frame_is_the_site() -> None:
    core = MultiHeadsetCore(SyncConfig(groups={"team": ("a", "b")}))
    frames = {"a": RigidTransform.from_yaw(0.5, [1, 2, 0]), "b": RigidTransform.from_yaw(-2.0, [-4, 3, 0])}
    for hid, frame in frames.items():
        core.on_transform(site_transform(hid, frame))
    site_point = np.array([3.0, 4.0, 1.6])
    out = core.on_pose(_pose("b", 1.0, frames["b"].apply(site_point), 0.0))
    shared = [m for m in out if isinstance(m, SharedPose)]
    assert shared and shared[0].frame_id == "site"
    assert np.allclose(shared[0].position_m, site_point, atol=1e-9)


def test_a_slam_reset_marks_the_member_as_needing_re_anchoring() -> None:
    core = MultiHeadsetCore(SyncConfig(groups={"team": ("a", "b")}))
    for t in np.arange(0, 1, 1 / 72):
        core.on_pose(_pose("a", t, np.array([t, 0, 1.6]), 0.0))
        core.on_pose(_pose("b", t, np.array([t, 0, 1.6]), 0.0))
    core.on_command(
        GroupCommand(stamp_s=1.0, frame_id="team", group_id="team", headset_id="a", action="anchor")
    )
    out = core.on_pose(_pose("b", 1.01, np.array([1.0, 0, 1.6]), 0.0, session="s2"))
    flagged = [m for m in out if isinstance(m, SharedPose)]
    transforms = [m for m in out if isinstance(m, FrameTransform) and m.headset_id == "b"]
    assert flagged and flagged[0].needs_reanchor
    assert transforms[-1].status == "uncalibrated" and "reference point" in (
        transforms[-1].failure_reason or ""
    )


def test_shared_pose_velocity_comes_from_the_member_poses() -> None:
    core = MultiHeadsetCore(SyncConfig(groups={"solo": ("a",)}))
    out = []
    for t in np.arange(0, 1, 1 / 72):
        out = core.on_pose(_pose("a", t, np.array([1.2 * t, -0.5 * t, 1.6]), 0.0))
    shared = [m for m in out if isinstance(m, SharedPose)][-1]
    assert shared.velocity_mps == pytest.approx((1.2, -0.5, 0.0), abs=1e-6)


# --- the services on a real bus ------------------------------------------------------------------------


def test_calibration_service_calibrates_and_serves_the_transform_after_a_restart(
    processes, router_endpoint: str, tmp_path: Path
) -> None:
    from shared.bus import BusSettings, Inbox, open_bus
    from shared.topics import Topics
    from tests.conftest import wait_until

    topics = Topics("cal")
    args = [
        "--bus.site",
        "cal",
        "--bus.connect",
        router_endpoint,
        "--state-dir",
        str(tmp_path),
        "--instance",
        "c1",
    ]
    truth, events = calibration_walk("clean", 10)
    inbox = Inbox()
    with open_bus(BusSettings(site="cal", connect=[router_endpoint])) as bus:
        proc = processes.python("-m", "services.calibration", *args)
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("calibration", "c1"), 1.0)), 20.0)
        bus.subscribe(topics.headset_transform("hs1"), inbox, depth=1000)
        poses = bus.publisher(topics.headset_pose("hs1"), HeadsetPose, congestion="block")
        tracks = bus.publisher(topics.tracks(), TrackList, congestion="block")
        time.sleep(0.3)
        started = time.monotonic()
        for t, message in events:  # at four times real time
            while time.monotonic() - started < t / 4:
                time.sleep(0.002)
            (poses if isinstance(message, HeadsetPose) else tracks).put(message)
        received: list[FrameTransform] = []

        def calibrated() -> bool:
            while (sample := inbox.get(0.05)) is not None:
                received.append(decode(sample.payload, FrameTransform))
            return any(m.status == "calibrated" for m in received)

        assert wait_until(calibrated, 15.0)
        rot, trans = errors(last_calibrated(received), truth)
        assert rot < 0.5 and trans < 0.05
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
        assert list(tmp_path.glob("hs1__s1.json"))

        processes.python("-m", "services.calibration", *args)
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("calibration", "c1"), 1.0)), 20.0)
        received.clear()
        time.sleep(0.3)
        poses.put(_pose("hs1", 1000.0, np.zeros(3), 0.0, session="s1"))
        assert wait_until(calibrated, 10.0)


def test_multi_headset_sync_service_publishes_shared_poses(processes, router_endpoint: str) -> None:
    from shared.bus import BusSettings, Inbox, open_bus
    from shared.topics import Topics
    from tests.conftest import wait_until

    topics = Topics("mhs")
    env = {"ARCAS_MULTI_HEADSET_SYNC__GROUPS": json.dumps({"team": ["a", "b"]})}
    proc = processes.python(
        "-m", "services.multi_headset_sync", "--bus.site", "mhs", "--bus.connect", router_endpoint, env=env
    )
    frames = {"a": RigidTransform.from_yaw(0.5, [1, 2, 0]), "b": RigidTransform.from_yaw(-2.0, [-4, 3, 0])}
    inbox = Inbox()
    with open_bus(BusSettings(site="mhs", connect=[router_endpoint])) as bus:
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("multi_headset_sync", "*"), 1.0)), 20.0)
        bus.subscribe(topics.group_pose("team", "*"), inbox, depth=100)
        pubs = {hid: bus.publisher(topics.headset_transform(hid), FrameTransform) for hid in frames}
        poses = {hid: bus.publisher(topics.headset_pose(hid), HeadsetPose) for hid in frames}
        time.sleep(0.3)
        for hid, frame in frames.items():
            pubs[hid].put(site_transform(hid, frame))
        time.sleep(0.3)
        site_point = np.array([2.0, -1.0, 1.6])
        got: list[SharedPose] = []

        def shared() -> bool:
            poses["b"].put(_pose("b", time.time(), frames["b"].apply(site_point), 0.0))
            while (sample := inbox.get(0.05)) is not None:
                got.append(decode(sample.payload, SharedPose))
            return bool(got)

        assert wait_until(shared, 10.0)
    assert got[-1].frame_id == "site" and np.allclose(got[-1].position_m, site_point, atol=1e-6)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) == 0


def test_eval_calibration_prints_every_case(processes) -> None:
    proc = processes.python("-m", "arcas", "eval-calibration", "--seeds", "1", "--json")
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    report = json.loads(out.strip().splitlines()[-1])
    assert set(report) == {"clean", "outliers", "clock_offset", "five_walkers", "multi_headset"}
    assert report["clean"]["failures"] == 0 and report["clean"]["rot_err_deg_max"] < 0.5
    assert report["multi_headset"]["pose_err_m_max"] < 0.05


def test_the_wearer_is_told_apart_by_a_cost_that_drift_does_not_saturate() -> None:
    """A third of a metre of AR drift puts many pairs beyond the 0.4 m inlier threshold: the MSAC costs
    of the wearer and of a walker turning the other way saturate alike, the identity cost (capped at
    1.5 m) tells them apart by more than the ego margin."""
    from shared.alignment import msac_cost, robust_fit

    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 12.0, 120)
    walk = np.c_[1.2 * np.minimum(t, 6.0), 1.2 * np.clip(t - 6.0, 0.0, None), np.full(len(t), 1.6)]  # an L
    drift = np.c_[0.35 * np.sin(0.9 * t), 0.35 * np.cos(0.6 * t), np.zeros(len(t))]  # what ARKit does
    headset = walk + drift + rng.normal(0.0, 0.05, walk.shape)
    mirrored = np.c_[walk[:, 0], 3.0 - walk[:, 1], walk[:, 2]]  # 3 m aside, turning the other way
    core = CalibrationCore()
    limits, margin = core.config.limits, core.config.ego_margin
    wearer, other = (robust_fit(src, headset, "4dof", limits) for src in (walk, mirrored))
    assert msac_cost(other, limits) < margin * msac_cost(wearer, limits)  # by MSAC: ambiguous
    assert core._identity_cost(other) > margin * core._identity_cost(wearer)  # the wearer


def _fit_with_residuals(offsets: np.ndarray, rate_hz: float = 10.0):
    """An identity fit whose pairs sit ``offsets`` (N,) metres apart along x, at ``rate_hz``, oldest first."""
    from shared.alignment import Alignment

    n = len(offsets)
    src = np.c_[np.arange(n) * 0.1, np.sin(np.arange(n) * 0.1), np.full(n, 1.6)]
    dst = src + np.c_[offsets, np.zeros(n), np.zeros(n)]
    inliers = np.abs(offsets) < 0.4
    return Alignment(
        RigidTransform.identity(), "4dof", 0.01, (1.0, 1.0, 0.0), n, int(inliers.sum()), 20.0,
        0.0, inliers, src, dst, np.arange(n) / rate_hz,
    )  # fmt: skip


def test_consensus_is_counted_at_twice_the_inlier_threshold_and_an_imprecise_fit_places_nothing() -> None:
    core = CalibrationCore()
    cfg = core.config
    assert cfg.consensus_m > cfg.limits.inlier_threshold_m
    # 70 % of the pairs 0.6 m off (a drifting frame): outliers of the fit, yet a consensus
    drifting = _fit_with_residuals(np.r_[np.full(70, 0.6), np.zeros(30)])
    assert core._refuse(drifting) is None
    # half the pairs a metre off: no consensus
    split = _fit_with_residuals(np.r_[np.full(50, 1.0), np.zeros(50)])
    assert (core._refuse(split) or "").startswith("no_consensus: 50%")
    # a consensus, but 30 % of the (older) pairs 3 m off: 3 × RMS = 3 × √(0.3 × 9) = 4.93 m > 4 m
    scattered = _fit_with_residuals(np.r_[np.full(30, 3.0), np.zeros(70)])
    assert core._uncertainty(scattered) == pytest.approx(3 * np.sqrt(0.3 * 9.0))
    assert (core._refuse(scattered) or "").startswith("imprecise")


def test_the_uncertainty_is_the_fit_s_latest_residual_when_that_is_worse() -> None:
    """A window fitted to a drifting frame places its newest pairs worst, and those are where the
    wearer is now: the uncertainty is 3 × the RMS of the last second's pairs when above the whole's."""
    core = CalibrationCore()
    late = _fit_with_residuals(np.r_[np.full(110, 0.1), np.full(10, 0.5)])  # the newest 10 pairs 0.5 m off
    # the last second, both ends in: those 10 and the one before (11.9 - 10.9 s)
    assert core._uncertainty(late) == pytest.approx(3 * np.sqrt((10 * 0.25 + 0.01) / 11))
    early = _fit_with_residuals(np.r_[np.full(10, 0.5), np.full(110, 0.1)])  # the same pairs, oldest worst
    assert core._uncertainty(early) == pytest.approx(3 * np.sqrt((10 * 0.25 + 110 * 0.01) / 120))


def test_a_drifting_wearer_is_solved_on_its_own_track_whatever_fits_the_window_better() -> None:
    """Once the wearer's track is known, a stranger whose stretch fits a drifted window better (here: one
    who walks exactly the headset's drifted path, 8 m aside) is not taken for it, nor does it block the
    recalibration on the wearer's own track."""
    from evaluation.advio import _track

    core = CalibrationCore()
    circle = lambda t: np.c_[6 * np.cos(0.2 * t), 6 * np.sin(0.2 * t), np.full(len(t), 1.6)]  # noqa: E731
    drift = lambda t: np.c_[0.25 * np.sin(0.5 * t) * (t > 20), np.zeros((len(t), 2))]  # noqa: E731
    rng = np.random.default_rng(3)

    def feed(t0: float, t1: float) -> list[FrameTransform]:
        out: list[FrameTransform] = []
        for t in np.arange(t0, t1, 0.05):
            ts = np.array([t])
            headset = (circle(ts) + drift(ts))[0]
            out += core.on_pose(_pose("hs", float(t), headset, 0.0))
            if round(t * 20) % 2 == 0:
                wearer = circle(ts)[0] + rng.normal(0, 0.03, 3)
                tracks = [_track(4, wearer)]
                if t > 20:  # from here on the stranger walks the drifted path
                    tracks.append(_track(9, headset + np.array([-8.0, 0.0, 0.0])))
                out += core.on_tracks(
                    TrackList.model_construct(stamp_s=float(t), frame_id="site", tracks=tracks, sensors=[])
                )
        return out

    assert last_calibrated(feed(0.0, 34.0)).quality.ego_track_id == 4  # type: ignore[union-attr]
    st = core.headsets["hs"]  # the drift flagged now, with a whole solve window of the stranger behind
    st.status, st.collect_start_s, st.last_attempt_s = "drifting", 34.0 - core.config.solve_window_s, -np.inf
    out = feed(34.0, 50.0)
    assert not any("ambiguous_ego" in (m.failure_reason or "") for m in out)
    again = last_calibrated(out)
    assert again.quality is not None and again.quality.ego_track_id == 4


def test_the_uncertainty_limit_is_a_setting_of_the_service() -> None:
    from services.calibration.service import core_from
    from services.calibration.settings import CalibrationSettings

    assert CalibrationSettings().max_uncertainty_m == CalibrationConfig().max_uncertainty_m
    assert core_from(CalibrationSettings(max_uncertainty_m=2.5)).config.max_uncertainty_m == 2.5


def test_a_slam_scale_failure_is_flagged_within_10_s_and_not_trusted_after() -> None:
    """ARKit's scale failure (ADVIO 20-21, held out: a quarter off): from t0 the headset's walk shrinks to
    3/4 about where it was. No rigid transform fits that for long: drift is flagged within 10 s, and no
    transform is trusted for the rest of the walk once the window is mostly scaled."""
    from evaluation.advio import _track

    core = CalibrationCore()
    site_from_slam = RigidTransform.from_yaw(0.8, [3.0, -2.0, 0.0])
    walk = lambda t: np.c_[6 * np.cos(0.2 * t) + 0.05 * t, 6 * np.sin(0.2 * t), np.full(len(t), 1.6)]  # noqa: E731
    t0, p0 = 25.0, walk(np.array([25.0]))[0]
    rng = np.random.default_rng(1)
    out: list[tuple[float, FrameTransform]] = []
    for t in np.arange(0.0, 90.0, 0.05):
        t = float(t)
        true = walk(np.array([t]))[0]
        seen = p0 + 0.75 * (true - p0) if t > t0 else true
        out += [
            (t, m) for m in core.on_pose(_pose("hs", t, site_from_slam.inverse().apply(seen[None])[0], 0.0))
        ]
        if round(t * 20) % 2 == 0:
            tracks = [_track(4, true + rng.normal(0, 0.03, 3))]
            listed = TrackList.model_construct(stamp_s=t, frame_id="site", tracks=tracks, sensors=[])
            out += [(t, m) for m in core.on_tracks(listed)]
    assert any(m.status == "calibrated" for t, m in out if t < t0)
    flagged = min(t for t, m in out if t > t0 and m.status == "drifting")
    assert flagged - t0 <= 10.0
    assert not any(m.status == "calibrated" for t, m in out if t > t0 + 15.0)
