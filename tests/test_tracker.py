"""The tracker: the paper's filter against closed forms, association, lifecycle, fusion of two sensors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.tracker import kalman
from services.tracker.core import Tracker
from shared.schemas import Box, Detection, DetectionList


def dets(
    t: float, points: list[tuple[float, float]], sensor: str = "s", kind: str = "pedestrian"
) -> DetectionList:
    return DetectionList(
        stamp_s=t,
        frame_id="site",
        sensor_id=sensor,
        scan_index=0,
        detections=[
            Detection(
                box=Box(center_m=(x, y, 0.9), size_m=(0.5, 0.5, 1.75), yaw_rad=0.0),
                num_points=50,
                object_class=kind,
                class_confidence=0.9,
                sensor_id=sensor,
            )
            for x, y in points
        ],
    )


def one_box(
    t: float,
    k: int,
    centre: tuple[float, float, float],
    size=(4.5, 1.8, 1.5),
    yaw: float = 0.0,
    kind: str = "car",
    yaw_availability: str = "sign_unknown",
) -> DetectionList:
    """Revolution ``k`` at ``t`` with one detection (a car unless told)."""
    detection = Detection(
        box=Box(center_m=centre, size_m=size, yaw_rad=yaw),
        num_points=300,
        object_class=kind,
        class_confidence=0.9,
        sensor_id="s",
        yaw_availability=yaw_availability,  # type: ignore[arg-type]
    )
    return DetectionList(stamp_s=t, frame_id="site", sensor_id="s", scan_index=k, detections=[detection])


def test_a_constant_velocity_target_converges() -> None:
    rng = np.random.default_rng(1)
    x, p = np.zeros((1, 6)), np.diag([1.0] * 3 + [9.0] * 3)[None]
    # the model is exact (no process noise): the estimate must converge on the true velocity
    lam, mu, sigma = np.array([1e-4]), np.array([1e-4]), np.array([0.1])
    truth_v = np.array([1.2, -0.4, 0.0])
    for k in range(1, 200):
        x, p = kalman.predict(x, p, np.array([0.1]), lam, mu)
        z = (truth_v * 0.1 * k + rng.normal(0, 0.1, 3))[None]
        x, p = kalman.update(x, p, z, sigma)
    np.testing.assert_allclose(x[0, 3:], truth_v, atol=0.03)
    np.testing.assert_allclose(x[0, :3], truth_v * 19.9, atol=0.05)


def test_with_r_near_zero_the_filter_follows_the_measurement() -> None:
    x, p = np.zeros((1, 6)), np.eye(6)[None]
    x, p = kalman.predict(x, p, np.array([0.1]), np.array([0.05]), np.array([0.3]))
    z = np.array([[3.0, -2.0, 1.0]])
    x, _ = kalman.update(x, p, z, np.array([1e-6]))
    np.testing.assert_allclose(x[0, :3], z[0], atol=1e-6)


def test_prediction_is_the_constant_velocity_closed_form() -> None:
    x = np.array([[1.0, 2.0, 0.0, 0.5, -1.0, 0.0]])
    p = np.eye(6)[None]
    xp, pp = kalman.predict(x, p, np.array([0.4]), np.array([0.0]), np.array([0.0]))
    np.testing.assert_allclose(xp[0], [1.2, 1.6, 0.0, 0.5, -1.0, 0.0])
    a = kalman.transition(np.array([0.4]))[0]
    np.testing.assert_allclose(pp[0], a @ a.T)


def test_covariance_stays_symmetric_positive_definite_over_10k_steps() -> None:
    rng = np.random.default_rng(2)
    x, p = np.zeros((3, 6)), np.stack([np.eye(6)] * 3)
    lam, mu, sigma = np.full(3, 0.05), np.full(3, 0.3), np.full(3, 0.1)
    for _ in range(10_000):
        x, p = kalman.predict(x, p, rng.uniform(0.05, 0.15, 3), lam, mu)
        x, p = kalman.update(x, p, x[:, :3] + rng.normal(0, 0.1, (3, 3)), sigma)
    np.testing.assert_allclose(p, p.transpose(0, 2, 1), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(p) > 0)


def test_crossing_pedestrians_keep_their_ids() -> None:
    tracker = Tracker()
    ids_by_side = None
    for k in range(60):  # two walkers cross at x = 0 at t = 3 s, 0.6 m apart in y
        t = k * 0.1
        a, b = (-3.6 + 1.2 * t, 0.3), (3.6 - 1.2 * t, -0.3)
        tracks = tracker.update(dets(t, [a, b])).tracks
        confirmed = {tr.track_id: tr for tr in tracks if tr.state == "confirmed"}
        if k == 10:
            ids_by_side = {tid: np.sign(tr.velocity_mps[0]) for tid, tr in confirmed.items()}
            assert len(ids_by_side) == 2
    assert ids_by_side is not None
    final = {tr.track_id: np.sign(tr.velocity_mps[0]) for tr in tracks if tr.state == "confirmed"}
    assert final == ids_by_side


def test_the_unvalidated_track_list_is_a_valid_message_and_survives_the_wire() -> None:
    from shared.schemas import TrackList, decode, encode

    tracker = Tracker()
    for k in range(12):  # confirmed, tentative (a newcomer) and coasting (one not seen since k = 8)
        t = k * 0.1
        points = (
            [(1.2 * t, 0.0)] + ([(5.0, 5.0 + 0.1 * k)] if k < 8 else []) + ([(-4.0, 2.0)] if k == 11 else [])
        )
        built = tracker.update(dets(t, points, kind="cyclist"))
    assert {tr.state for tr in built.tracks} == {"confirmed", "tentative", "coasting"}
    validated = TrackList.model_validate(built.model_dump())
    assert validated.model_dump() == built.model_dump()
    again = decode(encode(built), TrackList)
    for a, b in zip(again.tracks, built.tracks, strict=True):
        assert a.track_id == b.track_id and a.state == b.state and a.object_class == b.object_class
        assert a.position_m == b.position_m and a.box == b.box
        assert np.array_equal(a.covariance, b.covariance)
    # filled directly, each object is what model_construct makes of the same fields
    from shared.schemas import Box, Track

    for track in built.tracks:
        fields = {name: getattr(track, name) for name in Track.model_fields}
        slow = Track.model_construct(**fields)
        assert (
            slow.model_fields_set == track.model_fields_set and slow.__dict__.keys() == track.__dict__.keys()
        )
        assert slow.model_dump_json() == track.model_dump_json()
        box = Box.model_construct(**track.box.model_dump())
        assert box == track.box and box.model_fields_set == track.box.model_fields_set
    # what the service publishes, built from the arrays without the objects, is the same payload
    from shared.schemas import encode_fields

    stamp = tracker.now_s
    assert encode_fields(TrackList, tracker.track_list_fields(stamp, ["s"])) == encode(
        tracker.track_list(stamp, ["s"])
    )
    empty = Tracker()
    assert encode_fields(TrackList, empty.track_list_fields(1.0, ["s"])) == encode(
        empty.track_list(1.0, ["s"])
    )


def test_a_target_occluded_for_1_s_keeps_its_id() -> None:
    tracker = Tracker()
    first_id = None
    for k in range(50):
        t = k * 0.1
        hidden = 15 <= k < 25
        tracks = tracker.update(dets(t, [] if hidden else [(1.3 * t, 5.0)])).tracks
        if k == 10:
            first_id = tracks[0].track_id
        if hidden and k > 17:
            assert tracks[0].state == "coasting"
    assert [tr.track_id for tr in tracks] == [first_id] and tracks[0].state == "confirmed"


def test_two_unsynchronised_sensors_seeing_one_object_give_one_track() -> None:
    tracker = Tracker()
    for k in range(40):
        t = k * 0.1
        position = (1.0 * t, 2.0)
        tracker.update(dets(t, [position], sensor="north"))
        tracker.update(dets(t + 0.037, [(position[0] + 0.037 + 0.05, position[1] - 0.05)], sensor="south"))
    tracks = tracker.track_list(4.0, ["north", "south"]).tracks
    assert len(tracks) == 1 and tracks[0].state == "confirmed"
    assert tracks[0].velocity_mps[0] == pytest.approx(1.0, abs=0.1)


def test_predict_for_latency_compensation() -> None:
    tracker = Tracker()
    for k in range(30):
        tracker.update(dets(k * 0.1, [(2.0 * k * 0.1, 0.0)], kind="car"))
    track = tracker.tracks[0]
    ahead = tracker.predict(track.track_id, track.t + 0.5)
    assert ahead[0] == pytest.approx(track.x[0] + 2.0 * 0.5, abs=0.1)


def test_tracker_service_publishes_tracks(processes, router_endpoint: str) -> None:
    import signal
    import time

    from shared.bus import BusSettings, Inbox, open_bus
    from shared.schemas import TrackList, decode
    from shared.topics import Topics
    from tests.conftest import wait_until

    settings = BusSettings(site="trk", connect=[router_endpoint])
    topics = Topics("trk")
    proc = processes.python(
        "-m", "services.tracker", "--bus.site", "trk", "--bus.connect", router_endpoint, "--instance", "t1"
    )
    inbox = Inbox()
    with open_bus(settings) as bus:
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("tracker", "t1"), 1.0)), 20.0)
        bus.subscribe(topics.tracks(), inbox, depth=100)
        publisher = bus.publisher(topics.detections("front"), DetectionList, congestion="block")
        time.sleep(0.3)
        now = time.time()
        for k in range(15):
            publisher.put(dets(now + k * 0.1, [(1.0 * k * 0.1, 3.0)], sensor="front"))
            time.sleep(0.02)
        lists = []
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(lists) < 15:
            sample = inbox.get(0.3)
            if sample is not None:
                lists.append(decode(sample.payload, TrackList))
    assert len(lists) == 15
    last = lists[-1].tracks
    assert (
        len(last) == 1
        and last[0].state == "confirmed"
        and last[0].velocity_mps[0] == pytest.approx(1.0, abs=0.3)
    )
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) == 0


def test_eval_tracking_prints_the_mot_metrics(processes) -> None:
    import json

    proc = processes.python(
        "-m", "arcas", "eval-tracking", "--scene", "ped_scooter", "--seeds", "1", "--duration", "8", "--json"
    )
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    result = json.loads(out.strip().splitlines()[-1])
    assert {
        "mota",
        "motp",
        "id_switches",
        "gt_tracks",
        "pos_rmse_m",
        "vel_rmse_mps",
        "confirm_delay_revs_p90",
    } <= set(result)


def test_bench_tracker_times_the_update_and_its_track_list() -> None:
    from arcas.bench.tracker import run

    result = run(targets=10, updates=20)
    assert result["tracks"] == 10 and result["updates"] == 20
    assert result["p50_ms"] > 0 and result["track_list_p50_ms"] > 0 and result["apply_p50_ms"] > 0
    assert result["published_p50_ms"] > 0 and result["update_and_encode_p50_ms"] > 0
    assert (
        result["filter_p50_ms"] > 0 and result["filter_numpy_p50_ms"] > 0 and result["cold_caches_p50_ms"] > 0
    )


def test_each_detection_is_applied_at_its_own_firing_time() -> None:
    """Two cars at 10 m/s, one seen early in each revolution and one late (0.08 s apart): taken at the
    list's mean time each would sit 0.4 m off; taken at its own time each track is where its car is."""
    tracker = Tracker()
    v, offsets = 10.0, (0.01, 0.09)
    for k in range(20):
        stamp = 0.1 * k
        tracker.update(
            DetectionList(
                stamp_s=stamp,
                frame_id="site",
                sensor_id="s",
                scan_index=k,
                detections=[
                    Detection(
                        box=Box(
                            center_m=(v * (stamp + off), lane, 0.75), size_m=(4.5, 1.8, 1.5), yaw_rad=0.0
                        ),
                        num_points=200,
                        object_class="car",
                        class_confidence=0.9,
                        sensor_id="s",
                        time_offset_s=off,
                    )
                    for off, lane in zip(offsets, (0.0, 10.0), strict=True)
                ],
            )
        )
    t = tracker.now_s
    assert len(tracker.tracks) == 2
    for track in tracker.tracks:
        lane = round(track.x[1] / 10.0) * 10.0
        np.testing.assert_allclose(tracker.predict(track.track_id, t)[:2], (v * t, lane), atol=0.02)
        assert track.x[3] == pytest.approx(v, abs=0.05)
    listed = tracker.track_list(t, ["s"])  # the published states are all moved on to the list's stamp
    for track in listed.tracks:
        assert track.position_m[0] == pytest.approx(v * t, abs=0.02)


