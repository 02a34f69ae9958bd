"""The paths learner (services/paths/core.py), the futures along paths (services/hazards/futures.py) and
the hazards stage predicting with them."""

from __future__ import annotations

import dataclasses
import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from services.hazards.core import HazardConfig, HazardStage
from services.hazards.futures import PathIndex, combined_risk
from services.hazards.risk import ARC_TIMES_S
from services.paths.core import (
    PathLearner,
    Trace,
    load_site_lanes,
    load_traces,
    resample,
    save_traces,
)
from shared.alignment import RigidTransform
from shared.bus import BusSettings, Inbox, open_bus
from shared.errors import ConfigError
from shared.schemas import Box, FrameTransform, PathSet, SitePath, Track, TrackList, TransformQuality, decode
from shared.topics import Topics
from tests.conftest import Processes, service_argv, wait_until

# A T-junction: a road along y = 0 (eastbound), a side road leaving it southwards at x = 0 along
# x = 0, the corner a quarter circle of radius 8 m about (-8, -8).
RADIUS = 8.0
STRAIGHT = np.array([[-50.0, 0.0], [50.0, 0.0]])
_arc = np.radians(np.linspace(90.0, 0.0, 30))
TURN = np.vstack(
    [
        [[-50.0, 0.0]],
        np.column_stack([-8 + RADIUS * np.cos(_arc), -8 + RADIUS * np.sin(_arc)]),
        [[0.0, -50.0]],
    ]
)
WESTBOUND = np.array([[50.0, 3.5], [-50.0, 3.5]])


def trace(line: np.ndarray, rng: np.random.Generator, noise_m: float = 0.15, speed: float = 10.0) -> Trace:
    """A vehicle's trace along ``line``, seen from a random point of its start to a random point of its
    end (a sensor confirms and loses tracks at different places), with position noise."""
    points = resample(line, 0.5)
    first = int(rng.integers(0, 20))
    last = len(points) - int(rng.integers(0, 20))
    points = points[first:last] + rng.normal(0.0, noise_m, (last - first, 2))
    return Trace("vehicle", points, np.full(len(points), speed) + rng.normal(0, 0.3, len(points)))


def distance_to(line: np.ndarray, points: np.ndarray) -> np.ndarray:
    dist, _ = cKDTree(resample(line, 0.05)).query(points)
    return np.asarray(dist)


def learned(traces: list[Trace]) -> list[SitePath]:
    learner = PathLearner()
    for tr in traces:
        learner.add(tr)
    return learner.paths().paths


def test_the_paths_of_a_t_junction_are_recovered_from_noisy_partial_tracks() -> None:
    rng = np.random.default_rng(1)
    traces = [trace(STRAIGHT, rng) for _ in range(20)] + [trace(TURN, rng) for _ in range(12)]
    traces += [trace(WESTBOUND, rng) for _ in range(10)]
    rng.shuffle(traces)  # type: ignore[arg-type]
    paths = learned(traces)
    assert len(paths) == 3
    for truth, tracks in ((STRAIGHT, 20), (TURN, 12), (WESTBOUND, 10)):
        # the path whose centre-line lies along this one, the whole way
        fits = [p for p in paths if np.quantile(distance_to(truth, p.centre_m), 0.95) < 0.3]
        assert len(fits) == 1, [p.centre_m[[0, -1]] for p in paths]
        path = fits[0]
        assert path.tracks.max() == tracks
        assert np.median(path.speed_mps) == pytest.approx(10.0, abs=0.5)
        assert (path.width_m >= 0.5).all() and (path.width_m < 1.0).all()
    # travelled the way its tracks went: the westbound path starts in the east
    west = next(p for p in paths if abs(p.centre_m[:, 1].mean() - 3.5) < 0.5)
    assert west.centre_m[0, 0] > west.centre_m[-1, 0]


