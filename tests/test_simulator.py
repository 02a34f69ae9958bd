"""The simulator against closed forms, the decoder and velodyne-decoder; the paper's scenarios."""

from __future__ import annotations

import csv
import hashlib
from pathlib import Path

import numpy as np
import pytest

from services.lidar_ingest.offline import decode_capture
from services.lidar_ingest.pipeline import SensorPipeline
from shared.errors import ConfigError
from shared.velodyne import MODELS
from simulator.lidar import SimulatedLidar
from simulator.motion import trial
from simulator.outputs import PcapWriter
from simulator.raycast import GROUND
from simulator.run import simulate
from simulator.scene import Scene, load_scene, shipped_scenes
from simulator.truth import TruthWriter, expected_intersection
from tests.conftest import Processes

VLP16 = MODELS["VLP-16"]


def _scene(**extra) -> Scene:
    base = {"name": "t", "sensors": [{"position_m": [0.0, 0.0, 2.0], "range_noise_m": 0.0}]}
    return Scene.model_validate({**base, **extra})


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _decode(sim: SimulatedLidar, start: float, count: int):
    chunk = sim.packets(start, count)
    pipeline = SensorPipeline("sim", VLP16, lambda reason, detail: pytest.fail(f"rejected {reason}"))
    scans = [
        s
        for t, p in zip(chunk.times_s, chunk.payloads, strict=True)
        for s in pipeline.feed(p, float(t)).scans
    ]
    return chunk, scans + pipeline.finish().scans


def test_a_wall_at_a_known_distance_lands_at_that_range_on_every_ring() -> None:
    # a wall across the x axis, 10 m ahead of the sensor, tall enough for every laser
    scene = _scene(
        ground={"z_m": -100.0}, static=[{"center_m": [10.5, 0.0, 0.0], "size_m": [1.0, 200.0, 50.0]}]
    )
    sim = SimulatedLidar(scene, scene.sensors[0], [], seed=1)
    _, scans = _decode(sim, 100.0, 160)
    points = np.concatenate([s.points.xyz for s in scans])
    rings = np.concatenate([s.points.ring for s in scans])
    ahead = np.abs(np.arctan2(points[:, 1], points[:, 0])) < np.deg2rad(30)
    assert set(rings[ahead].tolist()) == set(range(16))
    np.testing.assert_allclose(points[ahead, 0], 10.0 - 0.0, atol=0.0011)  # the face at x = 10, 2 mm units


def test_ground_ranges_follow_each_laser_elevation() -> None:
    # flat ground, sensor 2 m up; concrete, bright enough to return to 38 m (asphalt thins out from 35 m)
    scene = _scene(ground={"surface": "concrete"})
    sim = SimulatedLidar(scene, scene.sensors[0], [], seed=1)
    chunk = sim.packets(100.0, 75)
    # lasers pointing down far enough to meet the ground within the rated 100 m (not the -1° one)
    down = np.asarray(VLP16.elevation_deg)[VLP16.channel_laser] < -2
    hits = chunk.hit[:, :, down]
    assert np.all(hits == GROUND)
    ranges = np.linalg.norm(chunk.points_site[:, :, down] - [0, 0, 2.0], axis=-1)
    el = np.deg2rad(np.asarray(VLP16.elevation_deg)[VLP16.channel_laser][down])
    z_origin = 2.0 + np.asarray(VLP16.vertical_offset_m)[VLP16.channel_laser][down]
    expected = z_origin / np.sin(-el)  # closed form: h / sin(depression)
    np.testing.assert_allclose(ranges, np.broadcast_to(expected, ranges.shape), atol=0.03)


def test_decoder_reads_the_packets_back_to_the_ray_cast_points_within_1mm() -> None:
    scene = load_scene("busy")
    trajectories = trial(scene, 3)
    spec = scene.sensors[0].model_copy(update={"range_noise_m": 0.02})
    sim = SimulatedLidar(scene, spec, trajectories, seed=3, epoch_s=100.0)
    chunk, scans = _decode(sim, 105.0, 200)
    returned = chunk.hit != -1  # any return: ground, static or agent
    truth_site = chunk.points_site[returned]
    yaw = np.deg2rad(spec.yaw_deg)
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    truth_sensor = (truth_site - np.asarray(spec.position_m)) @ rot  # site -> sensor frame
    decoded = np.concatenate([s.points.xyz for s in scans]).astype(np.float64)
    assert len(decoded) == returned.sum() - (np.linalg.norm(truth_sensor, axis=1) < 0.3).sum()
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(truth_sensor).query(decoded)
    # the range travels in 2 mm units (at most 1 mm off) and is decoded in float32 (about 0.01 mm)
    assert distance.max() < 1e-3 + 1e-5