def test_a_track_seen_three_times_does_not_coast_as_long_as_an_established_one() -> None:
    tracker = Tracker()
    for k in range(30):  # a blip seen three times (just confirmed), and a walker seen 2 s: both then gone
        blip = [(0.0, 0.0)] if k in (18, 19, 20) else []
        walker = [(20.0 + 0.13 * k, 0.0)] if k < 20 else []
        tracker.update(dets(0.1 * k, blip + walker))
        if k == 20:
            assert sorted(t.hits for t in tracker.tracks if tracker.state_of(t) != "tentative") == [3, 20]
    # 1 s after its last hit the walker still coasts; the blip, seen three times, went within 0.45 s
    assert [t.hits for t in tracker.tracks] == [20]


def test_a_confirmed_track_reacquires_its_object_outside_the_gate() -> None:
    """A walker seen again after a short occlusion 0.75 m to the side of where its track coasted (its
    partly seen centre had pulled the velocity aside): outside the 99 % gate, still the same walker."""
    from services.tracker.core import TrackerSettingsCore

    def walk(settings: TrackerSettingsCore | None) -> set[int]:
        tracker = Tracker(settings)
        ids = set()
        for k in range(30):
            hidden = 15 <= k < 18
            side = 0.75 if k >= 18 else 0.0
            listed = tracker.update(dets(0.1 * k, [] if hidden else [(1.3 * 0.1 * k, 5.0 + side)]))
            if k >= 18:
                ids |= {t.track_id for t in listed.tracks if t.state != "tentative"}
        return ids

    neither = TrackerSettingsCore(reacquire_m=0.0, stitch_m=0.0)
    assert walk(neither) != {1}  # a new id
    assert walk(None) == {1}
    # without the second chance, the new track is stitched onto the old one once it is confirmed
    assert walk(TrackerSettingsCore(reacquire_m=0.0)) == {1}