def test_a_rare_branch_is_still_a_path_and_its_share_is_its_tracks() -> None:
    rng = np.random.default_rng(2)
    paths = learned([trace(STRAIGHT, rng) for _ in range(40)] + [trace(TURN, rng) for _ in range(3)])
    assert len(paths) == 2
    turn = next(p for p in paths if p.centre_m[:, 1].min() < -20)
    assert turn.tracks.max() == 3 and np.quantile(distance_to(TURN, turn.centre_m), 0.95) < 0.4
    # where both go, the straight one carries the others
    index = PathIndex(PathSet(stamp_s=0.0, frame_id="site", paths=paths))
    futures = index.futures(["car"], np.array([[-30.0, 0.0]]), np.array([[10.0, 0.0]]), ARC_TIMES_S)
    assert len(futures.weight) == 2
    by_path = dict(zip(futures.path_id.tolist(), futures.weight.tolist(), strict=True))
    straight = next(p.path_id for p in paths if p is not turn)
    assert by_path[straight] / by_path[turn.path_id] == pytest.approx(40 / 3, rel=0.25)


def test_a_single_odd_track_is_not_made_a_path() -> None:
    rng = np.random.default_rng(3)
    odd = trace(np.array([[-40.0, -30.0], [30.0, 30.0]]), rng)
    paths = learned([trace(STRAIGHT, rng) for _ in range(30)] + [odd])
    assert len(paths) == 1 and np.quantile(distance_to(STRAIGHT, paths[0].centre_m), 0.95) < 0.3
    # and two are not either: a path takes three
    paths = learned([trace(STRAIGHT, rng) for _ in range(30)] + [odd, trace(odd.points, rng)])
    assert len(paths) == 1


def test_a_track_that_jitters_in_place_or_is_too_short_is_no_trace() -> None:
    learner = PathLearner()
    back_and_forth = np.vstack([resample(STRAIGHT[:, :] * [0.2, 1], 0.5)] * 3)  # 20 m three times over
    learner.add(Trace("vehicle", back_and_forth, np.ones(len(back_and_forth))))
    short = resample(np.array([[0.0, 0.0], [5.0, 0.0]]), 0.5)
    learner.add(Trace("vehicle", short, np.full(len(short), 10.0)))  # 5 m of a vehicle: too little
    assert sum(len(t) for t in learner.traces.values()) == 0


def track(tid: int, p: tuple[float, float], v: tuple[float, float], cls: str = "car", **kw: object) -> Track:
    fields: dict[str, object] = {
        "track_id": tid, "state": "confirmed", "object_class": cls, "class_confidence": 0.9,
        "position_m": (*p, 0.8), "velocity_mps": (*v, 0.0), "covariance": np.eye(6) * 0.01,
        "box": Box(center_m=(*p, 0.8), size_m=(4.5, 1.8, 1.5), yaw_rad=float(np.arctan2(v[1], v[0]))),
        "age_s": 2.0, "hits": 10, "misses": 0,
    }  # fmt: skip
    fields.update(kw)
    return Track(**fields)  # type: ignore[arg-type]


def test_tracks_become_traces_when_they_end_and_only_confirmed_detected_positions_count() -> None:
    learner = PathLearner()
    for k in range(40):  # 40 revolutions of a car at 10 m/s along y = 0
        t = k * 0.1
        tracks = [track(1, (-20.0 + 1.0 * k, 0.0), (10.0, 0.0))]
        tracks.append(track(2, (0.0, 5.0 + k), (0.0, 10.0), state="tentative"))  # never confirmed
        tracks.append(track(3, (-20.0 + 1.0 * k, 10.0), (10.0, 0.0), misses=1))  # coasting: a guess
        learner.on_tracks(TrackList(stamp_s=t, frame_id="site", tracks=tracks))
    assert set(learner.open) == {1}  # the tentative and the coasting ones were never recorded
    learner.on_tracks(TrackList(stamp_s=4.0 + 2.5, frame_id="site", tracks=[]))  # 2.5 s later: it ended
    assert not learner.open and len(learner.traces["vehicle"]) == 1
    points = learner.traces["vehicle"][0].points
    assert points[0] == pytest.approx([-20.0, 0.0]) and points[-1] == pytest.approx([19.0, 0.0])