def test_an_agent_behind_a_wall_returns_no_points_until_it_emerges() -> None:
    scene = _scene(
        static=[{"center_m": [10.0, 5.0, 2.0], "size_m": [0.5, 10.0, 4.0]}],  # a wall from y = 0 to y = 10
        agents=[
            {
                "id": "p",
                "kind": "pedestrian",
                "path_m": [[12.0, 9.0], [12.0, -6.0]],
                "speed_mps": {"mean": 1.5},
            }
        ],
    )
    trajectories = trial(scene, 1)
    sim = SimulatedLidar(scene, scene.sensors[0], trajectories, seed=1, epoch_s=0.0)
    hidden_until = (
        9.0 - 0.25
    ) / 1.5  # its near edge leaves the wall's shadow, seen from the origin, at y ~ 0
    per_revolution = round(sim.model.packet_period_s**-1 / 10)
    seen = []
    for r in range(0, 100, 5):
        chunk = sim.packets(r * 0.1, per_revolution)
        seen.append((r * 0.1, int((chunk.hit == 0).sum())))
    assert all(n == 0 for t, n in seen if t < hidden_until - 1.0)
    assert all(n > 20 for t, n in seen if t > hidden_until + 1.0)


def test_pcap_is_readable_by_velodyne_decoder_and_by_lidar_ingest(tmp_path: Path) -> None:
    vd = pytest.importorskip("velodyne_decoder")
    scene = load_scene("ped_scooter")
    path = tmp_path / "cap.pcap"
    writer = PcapWriter(path)
    summary = simulate(scene, 1, 2.0, 1_700_000_000.0, [writer])
    writer.close()
    theirs = list(vd.read_pcap(str(path), vd.Config(model=vd.Model.VLP16, min_range=0.3)))
    ours = list(decode_capture(path, "auto"))
    assert summary.packets == 1507
    assert len(theirs) >= 19 and len(ours) >= 20
    assert abs(sum(len(s.points) for s in theirs) - sum(len(s.points) for s in ours)) < 0.01 * sum(
        len(s.points) for s in ours
    )


def test_paper_scenarios_produce_a_conflict_at_the_stated_speeds(tmp_path: Path) -> None:
    for name, (a, b), speeds in [
        ("ped_scooter", ("pedestrian", "scooter"), (1.2, 3.2)),
        ("ped_vehicle", ("pedestrian", "vehicle"), (1.1, 6.5)),
    ]:
        scene = load_scene(name)
        drawn = {k: [] for k in (a, b)}
        for seed in range(1, 31):
            for traj in trial(scene, seed):
                drawn[traj.agent.id].append(traj.speed_mps)
        assert np.mean(drawn[a]) == pytest.approx(speeds[0], abs=0.1)
        assert np.mean(drawn[b]) == pytest.approx(speeds[1], abs=0.35)
        truth = TruthWriter(tmp_path / f"{name}.csv")
        summary = simulate(scene, 1, 12.0, 0.0, [], truth)
        truth.close()
        assert summary.min_ttc_s[(a, b)] < 1.5  # they really meet
        assert summary.visible_points[a] > 1000 and summary.visible_points[b] > 1000
        rows = _rows(tmp_path / f"{name}_pairs.csv")
        assert rows and all(r["agent_a"] == a and r["agent_b"] == b for r in rows)
        first = rows[0]
        assert float(first["ttc_a_s"]) == pytest.approx(float(first["d_eip_a_m"]) / speeds[0], rel=0.2)


def test_the_same_seed_gives_the_same_bytes(tmp_path: Path) -> None:
    digests = []
    for run in range(2):
        path = tmp_path / f"{run}.pcap"
        writer = PcapWriter(path)
        simulate(load_scene("busy"), 7, 1.0, 1_700_000_000.0, [writer])
        writer.close()
        digests.append(hashlib.sha256(path.read_bytes()).hexdigest())
    assert digests[0] == digests[1]
    writer = PcapWriter(tmp_path / "other.pcap")
    simulate(load_scene("busy"), 8, 1.0, 1_700_000_000.0, [writer])
    writer.close()
    assert hashlib.sha256((tmp_path / "other.pcap").read_bytes()).hexdigest() != digests[0]