def test_a_tentative_track_takes_detections_of_its_own_class_only() -> None:
    """A car's first sighting and, next turn, a cyclist half a metre on: a wide young gate must not make
    them one track (it made a 'car' moving at 18 m/s out of a cyclist beside a car)."""
    tracker = Tracker()
    tracker.update(dets(0.0, [(10.0, 0.0)], kind="car"))
    listed = tracker.update(dets(0.1, [(10.5, 0.0)], kind="cyclist"))
    assert sorted(t.object_class for t in listed.tracks) == ["car", "cyclist"]
    confirmed = Tracker()  # once confirmed, a track takes what its gate holds (classes flicker)
    for k in range(3):
        confirmed.update(dets(0.1 * k, [(10.0 + 0.5 * k, 0.0)], kind="car"))
    listed = confirmed.update(dets(0.3, [(11.5, 0.0)], kind="cyclist"))
    assert len(listed.tracks) == 1 and listed.tracks[0].hits == 4


def test_the_heading_constraint_removes_the_velocity_across_the_heading() -> None:
    """n · v = 0 with a tiny sd: the velocity across the heading goes, the one along it stays (P
    isotropic), and P stays symmetric positive definite; outside the gate nothing changes."""
    x = np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 0.0]])
    p = np.eye(6)[None]
    heading = np.array([0.0])
    xc, pc = kalman.constrain_heading(x, p, heading, np.array([1e-4]))
    np.testing.assert_allclose(xc[0, 3:], (1.0, 0.0, 0.0), atol=1e-6)
    assert pc[0, 4, 4] < 1e-6 and pc[0, 3, 3] == pytest.approx(1.0)
    np.testing.assert_allclose(pc, pc.transpose(0, 2, 1))
    assert np.all(np.linalg.eigvalsh(pc[0]) > 0)
    xg, pg = kalman.constrain_heading(x, p, heading, np.array([0.1]), gate=0.5)  # ν²/s = 1/1.01
    np.testing.assert_array_equal(xg, x)
    np.testing.assert_array_equal(pg, p)