def test_the_traces_survive_a_restart_and_a_broken_file_is_refused(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    learner = PathLearner()
    for _ in range(5):
        learner.add(trace(STRAIGHT, rng))
    save_traces(learner, tmp_path / "paths.npz")
    again = PathLearner()
    assert load_traces(again, tmp_path / "paths.npz") == 5
    assert again.learned["vehicle"] == 5
    before, after = learner.paths().paths, again.paths().paths
    assert len(before) == len(after) == 1
    np.testing.assert_array_equal(before[0].centre_m, after[0].centre_m)
    (tmp_path / "bad.npz").write_bytes(b"not a numpy file")
    with pytest.raises(ConfigError, match="not a saved paths file"):
        load_traces(PathLearner(), tmp_path / "bad.npz")


def test_site_lanes_are_read_from_yaml_and_a_bad_file_says_what_is_wrong(tmp_path: Path) -> None:
    good = tmp_path / "lanes.yaml"
    good.write_text("lanes:\n  - {group: vehicle, centre_m: [[0, 0], [10, 0]], width_m: 0.8, speed_mps: 8}\n")
    (lane,) = load_site_lanes(good)
    assert lane.source == "site_file" and len(lane.centre_m) == 11 and lane.width_m[0] == 0.8
    bad = tmp_path / "bad.yaml"
    bad.write_text("lanes:\n  - {group: tram, centre_m: [[0, 0]], speed_mps: 8}\n")
    with pytest.raises(ConfigError, match=r"lanes\.0\.group"):
        load_site_lanes(bad)
    with pytest.raises(ConfigError, match=r"lanes\.yml"):
        load_site_lanes(tmp_path / "lanes.yml")


def circle_path(centre: tuple[float, float], radius: float, start_deg: float, end_deg: float) -> SitePath:
    angles = np.radians(np.linspace(start_deg, end_deg, 200))
    c = np.column_stack([centre[0] + radius * np.cos(angles), centre[1] + radius * np.sin(angles)])
    c = resample(c, 0.5)
    n = len(c)
    return SitePath(
        path_id=0, group="vehicle", centre_m=c, width_m=np.full(n, 0.5), speed_mps=np.full(n, 6.0),
        tracks=np.full(n, 10, np.int32),
    )  # fmt: skip


def test_a_future_follows_the_curve_at_the_target_speed() -> None:
    path = circle_path((0.0, 0.0), 10.0, 180.0, 90.0)  # from (-10, 0) clockwise to (0, 10)
    index = PathIndex(PathSet(stamp_s=0.0, frame_id="site", paths=[path]))
    # on the circle at 150°, heading along it (clockwise), at 6 m/s
    theta = np.radians(150.0)
    p = np.array([[10 * np.cos(theta), 10 * np.sin(theta)]])
    v = 6.0 * np.array([[np.sin(theta), -np.cos(theta)]])
    futures = index.futures(["car"], p, v, ARC_TIMES_S)
    assert len(futures.weight) == 1
    # the future's points lie on the circle (its length as chords of 0.5 m), 6 m of arc a second
    within = 10 * np.radians(150.0 - 90.0) / 6.0 >= ARC_TIMES_S  # up to the path's end at 90°
    xy = futures.xy[0][within]
    assert np.abs(np.hypot(xy[:, 0], xy[:, 1]) - 10.0).max() < 0.05
    arc = 10 * (theta - np.arctan2(xy[:, 1], xy[:, 0]))
    np.testing.assert_allclose(arc, 6.0 * ARC_TIMES_S[within], atol=0.1)
    # on the path and along it: the straight-line future keeps only what is left of the paths' share
    assert futures.straight[0] == pytest.approx(1 - 0.9 * 1 / 1.05, abs=0.02)


def test_a_target_off_every_path_or_against_it_is_predicted_straight_on() -> None:
    index = PathIndex(
        PathSet(stamp_s=0.0, frame_id="site", paths=[circle_path((0.0, 0.0), 10.0, 180.0, 90.0)])
    )
    off = index.futures(["car"], np.array([[-12.5, 0.0]]), np.array([[0.0, 6.0]]), ARC_TIMES_S)  # 2.5 m out
    assert off.straight[0] > 0.9
    against = index.futures(["car"], np.array([[-10.0, 0.0]]), np.array([[0.0, -6.0]]), ARC_TIMES_S)
    assert len(against.weight) == 0 and against.straight[0] == 1.0
    standing = index.futures(["car"], np.array([[-10.0, 0.0]]), np.array([[0.0, 0.1]]), ARC_TIMES_S)
    assert len(standing.weight) == 0
    # a pedestrian at a car's speed is not on a pedestrian's path: a car's path is only a third as likely
    walker = index.futures(["pedestrian"], np.array([[-10.0, 0.0]]), np.array([[0.0, 6.0]]), ARC_TIMES_S)
    car = index.futures(["car"], np.array([[-10.0, 0.0]]), np.array([[0.0, 6.0]]), ARC_TIMES_S)
    assert walker.straight[0] > car.straight[0]


def test_the_combined_risk_is_the_level_the_futures_reach_with_probability() -> None:
    from services.hazards.futures import Futures

    futures = Futures(
        target=np.array([0, 0]), weight=np.array([0.5, 0.25]), xy=np.zeros((2, 1, 2)),
        path_id=np.array([1, 2]), straight=np.array([0.25]),
    )  # fmt: skip
    straight = np.array([[2]])  # high straight on
    for future_risk, expected, shown in (
        ([[0, 0]], 0, 0),  # only the straight one (0.25) is in conflict: low, the likeliest future shown
        ([[1, 0]], 1, 0),  # the likeliest path future medium, the straight one high: medium
        ([[0, 2]], 2, -1),  # high with 0.25 + 0.25 = 0.5: the straight one (0.25) ties the path, shown
        ([[2, 2]], 2, 0),
    ):
        certain = (np.array([[1.0]]), np.array([[1.0]]))  # the straight-line future surely high
        risk, which = combined_risk(certain, straight, futures, np.array(future_risk), 1, p_alert=0.3)
        assert risk[0, 0] == expected and which[0, 0] == shown, future_risk
    # a straight-line future that is only 40 % likely to come within 3 m (its heading uncertain) adds 0.1
    unsure = (np.array([[0.0]]), np.array([[0.4]]))
    risk, _ = combined_risk(unsure, np.array([[1]]), futures, np.array([[0, 0]]), 1, p_alert=0.3)
    assert risk[0, 0] == 0  # 0.25 · 0.4 = 0.1
    risk, _ = combined_risk(unsure, np.array([[1]]), futures, np.array([[0, 1]]), 1, p_alert=0.3)
    assert risk[0, 0] == 1  # 0.25 · 0.4 + 0.25 = 0.35


def ped_vehicle_stage(with_paths: bool) -> tuple[HazardStage, TrackList]:
    """The paper's turning vehicle: a wearer walking north along x = 10 towards y = 1; a car coming
    south down x = -4, which turns east round a curve and crosses the wearer's line."""
    stage = HazardStage(HazardConfig(sustain_hits=1))  # one update's risk
    quality = TransformQuality(rmse_m=0.05, samples=100, path_length_m=10, mode="4dof")
    frame = RigidTransform.from_yaw(0.7, np.array([3.0, -2.0, 0.0]))  # the headset's own SLAM frame
    stage.on_transform(
        FrameTransform(
            stamp_s=0.0, frame_id="wearer", headset_id="wearer", source_frame="site", status="calibrated",
            quality=quality, rotation_xyzw=frame.quaternion_xyzw(), translation_m=frame.translation_tuple(),
        )
    )  # fmt: skip
    if with_paths:
        angles = np.radians(np.linspace(180.0, 270.0, 60))
        curve = np.column_stack([6 + 10 * np.cos(angles), 12 + 10 * np.sin(angles)])  # (-4, 12) to (6, 2)
        centre = resample(np.vstack([[[-4.0, 45.0]], curve, [[40.0, 2.0]]]), 1.0)
        n = len(centre)
        road = SitePath(
            path_id=0, group="vehicle", centre_m=centre, width_m=np.full(n, 0.5), speed_mps=np.full(n, 6.5),
            tracks=np.full(n, 10, np.int32),
        )  # fmt: skip
        stage.on_paths(PathSet(stamp_s=0.0, frame_id="site", paths=[road]))
    t = 100.0
    wearer_site = np.array([10.0, -5.0, 1.6])
    stage.place("wearer", t, tuple(frame.apply(wearer_site)), tuple(frame.rotate(np.array([0.0, 1.1, 0.0]))),
                0.7 + np.pi / 2)  # fmt: skip
    # the car 25 m up the side road, heading straight south (the curve is 13 m ahead of it)
    return stage, TrackList(stamp_s=t, frame_id="site", tracks=[track(7, (-4.0, 25.0), (0.0, -6.5))])


def test_a_car_on_a_known_curve_is_a_hazard_before_it_turns() -> None:
    stage, tracks = ped_vehicle_stage(with_paths=False)
    (row,) = stage.update(tracks, tracks.stamp_s).items
    assert row["risk"] == 0  # straight on, it stays 14 m west of the wearer
    stage, tracks = ped_vehicle_stage(with_paths=True)
    hazards = stage.update(tracks, tracks.stamp_s)
    (row,) = hazards.items
    assert row["risk"] >= 1 and row["closest_dist_m"] < 3.0 and 3.0 < row["closest_t_s"] <= 6.0
    # the EIP shown is where the curve's road meets the wearer's line (x = 10, y = 2 in the site frame),
    # given in the headset's frame like every other field
    frame = RigidTransform.from_yaw(0.7, np.array([3.0, -2.0, 0.0]))
    eip_site = frame.inverse().apply(np.array([row["eip_x"], row["eip_y"], row["eip_z"]]))
    assert eip_site[:2] == pytest.approx([10.0, 2.0], abs=0.3)
    assert row["ttc_s"] == pytest.approx(7.0 / 1.1, abs=0.3) and np.isfinite(row["ttc_other_s"])
    assert stage.counters["path_futures_shown"] == 1
    # an empty path set puts it back to straight lines
    stage.on_paths(PathSet(stamp_s=0.0, frame_id="site", paths=[]))
    (row,) = stage.update(tracks, tracks.stamp_s).items
    assert row["risk"] == 0


def test_the_paths_service_learns_from_the_bus_keeps_its_tracks_and_feeds_the_hazards_stage(
    processes: Processes, router_endpoint: str, tmp_path: Path
) -> None:
    """The service as a process: track lists of four cars driven down one road in, a path set out on
    arcas/<site>/paths; stopped with SIGTERM it keeps the tracks, and started again it publishes the same
    path at once; the hazards service takes it (its status counts the set)."""
    settings = BusSettings(site="pth", connect=[router_endpoint])
    topics = Topics("pth")
    argv = [*service_argv("paths", router_endpoint, site="pth", instance="p1"), "--publish-every-s", "0.5"]
    argv += ["--state-dir", str(tmp_path), "--end-after-s", "0.5"]
    proc = processes.python(*argv)
    hazards = processes.python(*service_argv("hazards", router_endpoint, site="pth", instance="h1"))
    inbox = Inbox()
    with open_bus(settings) as bus:
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("paths", "p1"), 1.0)), 20.0)
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("hazards", "h1"), 1.0)), 20.0)
        bus.subscribe(topics.paths(), inbox, depth=100)
        publisher = bus.publisher(topics.tracks(), TrackList, congestion="block")
        time.sleep(0.3)
        now = time.time()
        for car in range(4):  # one after another along y = 2, 30 m each at 10 m/s
            for k in range(30):
                t = now + car * 4.0 + k * 0.1
                publisher.put(
                    TrackList(
                        stamp_s=t, frame_id="site", tracks=[track(10 + car, (-15 + k, 2.0), (10.0, 0.0))]
                    )
                )
            publisher.put(TrackList(stamp_s=now + car * 4.0 + 3.5, frame_id="site", tracks=[]))  # ended
            time.sleep(0.05)

        def newest() -> PathSet | None:
            found = None
            while (sample := inbox.get(0.2)) is not None:
                found = decode(sample.payload, PathSet)
            return found

        def one_path() -> bool:
            got = newest()
            return got is not None and len(got.paths) == 1

        assert wait_until(one_path, 10.0), json.dumps(_status(bus, topics, "paths", "p1"))
        assert wait_until(
            lambda: (
                _status(bus, topics, "hazards", "h1").get("state", {}).get("core", {}).get("path_sets", 0) > 0
            ),
            10.0,
        ), json.dumps(_status(bus, topics, "hazards", "h1"))
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) == 0
    assert (tmp_path / "paths.npz").is_file()
    again = processes.python(
        *argv[:-6], "--instance", "p2", "--publish-every-s", "0.5", "--state-dir", str(tmp_path)
    )
    with open_bus(settings) as bus:
        inbox = Inbox()
        bus.subscribe(topics.paths(), inbox, depth=100)
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("paths", "p2"), 1.0)), 20.0)
        first = None
        deadline = time.monotonic() + 10
        while first is None and time.monotonic() < deadline:
            sample = inbox.get(0.3)
            first = None if sample is None else decode(sample.payload, PathSet)
        assert first is not None and len(first.paths) == 1 and first.tracks_learned["vehicle"] == 4
        (path,) = first.paths
        assert np.abs(path.centre_m[:, 1] - 2.0).max() < 0.1 and path.tracks.max() == 4
    for p in (again, hazards):
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0