def test_expected_intersection_against_hand_computed_crossings() -> None:
    # A walks +x at 1 m/s from (-5, 0); B drives -y at 5 m/s from (0, 20): they meet at the origin
    c = expected_intersection(
        np.array([-5.0, 0]), np.array([1.0, 0]), np.array([0.0, 20]), np.array([0.0, -5])
    )
    assert c is not None and c.eip == pytest.approx((0.0, 0.0), abs=1e-12)
    assert (c.ttc_a_s, c.ttc_b_s, c.distance_a_m, c.distance_b_m) == pytest.approx((5.0, 4.0, 5.0, 20.0))
    assert (
        expected_intersection(
            np.array([5.0, 0]), np.array([1.0, 0]), np.array([0.0, 20]), np.array([0.0, -5])
        )
        is None
    )  # A already past the crossing
    assert (
        expected_intersection(np.zeros(2), np.array([1.0, 0]), np.array([0.0, 1]), np.array([2.0, 0])) is None
    )


def test_shipped_scenes_by_name_and_clear_errors(tmp_path: Path) -> None:
    assert shipped_scenes() == [
        "busy",
        "no_conflict",
        "ped_scooter",
        "ped_vehicle",
        "real_motion",
        "two_sensors",
    ]
    for name in shipped_scenes():
        assert load_scene(name).name == name
    with pytest.raises(ConfigError, match="neither a shipped scene"):
        load_scene("nope")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nsensors: [{rpm: 5000}]\n")
    with pytest.raises(ConfigError, match=r"sensors\.0\.rpm"):
        load_scene(bad)


def test_arcas_sim_writes_both_files(processes: Processes, tmp_path: Path) -> None:
    proc = processes.python(
        "-m",
        "arcas",
        "sim",
        "ped_scooter",
        "--seed",
        "1",
        "--duration",
        "20",
        "--out",
        str(tmp_path / "cap.pcap"),
        "--truth",
        str(tmp_path / "truth.csv"),
    )
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    assert (tmp_path / "cap.pcap").stat().st_size > 15_000 * 1248
    rows = _rows(tmp_path / "truth.csv")
    assert len(rows) == 200 * 2 and {r["agent"] for r in rows} == {"pedestrian", "scooter"}
    assert "conflicts: pedestrian/scooter" in out


def test_simulated_clouds_straight_onto_the_bus(router_endpoint: str) -> None:
    from shared.bus import BusSettings, Inbox, open_bus
    from shared.schemas import PointCloud, decode
    from shared.topics import Topics
    from simulator.bus_sink import BusSink

    scene = load_scene("ped_scooter")
    settings = BusSettings(site="simbus", connect=[router_endpoint])
    inbox = Inbox()
    with open_bus(settings) as listener, open_bus(settings) as bus:
        listener.subscribe(Topics("simbus").lidar_cloud("vlp16"), inbox, depth=100)
        import time

        time.sleep(0.3)
        sink = BusSink(bus, scene.sensors[0])
        simulate(scene, 1, 1.0, 1_700_000_000.0, [sink])
        sink.close()
        clouds = []
        while (sample := inbox.get(1.0)) is not None:
            clouds.append(decode(sample.payload, PointCloud))
    assert len(clouds) == sink.published >= 10
    complete = [c for c in clouds if c.complete]
    assert complete and all(c.model == "VLP-16" and len(c.points) > 10_000 for c in complete)
    assert clouds[0].sensor_pose.position_m == (6.0, -6.0, 2.0)


def test_a_dual_return_sensor_decodes_with_both_returns_marked() -> None:
    scene = load_scene("ped_scooter")
    spec = scene.sensors[0].model_copy(update={"return_mode": "dual"})
    sim = SimulatedLidar(scene, spec, trial(scene, 1), seed=1)
    assert sim.packet_period_s == pytest.approx(VLP16.packet_period_s / 2)  # 1508 packets/s
    chunk, scans = _decode(sim, 0.0, 400)
    assert {c[1204] for c in chunk.payloads} == {0x39}
    complete = [s for s in scans if s.complete]
    assert complete and all(s.return_mode == "dual" for s in complete)
    # one surface per firing: the last and the strongest echo are the same, emitted once as "both"
    assert set(np.concatenate([s.points.return_type for s in complete]).tolist()) == {3}
    assert len(complete[0].points) == pytest.approx(
        (chunk.hit != -1).sum() / 2 / (len(chunk.times_s) / 150.7), rel=0.05
    )