def _car_on_a_curve(settings, stale_yaw: str | None = None) -> float:
    """Velocity RMSE of a car through a 90° curve of radius 10 m at 7 m/s (4.9 m/s² sideways), its boxes
    0.05 m off and their yaw the car's heading; ``stale_yaw``: their yaw stays the one before the curve
    (what a box takes from its track when its points show no face), with this ``yaw_availability``."""
    rng = np.random.default_rng(11)
    tracker = Tracker(settings)
    v, r, errors = 7.0, 10.0, []
    turn_s = np.pi / 2 * r / v
    for k in range(70):
        t = 0.1 * k
        th = np.clip((t - 2.0) * v / r, 0.0, np.pi / 2)
        if t < 2.0:
            pos, heading = (v * t, 0.0), 0.0
        elif t < 2.0 + turn_s:
            pos, heading = (2.0 * v + r * np.sin(th), r - r * np.cos(th)), th
        else:
            pos, heading = (2.0 * v + r, r + v * (t - 2.0 - turn_s)), np.pi / 2
        centre = (pos[0] + rng.normal(0, 0.05), pos[1] + rng.normal(0, 0.05), 0.75)
        if stale_yaw is None:
            box = one_box(t, k, centre, yaw=(heading + np.pi / 2) % np.pi - np.pi / 2)
        else:
            box = one_box(t, k, centre, yaw=0.0, yaw_availability=stale_yaw)
        listed = tracker.update(box)
        if 2.0 <= t <= 3.0 + turn_s:
            # the car's first track: one that lost the car coasts on beside a new one
            track = min(listed.tracks, key=lambda tr: tr.track_id)
            truth = v * np.array([np.cos(heading), np.sin(heading)])
            errors.append(np.linalg.norm(np.array(track.velocity_mps[:2]) - truth))
    return float(np.sqrt(np.mean(np.square(errors))))