def _status(bus: object, topics: Topics, service: str, instance: str) -> dict:
    replies = bus.get_json(topics.status(service, instance), 2.0)  # type: ignore[attr-defined]
    return replies[0][1] if replies else {}


def test_the_straight_line_risk_is_the_chance_the_miss_is_within_the_limit() -> None:
    from services.hazards.risk import conflict_probability, miss_sd

    rng = np.random.default_rng(7)
    for closest, t_star, sd in ((0.0, 2.0, 1.0), (2.5, 4.0, 0.8), (4.0, 5.0, 2.0), (1.0, 7.0, 0.5)):
        p_high, p_medium = conflict_probability(np.array([closest]), np.array([t_star]), np.array([sd]))
        miss = rng.normal(closest, sd, 200_000)  # Monte Carlo of the same model
        expect_medium = np.mean(np.abs(miss) <= 3.0) if t_star <= 6 else 0.0
        expect_high = np.mean(np.abs(miss) <= 1.5) if t_star <= 3 else 0.0
        assert p_medium[0] == pytest.approx(expect_medium, abs=0.005)
        assert p_high[0] == pytest.approx(expect_high, abs=0.005)
    # a velocity uncertain only along the relative motion changes when, not by how much, they miss
    along = np.zeros((1, 6, 6))
    along[0, 3, 3] = 4.0  # σ 2 m/s in x
    relative = np.array([[[5.0, 0.0]]])  # moving in x
    assert miss_sd(relative, np.array([[3.0]]), along, 0.0)[0, 0] == pytest.approx(0.0, abs=1e-9)
    across = np.zeros((1, 6, 6))
    across[0, 4, 4] = 4.0  # σ 2 m/s in y: after 3 s, 6 m across
    across[0, 1, 1] = 0.25  # and 0.5 m of position in y
    assert miss_sd(relative, np.array([[3.0]]), across, 0.1)[0, 0] == pytest.approx(np.sqrt(36 + 0.25 + 0.01))