def test_simulated_headsets_log_each_targets_first_shown_and_first_alert_once_per_trial(tmp_path) -> None:
    import json

    from services.tcp_gateway.client import HeadsetClient
    from shared.alignment import RigidTransform
    from simulator.headsets import SimulatedHeadsets
    from simulator.motion import trial

    scene = load_scene("ped_scooter")
    log = tmp_path / "headsets.jsonl"
    headsets = SimulatedHeadsets(scene, "127.0.0.1:1", "", log)
    frame = RigidTransform.from_yaw(0.7, [3.0, -2.0, 0.0])
    client = HeadsetClient("pedestrian", lambda t: (np.zeros(3), 0.0), convention="rh_zup", slam_frame=frame)
    site_p = np.array([4.0, 1.0, 0.9])

    def item(target: int | str, cue: str, risk: str) -> dict:
        return {
            "id": target, "class": "cyclist", "cue": cue, "risk": risk, "ttc_s": None, "distance_m": 4.1,
            "closest_dist_m": 1.0, "closest_t_s": 2.0,
            "p": frame.apply(site_p).tolist(), "v": frame.rotate(np.array([0.0, -3.0, 0.0])).tolist(),
        }  # fmt: skip

    headsets.set_trial(trial(scene, 1), 100.0, seed=1)
    headsets._log_alerts(
        "pedestrian", client, [item(5, "box", "low"), item("teammate-1", "arrow", "high")], 101.5
    )
    headsets._log_alerts("pedestrian", client, [item(5, "box", "medium"), item(6, "none", "high")], 101.6)
    headsets.set_trial(trial(scene, 2), 200.0, seed=2)
    headsets._log_alerts("pedestrian", client, [item(5, "box", "low")], 201.0)
    records = [json.loads(line) for line in log.read_text().splitlines()]
    alerts = [(r["seed"], r["alert"]["id"], r["level"]) for r in records if "alert" in r]
    assert alerts == [
        (1, 5, "shown"),
        (1, "teammate-1", "shown"),
        (1, "teammate-1", "alert"),
        (1, 5, "alert"),
        (2, 5, "shown"),
    ]
    first = next(r for r in records if "alert" in r)
    assert first["trial_t"] == pytest.approx(1.5)
    assert np.allclose(first["alert"]["site_p"], site_p, atol=1e-3)
    assert np.allclose(first["alert"]["site_v"], [0.0, -3.0, 0.0], atol=1e-3)
    assert [r["trial_started"] for r in records if "trial_started" in r] == [1, 2]


@pytest.mark.parametrize("accel", [None, 1.5])
def test_agents_brake_to_a_stop_at_the_end_of_their_path(accel: float | None) -> None:
    """Speed is the derivative of the distance, braking is at the kind's rate, and the end is reached."""
    scene = Scene.model_validate(
        {
            "name": "stop",
            "sensors": [{"position_m": [0, 0, 2.0]}],
            "agents": [
                {
                    "id": "car",
                    "kind": "car",
                    "path_m": [[0, 0], [40, 0]],
                    "speed_mps": {"mean": 8.0},
                    "start_s": {"mean": 1.0},
                    "accel_mps2": accel,
                },
                {
                    "id": "ped",
                    "kind": "pedestrian",
                    "path_m": [[0, 5], [6, 5]],
                    "speed_mps": {"mean": 1.4},
                    "brake_mps2": 0.7,
                },
            ],
        }
    )
    for trajectory, brake in zip(trial(scene, 1), (3.0, 0.7), strict=True):
        t = np.arange(0.0, 20.0, 1e-3)
        s, v = trajectory.distance(t), trajectory.speed(t)
        away = np.abs(t - trajectory.start_s) > 3e-3  # without a ramp the start is a step
        np.testing.assert_allclose(np.gradient(s, t)[away][2:-2], v[away][2:-2], atol=0.01)
        decel = -np.diff(v) / 1e-3
        assert decel.max() == pytest.approx(brake, rel=1e-6)  # never a dead stop from speed
        assert s[-1] == pytest.approx(trajectory.length_m) and v[-1] == 0.0