def test_a_turning_car_keeps_its_velocity_along_its_heading() -> None:
    """The paper's constant-velocity filter lags a turn; the car's box says where it is heading."""
    from services.tracker.core import TrackerSettingsCore

    paper_only = _car_on_a_curve(TrackerSettingsCore(heading_sd_rad={}))
    constrained = _car_on_a_curve(None)
    assert constrained < 0.5 * paper_only


def test_a_yaw_not_measured_holds_a_course_only_while_the_track_is_not_turning() -> None:
    """A box whose yaw came from its own track says nothing new of the heading. Taken as a measurement
    in a curve, the track holds its course (its velocity across the old heading measured as zero again
    and again) and loses the car; marked ``unavailable`` it keeps a straight track straight (sideways
    box noise stays out of the velocity) and lets go once the innovations show a turn."""
    from services.tracker.core import TrackerSettingsCore

    paper_only = _car_on_a_curve(TrackerSettingsCore(heading_sd_rad={}), stale_yaw="unavailable")
    unavailable = _car_on_a_curve(None, stale_yaw="unavailable")
    believed = _car_on_a_curve(None, stale_yaw="sign_unknown")
    assert unavailable < 1.5 * paper_only
    assert believed > 3 * unavailable
    assert _sideways_on_a_straight(None) < 0.25 * _sideways_on_a_straight(
        TrackerSettingsCore(heading_sd_rad={})
    )


def _sideways_on_a_straight(settings) -> float:
    """RMS velocity across the road of a car at 8 m/s along x whose boxes are 0.1 m off sideways and
    carry its track's yaw (``unavailable``)."""
    rng, tracker, errors = np.random.default_rng(4), Tracker(settings), []
    for k in range(60):
        t = 0.1 * k
        box = one_box(t, k, (8.0 * t, rng.normal(0, 0.1), 0.75), yaw_availability="unavailable")
        track = min(tracker.update(box).tracks, key=lambda tr: tr.track_id)
        if k >= 20:
            errors.append(track.velocity_mps[1])
    return float(np.sqrt(np.mean(np.square(errors))))


def _emerging_car(settings) -> list[float]:
    """A car at 8 m/s coming out from behind something: four revolutions of its front (a 1.6 m
    'cyclist' whose centre creeps at 2 m/s as more of it shows), then the whole car. The track's speed
    error over the first six revolutions of the whole car."""
    tracker, v, errors = Tracker(settings), 8.0, []
    for k in range(10):
        t = 0.1 * k
        if k < 4:
            x, size, kind = -20.0 + v * 0.4 - 0.4 + 0.2 * (k - 4), (1.6, 0.5, 1.4), "cyclist"
        else:
            x, size, kind = -20.0 + v * t, (4.5, 1.8, 1.5), "car"
        listed = tracker.update(one_box(t, k, (x, 0.0, 0.75), size, kind=kind))
        if k >= 5:
            (track,) = listed.tracks
            errors.append(abs(track.velocity_mps[0] - v))
    return errors