def standing_wearer_stage() -> HazardStage:
    """A stage whose one headset "w" is calibrated, its SLAM frame the site's."""
    stage = HazardStage()
    quality = TransformQuality(rmse_m=0.05, samples=100, path_length_m=10, mode="4dof")
    stage.on_transform(
        FrameTransform(
            stamp_s=0.0, frame_id="w", headset_id="w", source_frame="site", status="calibrated",
            quality=quality,
        )
    )  # fmt: skip
    return stage


def test_a_risk_is_reported_once_two_updates_within_the_window_had_it_and_drops_at_once() -> None:
    """A pair's level shows from its second track update at it within 0.3 s (one revolution's swing is
    no warning, a level that flickers between updates still is); high the same, medium below it
    meanwhile; an idle update (the same tracks again) confirms nothing."""
    stage = standing_wearer_stage()
    assert (stage.config.sustain_hits, stage.config.sustain_window_s) == (2, 0.3)

    def risk_at(t: float, gap_m: float, idle: bool = False) -> int:
        """A car coming straight at the standing wearer from 10 m, passing ``gap_m`` to its side."""
        stage.place("w", t, (0.0, 0.0, 1.6), (0.0, 0.0, 0.0), 0.0)
        tracks = TrackList(stamp_s=t, frame_id="site", tracks=[track(5, (10.0, gap_m), (-5.0, 0.0))])
        hazards = stage.update(None if idle else tracks, t, idle=idle)
        assert hazards is not None
        return int(hazards.items[0]["risk"])

    assert [risk_at(100.0 + 0.1 * k, 2.5) for k in range(4)] == [0, 1, 1, 1]  # 2.5 m aside in 2 s: medium
    assert [risk_at(100.4 + 0.1 * k, 0.5) for k in range(3)] == [1, 2, 2]  # 0.5 m: high from its second
    assert risk_at(100.7, 8.0) == 0  # passing wide: low at once
    assert risk_at(101.5, 2.5) == 0  # once, after a while: not yet
    assert risk_at(101.55, 2.5, idle=True) == 0  # the same list again confirms nothing
    assert risk_at(101.6, 8.0) == 0
    assert risk_at(101.7, 2.5) == 1  # on, off, on within 0.3 s: a flickering conflict is still one
    assert risk_at(103.0, 2.5) == 0  # the window has passed: it starts again
    plain = HazardStage(dataclasses.replace(HazardConfig(), sustain_hits=1))
    plain.rows, plain.wearers = stage.rows, stage.wearers  # the same wearer
    tracks = TrackList(stamp_s=104.0, frame_id="site", tracks=[track(5, (10.0, 2.5), (-5.0, 0.0))])
    stage.place("w", 104.0, (0.0, 0.0, 1.6), (0.0, 0.0, 0.0), 0.0)
    assert int(plain.update(tracks, 104.0).items[0]["risk"]) == 1  # type: ignore[union-attr]