def test_a_corner_is_rounded_by_the_arc_tangent_to_both_segments() -> None:
    """A 90° corner between two 20 m legs: the arc starts halfway along each (radius 10 m), passes
    R (√2 − 1) from the corner, and turns by at most 1° a chord; a walker's starts 0.5 m before it."""
    from simulator.motion import rounded_corners

    legs = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 20.0]])
    path = rounded_corners(legs)
    headings = np.arctan2(*np.diff(path, axis=0).T[::-1])
    assert np.degrees(np.abs(np.diff(headings))).max() <= 1.0 + 1e-9
    assert headings[0] == 0.0 and headings[-1] == pytest.approx(np.pi / 2)
    arc = path[1:-1]
    np.testing.assert_allclose(np.hypot(*(arc - [10.0, 10.0]).T), 10.0)  # on the circle about (10, 10)
    assert np.hypot(*(path - legs[1]).T).min() == pytest.approx(10.0 * (np.sqrt(2) - 1))
    walker = rounded_corners(legs, reach_m=0.5)
    assert np.hypot(*(walker - legs[1]).T).min() == pytest.approx(0.5 * (np.sqrt(2) - 1))
    # straight on (collinear waypoints) and a two-point path stay as they are
    np.testing.assert_array_equal(
        rounded_corners(np.array([[0.0, 0], [5, 0], [9, 0]])), [[0, 0], [5, 0], [9, 0]]
    )
    np.testing.assert_array_equal(rounded_corners(legs[:2]), legs[:2])


def test_a_curve_given_as_chords_is_driven_as_its_circle() -> None:
    """ped_vehicle's 80° bend is waypoints 10° apart on a 10 m circle about (6, 12): the car follows
    that circle (within the chords' 4 cm sagitta) and its true heading turns smoothly, where before
    it jumped 10° at each waypoint."""
    scene = load_scene("ped_vehicle")
    car = next(t for t in trial(scene, 1) if t.agent.kind == "car")
    t = np.arange(0.0, 12.0, 0.01)
    centre, velocity, heading = car.state(t, scene.ground)
    in_bend = (centre[:, 1] < 12.0) & (centre[:, 0] < 4.2) & (centre[:, 1] > 2.2)
    assert in_bend.sum() > 100
    np.testing.assert_allclose(np.hypot(*(centre[in_bend, :2] - [6.0, 12.0]).T), 10.0, atol=0.04)
    steps = np.degrees(np.abs(np.diff(np.unwrap(heading))))
    assert steps.max() <= 1.0 + 1e-9
    np.testing.assert_allclose(np.hypot(*velocity[:, :2].T), car.speed(t), atol=1e-9)


def test_colliding_agents_are_those_whose_footprints_intersect() -> None:
    from simulator.motion import colliding

    scene = Scene.model_validate(
        {
            "name": "crash",
            "sensors": [{"position_m": [0, 0, 2.0]}],
            "agents": [
                {"id": "car", "kind": "car", "path_m": [[0, 0], [40, 0]], "speed_mps": {"mean": 5.0}},
                {
                    "id": "ped",
                    "kind": "pedestrian",
                    "path_m": [[10, -3], [10, 5]],
                    "speed_mps": {"mean": 1.0},
                },
                {
                    "id": "far",
                    "kind": "pedestrian",
                    "path_m": [[-10, -5], [-10, 5]],
                    "speed_mps": {"mean": 1.0},
                },
            ],
        }
    )
    trajectories = trial(scene, 1)
    # the car (x = 5 t ± 2.25, y = ±0.9) spans the walker's x = 10 ± 0.25 from 1.5 s to 2.5 s; the
    # walker is at y = -3 + t (± 0.25)
    assert colliding(trajectories, 1.0, scene.ground).tolist() == [False, False, False]  # car not there yet
    assert colliding(trajectories, 1.6, scene.ground).tolist() == [False, False, False]  # y = -1.4: beside
    assert colliding(trajectories, 2.3, scene.ground).tolist() == [True, True, False]  # y = -0.7: inside
    assert colliding(trajectories, 2.8, scene.ground).tolist() == [False, False, False]  # car gone past