def test_a_rider_classed_pedestrian_and_cyclist_in_turn_is_one_track_confirmed_on_its_third_sighting() -> (
    None
):
    tracker = Tracker()
    for k in range(3):
        kind = ("pedestrian", "cyclist")[k % 2]
        listed = tracker.update(one_box(0.1 * k, k, (0.0, 20.0 - 0.38 * k, 0.8), (1.0, 0.5, 1.6), kind=kind))
    assert [track.state for track in listed.tracks] == ["confirmed"]
    # a car is still not taken by a young pedestrian track beside it
    tracker = Tracker()
    tracker.update(one_box(0.0, 0, (0.0, 5.0, 0.8), (0.5, 0.5, 1.7), kind="pedestrian"))
    listed = tracker.update(one_box(0.1, 1, (0.2, 5.0, 0.75), kind="car"))
    assert sorted(track.object_class for track in listed.tracks) == ["car", "pedestrian"]


def test_a_young_track_fed_pieces_takes_its_velocity_afresh_when_the_whole_object_shows() -> None:
    from services.tracker.core import TrackerSettingsCore

    kept = _emerging_car(TrackerSettingsCore(regrow_m=np.inf))
    afresh = _emerging_car(None)
    assert max(afresh) < 1.0 < 2.0 < max(kept)


def test_the_cofactor_inverse_is_numpys_inverse_and_determinant() -> None:
    rng = np.random.default_rng(12)
    m = rng.normal(size=(20, 3, 3))
    s = m @ m.transpose(0, 2, 1) + 0.1 * np.eye(3)
    for one in s:
        inverse = np.empty((3, 3))
        det = kalman.symmetric_inverse_3x3(one, inverse)
        np.testing.assert_allclose(inverse, np.linalg.inv(one), rtol=1e-9, atol=1e-12)
        assert det == pytest.approx(np.linalg.det(one), rel=1e-9)


def _random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    m = rng.normal(size=(n, 6, 6))
    return rng.normal(size=(n, 6)), m @ m.transpose(0, 2, 1) + 0.1 * np.eye(6)