def test_a_coasting_track_keeps_a_risk_it_had_while_seen_but_starts_none() -> None:
    stage = standing_wearer_stage()

    def risks(t: float) -> dict[int, int]:
        stage.place("w", t, (0.0, 0.0, 1.6), (0.0, 0.0, 0.0), 0.0)
        coming = [track(k, (10.0 - 5.0 * (t - 100.0), y), (-5.0, 0.0)) for k, y in
                  ((1, 2.5), (2, -2.5))]  # fmt: skip
        if t >= 100.3:  # track 1 has been seen at risk; now neither is seen
            coming = [c.model_copy(update={"state": "coasting", "misses": 3}) for c in coming]
        else:  # only track 1 is seen: track 2 coasts from its first appearance on
            coming[1] = coming[1].model_copy(update={"state": "coasting", "misses": 3})
        hazards = stage.update(TrackList(stamp_s=t, frame_id="site", tracks=coming), t)
        assert hazards is not None
        return {int(hazards.targets[int(r["target"])].id): int(r["risk"]) for r in hazards.items}

    seen = [risks(100.0 + dt) for dt in np.arange(0.0, 0.8, 0.1)]
    assert [s[1] for s in seen] == [0, 1, 1, 1, 1, 1, 1, 1]  # confirmed, then kept while coasting
    assert all(s[2] == 0 for s in seen)  # the same motion, only ever coasting: no alert


def test_bench_hazards_times_the_update_with_and_without_the_paths() -> None:
    import contextlib
    import io

    from arcas.bench.hazards import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["--headsets", "3", "--targets", "8", "--updates", "20", "--json"]) == 0
    result = json.loads(out.getvalue())
    assert result["paths"] == 16  # the crossroads: 4 × (straight, right turn, cycle lane, pavement)
    assert result["p50_ms"] > 0 and result["straight_p50_ms"] > 0
    assert result["ratio_p50"] == pytest.approx(result["p50_ms"] / result["straight_p50_ms"], abs=0.01)