def test_the_compiled_filter_is_the_textbook_matrix_equations() -> None:
    """predict, update and the heading constraint, track by track, against the paper's equations as
    matrices (A P Aᵀ + Q, K = P Hᵀ (H P Hᵀ + R)⁻¹, Joseph form) with numpy's inverse."""
    rng = np.random.default_rng(16)
    x, p = _random_states(rng, 12)
    dt, lam, mu, sigma = (
        rng.uniform(-0.05, 0.3, 12),
        rng.uniform(0, 0.1, 12),
        rng.uniform(0, 1, 12),
        rng.uniform(0.05, 0.3, 12),
    )
    z = x[:, :3] + rng.normal(size=(12, 3))
    xp, pp = kalman.predict(x, p, dt, lam, mu)
    xu, pu = kalman.update(xp, pp, z, sigma)
    heading, sd = rng.uniform(-np.pi, np.pi, 12), rng.uniform(0.05, 0.5, 12)
    xc, pc = kalman.constrain_heading(xu, pu, heading, sd)
    h = kalman.H
    for n in range(12):
        a = kalman.transition(dt[n : n + 1])[0]
        q = np.diag([lam[n] ** 2] * 3 + [mu[n] ** 2] * 3) * max(dt[n], 0.0) / kalman.NOMINAL_STEP_S
        np.testing.assert_allclose(xp[n], a @ x[n], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(pp[n], a @ p[n] @ a.T + q, rtol=1e-12, atol=1e-12)
        r = sigma[n] ** 2 * np.eye(3)
        k = pp[n] @ h.T @ np.linalg.inv(h @ pp[n] @ h.T + r)
        np.testing.assert_allclose(xu[n], xp[n] + k @ (z[n] - h @ xp[n]), rtol=1e-9, atol=1e-9)
        i_kh = np.eye(6) - k @ h
        np.testing.assert_allclose(pu[n], i_kh @ pp[n] @ i_kh.T + k @ r @ k.T, rtol=1e-9, atol=1e-9)
        hh = np.array([0, 0, 0, -np.sin(heading[n]), np.cos(heading[n]), 0])
        kh = pu[n] @ hh / (hh @ pu[n] @ hh + sd[n] ** 2)
        np.testing.assert_allclose(xc[n], xu[n] + kh * (0.0 - hh @ xu[n]), rtol=1e-9, atol=1e-9)
        i_kh = np.eye(6) - np.outer(kh, hh)
        expected = i_kh @ pu[n] @ i_kh.T + sd[n] ** 2 * np.outer(kh, kh)
        np.testing.assert_allclose(pc[n], expected, rtol=1e-9, atol=1e-9)


def test_the_mahalanobis_distances_are_the_quadratic_forms_with_the_inverse() -> None:
    from services.tracker.association import mahalanobis

    rng = np.random.default_rng(17)
    m = rng.normal(size=(7, 3, 3))
    s = m @ m.transpose(0, 2, 1) + 0.1 * np.eye(3)
    predicted, velocity, z, dt = (
        rng.normal(size=(7, 3)),
        rng.normal(size=(7, 3)),
        rng.normal(size=(5, 3)),
        rng.uniform(-0.05, 0.05, 5),
    )
    d2, det = mahalanobis(predicted, s, z, velocity, dt)
    for t in range(7):
        for d in range(5):
            e = z[d] - predicted[t] - velocity[t] * dt[d]
            assert d2[t, d] == pytest.approx(e @ np.linalg.inv(s[t]) @ e, rel=1e-9)
    np.testing.assert_allclose(det, np.linalg.det(s), rtol=1e-9)
    np.testing.assert_allclose(
        mahalanobis(predicted, s, z)[0], mahalanobis(predicted, s, z, velocity, 0 * dt)[0]
    )


def test_the_services_settings_default_to_the_cores() -> None:
    from services.tracker.core import TrackerSettingsCore
    from services.tracker.settings import TrackerSettings

    assert TrackerSettings().core() == TrackerSettingsCore()


def test_the_papers_noise_and_the_lifecycle_are_service_settings(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from services.tracker.core import DEFAULT_NOISE, TrackerSettingsCore
    from services.tracker.settings import TrackerSettings
    from shared.errors import ConfigError
    from shared.service.settings import load_settings

    monkeypatch.setenv("ARCAS_TRACKER__NOISE__PEDESTRIAN__MU_MPS", "0.3")
    argv = ["--noise.car.sigma-m", "0.25", "--confirm-hits", "4", "--paper-filter"]
    core = load_settings(TrackerSettings, argv, "tracker").core()
    assert core.noise["car"].sigma_m == 0.25 and core.noise["car"].mu_mps == DEFAULT_NOISE["car"].mu_mps
    assert core.noise["pedestrian"].mu_mps == 0.3 and core.noise["cyclist"] == DEFAULT_NOISE["cyclist"]
    assert core.confirm_hits == 4 and core.max_coast_s == TrackerSettingsCore().max_coast_s
    assert core.heading_sd_rad == {} and core.manoeuvre_gain == 1.0  # the paper's filter alone
    assert Tracker(core).settings.noise["car"].sigma_m == 0.25
    with pytest.raises(ConfigError, match=r"noise\.car\.sigma_m"):
        load_settings(TrackerSettings, ["--noise.car.sigma-m", "-0.1"], "tracker")
    (tmp_path / "bus.yaml").write_text("noise:\n  bus:\n    sigma_m: 0.1\n")  # no such class
    with pytest.raises(ConfigError, match=r"noise\.bus"):
        load_settings(TrackerSettings, ["--config", str(tmp_path / "bus.yaml")], "tracker")


def _braking(settings, brake_mps2: float, v0: float = 8.0) -> float:
    """Velocity RMSE of a car at 8 m/s that brakes at ``brake_mps2`` from t = 2 s until it stops (0: it
    does not brake; the 4 s from t = 2 s), its boxes 0.05 m off."""
    rng = np.random.default_rng(14)
    tracker, errors = Tracker(settings), []
    for k in range(60):
        t = 0.1 * k
        braking = min(max(0.0, t - 2.0), v0 / brake_mps2) if brake_mps2 else 0.0
        x = (
            v0 * min(t, 2.0)
            + v0 * braking
            - 0.5 * brake_mps2 * braking**2
            + (0.0 if brake_mps2 else v0 * max(0.0, t - 2.0))
        )
        v = v0 - brake_mps2 * braking
        listed = tracker.update(one_box(t, k, (x + rng.normal(0, 0.05), rng.normal(0, 0.05), 0.75)))
        if 2.0 <= t <= 2.0 + (v0 / brake_mps2 if brake_mps2 else 4.0):
            (track,) = listed.tracks
            errors.append(np.hypot(track.velocity_mps[0] - v, track.velocity_mps[1]))
    return float(np.sqrt(np.mean(np.square(errors))))


def test_a_braking_car_is_followed_closer_once_its_innovations_keep_one_sign() -> None:
    from services.tracker.core import TrackerSettingsCore

    paper = TrackerSettingsCore(manoeuvre_gain=1.0)
    assert _braking(None, 6.0) < 0.95 * _braking(paper, 6.0)  # braking hard
    # a car going steadily is not taken for one manoeuvring
    assert _braking(None, 0.0) == _braking(paper, 0.0)


def test_the_normalised_square_is_the_quadratic_form_with_the_inverse() -> None:
    rng = np.random.default_rng(15)
    m = rng.normal(size=(20, 3, 3))
    s = m @ m.transpose(0, 2, 1) + 0.1 * np.eye(3)
    v = rng.normal(size=(20, 3))
    expected = np.einsum("ni,nij,nj->n", v, np.linalg.inv(s), v)
    np.testing.assert_allclose(kalman.normalised_square(s, v), expected, rtol=1e-9)


def test_confirmation_hits_per_class() -> None:
    """``confirm_hits_by_class``: cars confirmed on their second hit, pedestrians still on their third."""
    from services.tracker.core import TrackerSettingsCore

    tracker = Tracker(TrackerSettingsCore(confirm_hits_by_class={"car": 2}))
    states: dict[str, list[str]] = {"car": [], "pedestrian": []}
    for k in range(3):
        t = 0.1 * k
        lists = [one_box(t, k, (10.0 + k, 0.0, 0.8)), dets(t, [(-10.0, 0.3 * k)])]
        for detection_list in lists:
            for track in tracker.update(detection_list).tracks:
                if track.misses == 0:
                    states[track.object_class].append(track.state)
    assert states == {
        "car": ["tentative", "confirmed", "confirmed"],
        "pedestrian": ["tentative"] * 2 + ["confirmed"],
    }


def test_a_tracks_score_is_the_mean_of_its_detections() -> None:
    tracker = Tracker()
    for k, score in enumerate([0.2, 0.6, 1.0]):
        detection_list = one_box(0.1 * k, k, (10.0 + k, 0.0, 0.8))
        detection_list.detections[0].score = score
        tracks = tracker.update(detection_list).tracks
    assert [tr.score for tr in tracks] == [pytest.approx(0.6)]


def _hidden_walker(settings=None, kind_after: str = "pedestrian", hidden_s: float = 3.0) -> list[int]:
    """A walker at 1 m/s seen for 2 s, hidden for ``hidden_s`` (longer than a track coasts), then seen
    again 0.3 m from where it was going; the ids of the confirmed tracks on it before and after."""
    tracker, ids = Tracker(settings), []
    for k in range(round((4.0 + hidden_s) / 0.1)):
        t = 0.1 * k
        if 2.0 <= t < 2.0 + hidden_s:
            listed = tracker.update(dets(t, []))
            continue
        listed = tracker.update(
            dets(
                t,
                [(t * 1.0 + (0.3 if t >= 2.0 else 0.0), 0.0)],
                kind=kind_after if t >= 2.0 else "pedestrian",
            )
        )
        ids += [tr.track_id for tr in listed.tracks if tr.state == "confirmed"]
    return ids


def test_an_object_hidden_longer_than_a_track_coasts_takes_back_its_id() -> None:
    from services.tracker.core import TrackerSettingsCore

    ids = _hidden_walker()
    assert len(set(ids)) == 1  # one id before and after the gap
    forgetful = _hidden_walker(TrackerSettingsCore(recall_s=0.0))
    assert len(set(forgetful)) == 2  # without recall: a new id after the gap
    assert len(set(_hidden_walker(kind_after="car"))) == 2  # a car there is not the walker
    assert len(set(_hidden_walker(hidden_s=8.0))) == 2  # remembered for recall_s (6 s) only
