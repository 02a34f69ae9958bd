"""The detector's core on simulated scenes with truth, on the real captures, and as a process."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evaluation.detection import evaluate_seed
from services.detector.background import BackgroundSettings, RangeImageBackground
from services.detector.boxes import classify, fit_box, rectangle_yaw
from services.detector.clustering import cluster
from services.detector.core import Detector, DetectorSettingsCore, detection_score
from services.lidar_ingest.offline import decode_capture
from services.lidar_ingest.pipeline import SensorPipeline, scan_to_cloud
from shared.schemas import POINT_DTYPE, DetectionList, PointCloud, Pose
from shared.velodyne import MODELS
from simulator.bus_sink import sensor_pose
from simulator.lidar import SimulatedLidar
from simulator.motion import trial
from simulator.scene import Scene, load_scene
from tests.conftest import Processes, wait_until
from tests.velodyne_data import CAPTURES, capture


def run_scene(scene: Scene, seconds: float, detector: Detector | None = None, seed: int = 1):
    """(cloud stamp, detection list) of every complete revolution."""
    spec = scene.sensors[0]
    lidar = SimulatedLidar(scene, spec, trial(scene, seed), seed, epoch_s=0.0)
    pipeline = SensorPipeline(spec.id, MODELS[spec.model], lambda reason, detail: None)
    detector = detector or Detector()
    out = []
    for chunk in lidar.stream(0.0, seconds):
        for payload, stamp in zip(chunk.payloads, chunk.times_s, strict=True):
            for scan in pipeline.feed(payload, float(stamp)).scans:
                cloud = scan_to_cloud(scan, spec.id, MODELS[spec.model], sensor_pose(spec))
                out.append((scan.start_s, detector.detect(cloud)))
    return out


def _near(detections: DetectionList, xy: tuple[float, float], within: float = 1.0):
    return [
        d
        for d in detections.detections
        if np.hypot(d.box.center_m[0] - xy[0], d.box.center_m[1] - xy[1]) < within
    ]


@pytest.mark.parametrize("scene", ["ped_scooter", "ped_vehicle", "busy"])
def test_simulated_scenes_meet_the_targets(scene: str) -> None:
    score = evaluate_seed(load_scene(scene), 1, 15.0).summary()
    assert score["recall"] >= 0.98 and score["precision"] >= 0.98
    assert score["center_error_m"] <= 0.2
    assert score["class_accuracy"]["pedestrian"] >= 0.9
    assert score["class_accuracy"].get("car", 1.0) >= 0.9


def test_static_structure_never_becomes_a_detection_after_learning() -> None:
    scene = load_scene("ped_scooter").model_copy(update={"agents": []})
    results = run_scene(scene, 6.0)
    learned = [d for t, d in results if t > 3.5]
    assert learned and all(len(d.detections) == 0 for d in learned)
    assert all(len(d.detections) == 0 for t, d in results)  # nothing while learning either


def test_a_stopped_pedestrian_is_still_detected_10_s_after_stopping() -> None:
    scene = Scene.model_validate(
        {
            "name": "stop",
            "sensors": [{"position_m": [0, 0, 2.0]}],
            "static": [{"center_m": [0, 25, 3], "size_m": [50, 1, 6]}],
            "agents": [
                {
                    "id": "p",
                    "kind": "pedestrian",
                    "path_m": [[-6, 10], [0, 10]],
                    "speed_mps": {"mean": 1.2},
                    "start_s": {"mean": 4.0},
                }
            ],  # walks after the background is learned, stops at t = 9 s
        }
    )
    results = run_scene(scene, 20.0)
    stopped_at = 4.0 + 6 / 1.2
    late = [d for t, d in results if t > stopped_at + 10.0]
    assert late and all(len(_near(d, (0.0, 10.0))) == 1 for d in late)


def test_a_sloped_road_gives_no_ground_detections() -> None:
    scene = Scene.model_validate(
        {
            "name": "slope",
            "ground": {"slope_x": 0.06, "slope_y": -0.03},
            "sensors": [{"position_m": [0, 0, 2.0]}],
            "agents": [
                {
                    "id": "p",
                    "kind": "pedestrian",
                    "path_m": [[12, -6], [12, 6]],
                    "speed_mps": {"mean": 1.3},
                    "start_s": {"mean": 3.5},
                }
            ],
        }
    )
    results = [(t, d) for t, d in run_scene(scene, 9.0) if t > 4.0]
    assert all(len(d.detections) == 1 for _, d in results)
    assert all(d.detections[0].object_class == "pedestrian" for _, d in results)


def test_a_car_at_30_m_is_one_object_and_a_pedestrian_at_35_m_is_found() -> None:
    scene = Scene.model_validate(
        {
            "name": "far",
            "sensors": [{"position_m": [0, 0, 2.0]}],
            "agents": [
                {
                    "id": "car",
                    "kind": "car",
                    "path_m": [[30, -20], [30, 20]],
                    "speed_mps": {"mean": 5.0},
                    "start_s": {"mean": 3.5},
                },
                {
                    "id": "ped",
                    "kind": "pedestrian",
                    "path_m": [[-35, -3], [-35, 3]],
                    "speed_mps": {"mean": 1.0},
                    "start_s": {"mean": 3.5},
                },
            ],
        }
    )
    results = [d for t, d in run_scene(scene, 7.0) if t > 5.0]
    for d in results:
        car = [x for x in d.detections if x.box.center_m[0] > 20]
        ped = [x for x in d.detections if x.box.center_m[0] < -20]
        assert len(car) == 1 and car[0].object_class == "car"
        assert len(ped) == 1 and 3 <= ped[0].num_points <= 40
        # the score: the class fit times the evidence of the points, so the near car is surer than the far
        # pedestrian's few points
        for x in (car[0], ped[0]):
            assert x.score == pytest.approx(detection_score(x.num_points, x.class_confidence))
        assert 0 < ped[0].score < car[0].score <= 1


def test_clustering_joins_within_the_range_adaptive_radius() -> None:
    near = np.array([[5.0, 0.0], [5.4, 0.0], [5.8, 0.0], [9.0, 0.0], [9.1, 0.0], [9.2, 0.0]])
    labels = cluster(near, np.linalg.norm(near, axis=1))
    assert labels[0] == labels[1] == labels[2] != labels[3] == labels[4] == labels[5]
    far = np.array([[40.0, 0.0], [40.0, 0.8], [40.0, 1.6]])  # 0.8 m apart: joined at 40 m only
    assert len(set(cluster(far, np.linalg.norm(far, axis=1)).tolist())) == 1
    close = far * [1 / 8, 1]  # the same 0.8 m gaps at 5 m: three objects
    assert set(cluster(close, np.linalg.norm(close, axis=1), min_points=1).tolist()) == {0, 1, 2}


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(0, 400), spread=st.floats(0.5, 30.0))
def test_clustering_labels_are_scipys_connected_components(seed: int, n: int, spread: float) -> None:
    """The union-find and the int64 cell keys give the labels of the sparse-graph formulation."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    xy = rng.uniform(-spread, spread, (n, 2)) + rng.choice([-20.0, 0.0, 15.0], size=(n, 1))
    range_m = np.linalg.norm(xy, axis=1)
    labels = cluster(xy, range_m, min_points=2)
    if n == 0:
        assert len(labels) == 0
        return
    cell_m, eps_m, eps_per_m = 0.05, 0.45, 0.012
    cells, inverse = np.unique(np.floor(xy / cell_m).astype(np.int64), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    centres = (cells + 0.5) * cell_m
    cell_range = np.full(len(cells), np.inf)
    np.minimum.at(cell_range, inverse, range_m)
    radius = eps_m + eps_per_m * cell_range
    pairs = cKDTree(centres).query_pairs(float(radius.max()) + cell_m, output_type="ndarray")
    d = np.linalg.norm(centres[pairs[:, 0]] - centres[pairs[:, 1]], axis=1)
    pairs = pairs[d < np.maximum(radius[pairs[:, 0]], radius[pairs[:, 1]]) + cell_m]
    m = len(cells)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    _, cell_labels = connected_components(graph, directed=False)
    expected = cell_labels[inverse]
    sizes = np.bincount(expected)
    expected = np.where(sizes[expected] >= 2, expected, -1)
    keep = np.unique(expected[expected >= 0])
    remap = np.full(int(expected.max()) + 2, -1)
    remap[keep] = np.arange(len(keep))
    assert np.array_equal(labels, np.where(expected >= 0, remap[expected], -1))


@pytest.mark.parametrize(
    ("size", "expected"),
    [
        ((0.5, 0.4, 1.7), "pedestrian"),
        ((1.7, 0.6, 1.7), "cyclist"),
        ((4.4, 1.8, 1.5), "car"),
        ((1.8, 0.3, 0.7), "car"),  # a car's front below its windows (glass returns little)
        ((1.7, 0.3, 0.95), "cyclist"),  # up to the belt line it is a cyclist seen in part: the track decides
        ((12.0, 0.3, 3.0), "unknown"),
    ],
)
def test_classes_from_size(size, expected) -> None:
    assert classify(np.array(size))[0] == expected


def test_background_persists_and_reloads_ready(tmp_path: Path) -> None:
    scene = load_scene("ped_scooter").model_copy(update={"agents": []})
    detector = Detector(model_dir=tmp_path)
    run_scene(scene, 4.0, detector)
    detector.save()
    saved = tmp_path / "background_vlp16.npz"
    assert saved.is_file()
    reloaded = RangeImageBackground.load(saved, rings=16)
    assert reloaded is not None and reloaded.state == "ready"
    learned = detector.sensors["vlp16"].background
    assert np.array_equal(reloaded.range_m, learned.range_m) and np.array_equal(
        reloaded.near_m, learned.near_m
    )
    assert RangeImageBackground.load(saved, rings=32) is None  # not this sensor's model
    fresh = Detector(model_dir=tmp_path)
    results = run_scene(load_scene("ped_scooter"), 1.0, fresh)
    assert fresh.sensors["vlp16"].background.state == "ready"  # no new learning period
    assert all(len(d.detections) <= 2 for _, d in results)


def test_moving_agents_during_learning_do_not_enter_the_background() -> None:
    background = RangeImageBackground(rings=1, settings=BackgroundSettings(learn_s=1.0))
    ring = np.zeros(3, np.int64)
    az = np.array([10.0, 20.0, 30.0])
    for k in range(11):  # a wall at 10 m, a walker passing in front of bin 20° for two frames
        r = np.array([10.0, 3.0 if k in (2, 3) else 10.0, 10.0])
        background.update(ring, az, r, k * 0.1)
    assert background.state == "ready"
    assert background.update(ring, az, np.array([10.0, 3.0, 10.0]), 1.2).tolist() == [False, True, False]


@pytest.mark.parametrize("name", list(CAPTURES))
def test_detector_runs_on_every_real_capture(name: str) -> None:
    detector = Detector(DetectorSettingsCore(background=BackgroundSettings(learn_s=0.35)))
    model = "VLP-16" if "productid21" in name else "auto"
    counts = [
        len(detector.detect(scan_to_cloud(scan, "real", MODELS[CAPTURES[name]], Pose())).detections)
        for scan in decode_capture(capture(name), model)
    ]
    assert counts and all(c <= detector.settings.max_targets for c in counts)


def test_the_roadside_capture_is_a_static_scene_once_learned() -> None:
    """einride's VLP-16 capture (13 revolutions): after 0.35 s of learning, at most 2 objects per turn."""
    detector = Detector(DetectorSettingsCore(background=BackgroundSettings(learn_s=0.35)))
    counts = []
    for scan in decode_capture(capture("vlp16_einride_strongest.pcap"), "auto"):
        counts.append(len(detector.detect(scan_to_cloud(scan, "real", MODELS["VLP-16"], Pose())).detections))
    assert len(counts) == 14 and max(counts[5:]) <= 2 and sum(counts[5:]) <= 4


def test_the_detector_takes_track_lists_at_most_at_its_rate(
    processes: Processes, router_endpoint: str
) -> None:
    """Eight sensors' worth of fused track lists (80 a second) for 2 s: the detector decodes about 20 a
    second (``tracks_max_hz``), not every one (each detector decoding each list grew as N²)."""
    from shared.bus import BusSettings, open_bus
    from shared.schemas import TrackList
    from shared.topics import Topics

    topics = Topics("detrate")
    proc = processes.python(
        "-m", "services.detector", "--bus.site", "detrate", "--bus.connect", router_endpoint,
        "--instance", "d1", "--tracks-max-hz", "20",
    )  # fmt: skip
    with open_bus(BusSettings(site="detrate", connect=[router_endpoint])) as bus:
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("detector", "d1"), 1.0)), 20.0)
        publisher = bus.publisher(topics.tracks(), TrackList)
        time.sleep(0.5)
        sent = 0
        started = time.monotonic()
        while time.monotonic() - started < 2.0:
            publisher.put(TrackList(stamp_s=time.time(), frame_id="site", tracks=[], sensors=["s"]))
            sent += 1
            time.sleep(1 / 80)

        def received() -> int:
            replies = bus.get_json(topics.status("detector", "d1"), 2.0)
            return int(replies[0][1]["counters"].get("tracks_received", 0)) if replies else -1

        assert wait_until(lambda: received() >= 30, 5.0)
        time.sleep(0.5)
        taken = received()
    assert sent >= 120 and 30 <= taken <= 48, (sent, taken)  # 2 s at 20 Hz, give or take the edges
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) == 0


def test_detector_service_publishes_detections(processes: Processes, router_endpoint: str) -> None:
    from shared.bus import BusSettings, Inbox, open_bus
    from shared.schemas import decode
    from shared.topics import Topics
    from simulator.bus_sink import BusSink
    from simulator.run import simulate

    settings = BusSettings(site="det", connect=[router_endpoint])
    proc = processes.python(
        "-m",
        "services.detector",
        "--bus.site",
        "det",
        "--bus.connect",
        router_endpoint,
        "--instance",
        "d1",
        "--learn-s",
        "2",
    )
    # the tracker's lists come back to the detector as priors
    tracker = processes.python(
        "-m", "services.tracker", "--bus.site", "det", "--bus.connect", router_endpoint
    )
    inbox = Inbox()
    with open_bus(settings) as bus:
        assert wait_until(lambda: bool(bus.alive_keys(Topics("det").alive("detector", "d1"), 1.0)), 20.0)
        assert wait_until(lambda: bool(bus.alive_keys(Topics("det").alive("tracker", "*"), 1.0)), 20.0)
        bus.subscribe(Topics("det").detections("*"), inbox, depth=500)
        time.sleep(0.3)
        sink = BusSink(bus, load_scene("ped_scooter").sensors[0])
        simulate(load_scene("ped_scooter"), 1, 6.0, time.time(), [sink])
        sink.close()
        lists = []
        deadline = time.monotonic() + 20
        quiet_since = time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - quiet_since < 2.0:
            sample = inbox.get(0.2)
            if sample is not None:
                lists.append(decode(sample.payload, DetectionList))
                quiet_since = time.monotonic()
        status = bus.get_json(Topics("det").status("detector", "d1"), 2.0)[0][1]
    # The clouds came as fast as the simulator made them; the detector keeps the newest two queued
    # and counts the ones it had to drop: every cloud is either a detection list or counted.
    dropped = sum(status["state"]["inbox_dropped"].values())
    assert len(lists) + dropped >= sink.published - 2
    assert len(lists) >= 0.8 * sink.published
    assert any(len(d.detections) >= 1 for d in lists[-20:])
    assert status["state"]["background"] == {"vlp16": "ready"}
    assert set(status["state"]["processing_ms"]) == {"p50", "p90"}
    # the tracker's lists came back as priors: at most tracks_max_hz of them (20 a second), and the
    # clouds came faster than real time
    assert status["counters"]["tracks_received"] >= 5
    for p in (proc, tracker):
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0


def test_eval_detection_cli_prints_the_metrics(processes: Processes) -> None:
    proc = processes.python(
        "-m", "arcas", "eval-detection", "--scene", "ped_scooter", "--seeds", "1", "--duration", "8", "--json"
    )
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    result = json.loads(out.strip().splitlines()[-1])
    assert {"recall", "precision", "center_error_m", "class_accuracy"} <= set(result)


def test_a_car_seen_in_pieces_is_one_object_but_a_pedestrian_beside_it_stays_separate() -> None:
    from services.detector.core import SensorState
    from services.detector.ground import GroundGrid

    rng = np.random.default_rng(0)
    # a car's near side at y = 10: 3.6 m of it in one piece, and its far end cut off by a 0.6 m gap (an
    # occluder); completing the car to 4.5 m away from the sensor covers that piece
    xs = np.concatenate([np.linspace(-1.4, 2.2, 120), np.linspace(2.8, 3.0, 12)])
    side = np.column_stack(
        [xs, np.full(len(xs), 10.0) + rng.normal(0, 0.01, len(xs)), rng.uniform(0.2, 1.45, len(xs))]
    )
    walker = np.column_stack(
        [rng.uniform(-0.2, 0.2, 30) + 4.3, rng.normal(9.8, 0.1, 30), rng.uniform(0.1, 1.7, 30)]
    )
    points = np.vstack([side, walker])
    ground = GroundGrid()
    ground.learn(np.array([[x, y, 0.0] for x in np.arange(-5, 6, 0.5) for y in np.arange(5, 15, 0.5)]))
    state = SensorState(RangeImageBackground(16), ground)
    cloud_stub = type("C", (), {"sensor_id": "s"})()
    found = Detector()._objects(
        points, np.linalg.norm(points, axis=1), np.zeros(len(points)), cloud_stub, state, np.zeros(3)
    )
    kinds = sorted(d.object_class for d, _ in found)
    assert kinds == ["car", "pedestrian"]
    car = next(d for d, _ in found if d.object_class == "car")
    assert car.num_points == 132 and abs(car.box.center_m[1] - 10.9) < 0.15  # completed away from the sensor


def test_a_far_object_between_two_ground_rings_still_gets_its_height() -> None:
    """A VLP-16 2 m up sees the ground at 23 m (-5°) and 38 m (-3°): nothing in between."""
    from services.detector.boxes import NOMINAL_CAR_HEIGHT_M, fit_box
    from services.detector.ground import GroundGrid

    ground = GroundGrid()
    az = np.linspace(0, 2 * np.pi, 2000)
    rings = [np.column_stack([r * np.cos(az), r * np.sin(az), np.full(len(az), -2.0)]) for r in (22.9, 38.2)]
    ground.learn(np.vstack(rings))
    fine_cell, _ = ground.cells(np.array([[30.0, 0.0]]))
    assert not np.isfinite(ground.height[fine_cell[0]])  # never observed
    assert ground.height_at(np.array([[30.0, 0.0]]))[0] == pytest.approx(-2.0)
    # one ring crosses the car's side at 30 m, 0.9 m above the road: 0.9 m of car, not 0 m
    rng = np.random.default_rng(1)
    side = np.column_stack([np.full(40, 30.0), np.linspace(-1.5, 1.5, 40), np.full(40, -1.1)])
    side[:, 0] += rng.normal(0, 0.01, 40)
    box = fit_box(side, float(ground.height_at(side[:, :2].mean(axis=0, keepdims=True))[0]), np.zeros(2))
    # from the coarse ground: its bottom on the road; 0.9 m seen, below a car's windows: a car's height
    assert box.center[2] - box.size[2] / 2 == pytest.approx(-2.0, abs=0.05)
    assert box.object_class == "car" and box.size[2] == pytest.approx(NOMINAL_CAR_HEIGHT_M)
    assert (
        GroundGrid().height_at(np.array([[1.0, 1.0]]))[0] != GroundGrid().height_at(np.array([[1.0, 1.0]]))[0]
    )


def _visible_faces(
    yaw: float, centre: np.ndarray, size: tuple[float, float], sensor: np.ndarray
) -> np.ndarray:
    """Points on the faces of a rectangle that face the sensor (what a LiDAR sees of a car), 5 cm apart."""
    c, s = np.cos(yaw), np.sin(yaw)
    axes = np.array([[c, s], [-s, c]])  # rows: length axis, width axis
    half = np.array(size) / 2
    to_sensor = axes @ (sensor - centre)
    faces = []
    for axis in (0, 1):
        other = 1 - axis
        along = np.arange(-half[other], half[other], 0.05)
        local = np.zeros((len(along), 2))
        local[:, axis] = np.sign(to_sensor[axis]) * half[axis]
        local[:, other] = along
        faces.append(local)
    return np.vstack(faces) @ axes + centre


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(3, 300))
def test_the_compiled_rectangle_search_picks_the_array_forms_best(seed: int, n: int) -> None:
    """The loop's choice scores what the array definition's argmax scores (a tie may pick either)."""
    from services.detector.boxes import COARSE_DIRECTIONS, FINE_DIRECTIONS, _best_rectangle, _closeness

    rng = np.random.default_rng(seed)
    xy = rng.normal(size=(n, 2)) * rng.uniform(0.1, 3.0, size=2)
    xy -= xy.mean(axis=0)
    for directions in (COARSE_DIRECTIONS, FINE_DIRECTIONS[int(rng.integers(len(FINE_DIRECTIONS)))]):
        scores = _closeness(xy, directions)
        assert scores[_best_rectangle(xy, directions)] == pytest.approx(scores.max(), rel=1e-12)


@pytest.mark.parametrize("yaw_deg", [0.0, 12.0, 33.0, 47.0, 71.0, 89.0])
def test_rectangle_fit_finds_a_cars_axes_from_the_two_faces_it_shows(yaw_deg: float) -> None:
    """Seen at an angle a car is an L: its principal axes lie between the faces, the fitted rectangle's
    along them."""
    yaw, centre, sensor = np.deg2rad(yaw_deg), np.array([18.0, 7.0]), np.zeros(2)
    xy = _visible_faces(yaw, centre, (4.5, 1.8), sensor)
    found = rectangle_yaw(xy)
    assert abs((found - yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4) <= np.deg2rad(1.0)
    pca_axis = np.linalg.eigh(np.cov((xy - xy.mean(axis=0)).T))[1][:, -1]
    pca_yaw = np.arctan2(pca_axis[1], pca_axis[0])
    if 20.0 <= yaw_deg <= 70.0:  # both faces long enough to pull PCA off (an L at ±45° to the beam)
        assert abs((pca_yaw - yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4) > np.deg2rad(3.0)
    xyz = np.column_stack([xy, np.full(len(xy), 0.75)])
    box = fit_box(xyz, 0.0, sensor)
    assert box.object_class == "car"
    assert np.hypot(*(box.center[:2] - centre)) < 0.1  # completed away from the sensor, on the true axes
    assert box.size[:2] == pytest.approx((4.5, 1.8), abs=0.1)


def _passing(agents: list[dict], static: list[dict]) -> Scene:
    return Scene.model_validate(
        {"name": "passing", "sensors": [{"position_m": [0, 0, 2.0]}], "agents": agents, "static": static}
    )


def _car_behind_pole(settings: DetectorSettingsCore | None = None) -> list[DetectionList]:
    """A car crossing 20 m away behind a pole 8 m away: the pole's shadow cuts it in two for a while."""
    scene = _passing(
        [
            {
                "id": "car",
                "kind": "car",
                "path_m": [[-12, 20], [12, 20]],
                "speed_mps": {"mean": 6.0},
                "start_s": {"mean": 3.5},
            }
        ],
        [{"kind": "pole", "position_m": [0.0, 8.0], "radius_m": 0.15, "height_m": 4.0}],
    )
    return [d for t, d in run_scene(scene, 8.0, Detector(settings)) if 4.0 < t < 7.5]


def test_a_car_cut_in_two_by_a_poles_shadow_is_one_car() -> None:
    from services.detector.occlusion import OcclusionSettings

    unmerged = _car_behind_pole(DetectorSettingsCore(occlusion=OcclusionSettings(max_gap_m=0.0)))
    assert any(len(_near(d, (0.0, 20.0), 4.0)) >= 2 for d in unmerged)  # the case exists in this scene
    for d in _car_behind_pole():
        near = [x for x in d.detections if x.box.center_m[1] > 15]
        assert len(near) == 1 and near[0].object_class == "car"


def test_two_cyclists_one_behind_the_other_stay_two() -> None:
    """The gap between them is empty space (its beams go on to the ground), not a shadow."""
    ride = {"kind": "cyclist", "speed_mps": {"mean": 4.0}, "start_s": {"mean": 3.5}}
    scene = _passing(
        [
            {"id": "lead", "path_m": [[-7.0, 15], [20.0, 15]], **ride},
            {"id": "follow", "path_m": [[-10.0, 15], [17.0, 15]], **ride},
        ],
        [],
    )
    # from 5 s: before, each one stands where the other waited during learning (in the background)
    counts = [
        len([x for x in d.detections if x.box.center_m[1] > 12]) for t, d in run_scene(scene, 8.0) if t > 5
    ]
    assert counts and min(counts) == 2


def _objects_with(points: np.ndarray, priors, times: np.ndarray | None = None) -> list:
    from services.detector.core import SensorState
    from services.detector.ground import GroundGrid

    ground = GroundGrid()
    ground.learn(np.array([[x, y, 0.0] for x in np.arange(10, 40, 0.5) for y in np.arange(-5, 5, 0.5)]))
    cloud_stub = type("C", (), {"sensor_id": "s", "stamp_s": 0.0})()
    found = Detector()._objects(
        points,
        np.linalg.norm(points, axis=1),
        np.zeros(len(points)) if times is None else times,
        cloud_stub,
        SensorState(RangeImageBackground(16), ground),
        np.zeros(3),
        priors=priors,
    )
    return [d for d, _ in found]


def _prior(centres, yaws, sizes, cars, velocities=None, t_s: float = 0.0):
    from services.detector.priors import Priors

    return Priors(
        np.array(centres, float),
        np.array(yaws, float),
        np.array(sizes, float),
        np.array(cars),
        np.zeros((len(centres), 2)) if velocities is None else np.array(velocities, float),
        t_s,
    )


def test_a_car_seen_end_on_is_completed_from_its_track() -> None:
    """A car driving away at 30 m shows its 1.8 m rear face only: cyclist-sized, centre 2.25 m short."""
    from services.detector.priors import NO_PRIORS

    rng = np.random.default_rng(3)
    face = np.column_stack(
        [np.full(40, 30.0) + rng.normal(0, 0.01, 40), np.linspace(-0.85, 0.85, 40), rng.uniform(0.4, 1.3, 40)]
    )
    alone = _objects_with(face, NO_PRIORS)
    assert [d.object_class for d in alone] != ["car"]
    ahead = _prior([(32.3, 0.0)], [0.0], [(4.5, 1.8)], [True])  # its track: a car heading away
    (det,) = _objects_with(face, ahead)
    assert det.object_class == "car"
    assert det.box.center_m[0] == pytest.approx(32.25, abs=0.1) and det.box.size_m[:2] == pytest.approx(
        (4.5, 1.8)
    )
    # a track of something else there does not make it a car
    assert [
        d.object_class for d in _objects_with(face, _prior([(32.3, 0.0)], [0.0], [(4.5, 1.8)], [False]))
    ] != ["car"]


def test_a_pedestrian_touching_a_cars_cluster_is_split_off_by_the_two_tracks() -> None:
    rng = np.random.default_rng(4)
    side = np.column_stack(
        [
            np.linspace(17.75, 22.25, 150),
            np.full(150, -0.9) + rng.normal(0, 0.01, 150),
            rng.uniform(0.2, 1.45, 150),
        ]
    )
    walker = np.column_stack(
        [rng.normal(22.7, 0.08, 30), rng.normal(-1.0, 0.08, 30), rng.uniform(0.1, 1.7, 30)]
    )
    points = np.vstack([side, walker])
    from services.detector.priors import NO_PRIORS

    assert len(_objects_with(points, NO_PRIORS)) == 1  # within the clustering radius: one object
    both = _prior([(20.0, 0.0), (22.7, -1.0)], [0.0, 0.0], [(4.5, 1.8), (0.5, 0.5)], [True, False])
    found = sorted(_objects_with(points, both), key=lambda d: d.num_points)
    assert [d.object_class for d in found] == ["pedestrian", "car"]
    assert found[0].num_points == 30 and found[1].num_points == 150
    # two tracks on one object (overlapping footprints) never split it
    twice = _prior([(20.0, 0.0), (20.3, 0.0)], [0.0, 0.0], [(4.5, 1.8), (4.5, 1.8)], [True, True])
    assert len(_objects_with(side, twice)) == 1


def test_a_car_piece_is_completed_towards_its_tracks_prediction_not_just_away_from_the_sensor() -> None:
    """Only the far 1.5 m of a car's side shows (its near end hidden): growing it away from the sensor
    would put the car 2.75 m too far; the track's predicted footprint puts it back."""
    rng = np.random.default_rng(5)
    piece = np.column_stack(
        [np.linspace(20.5, 22.0, 40), np.full(40, -0.9) + rng.normal(0, 0.01, 40), rng.uniform(0.3, 1.4, 40)]
    )
    (det,) = _objects_with(piece, _prior([(20.0, 0.0)], [0.0], [(4.5, 1.8)], [True]))
    assert det.object_class == "car"
    assert det.box.center_m[:2] == pytest.approx((20.0, 0.0), abs=0.05)
    assert det.yaw_availability == "sign_unknown"  # the face gave the axes


def test_a_car_piece_with_no_face_takes_its_tracks_yaw_and_says_it_did_not_measure_it() -> None:
    """A patch of a car's roof (a blob, no face): the box takes the track's axes, and the detection says
    its yaw is not a measurement (the tracker would otherwise read the track's own course back as the
    car's heading and never follow a turn)."""
    rng = np.random.default_rng(8)
    patch = np.column_stack(
        [rng.uniform(19.3, 20.3, 60), rng.uniform(-0.5, 0.5, 60), rng.uniform(1.3, 1.4, 60)]
    )
    (det,) = _objects_with(patch, _prior([(20.0, 0.2)], [0.3], [(4.5, 1.8)], [True]))
    assert det.object_class == "car"
    assert det.box.yaw_rad == pytest.approx(0.3)
    assert det.yaw_availability == "unavailable"


def test_a_low_strip_on_a_cyclists_track_is_not_completed_to_a_car() -> None:
    """A waiting cyclist whose rider a walker hides shows its bicycle only: a strip 1.7 m long and half
    a metre high, shaped like a car's end (2.2 m behind it the completed car's centre would be). On the
    cyclist's established track it stays what it was seen as; with no track it is a car's end."""
    rng = np.random.default_rng(9)
    strip = np.column_stack(
        [np.linspace(19.2, 20.9, 30), rng.normal(0.0, 0.02, 30), rng.uniform(0.05, 0.5, 30)]
    )
    from services.detector.priors import NO_PRIORS

    (alone,) = _objects_with(strip.copy(), NO_PRIORS)
    assert alone.object_class == "car" and alone.box.size_m[0] > 4.0
    (det,) = _objects_with(strip.copy(), _prior([(20.05, 0.0)], [0.0], [(1.8, 0.6)], [False]))
    assert det.object_class != "car"
    assert det.box.size_m[0] == pytest.approx(1.7, abs=0.1)
    assert det.box.center_m[:2] == pytest.approx((20.05, 0.0), abs=0.1)


def _side_face(x0: float, x1: float, n: int, seed: int, y: float = -0.9) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [np.linspace(x0, x1, n), np.full(n, y) + rng.normal(0, 0.01, n), rng.uniform(0.3, 1.4, n)]
    )


def test_a_car_on_the_revolutions_seam_is_put_together_with_its_tracks_velocity() -> None:
    """A car at 8 m/s across the azimuth where the revolution starts: its front was scanned at 0.005 s,
    its rear at 0.095 s, 0.72 m further on. Its track's velocity moves the early part on to the late
    part's time: one 4.5 m car where it was at 0.095 s."""
    v = 8.0
    front = _side_face(20.0, 22.25, 60, 6) + np.array([v * 0.005, 0.0, 0.0])
    rear = _side_face(17.75, 19.95, 60, 7) + np.array([v * 0.095, 0.0, 0.0])
    points = np.vstack([front, rear])
    times = np.concatenate([np.full(60, 0.005), np.full(60, 0.095)])
    prior = _prior([(20.0 + v * 0.05, 0.0)], [0.0], [(4.5, 1.8)], [True], [(v, 0.0)], t_s=0.05)
    (det,) = _objects_with(points.copy(), prior, times.copy())
    assert det.time_offset_s == pytest.approx(0.095)
    assert det.box.center_m[0] == pytest.approx(20.0 + v * 0.095, abs=0.05)
    assert det.box.size_m[0] == pytest.approx(4.5, abs=0.05)
    # with no track to move it by, the box over both parts is 0.36 m off the car at its mean time
    from services.detector.priors import NO_PRIORS

    (smeared,) = _objects_with(points.copy(), NO_PRIORS, times.copy())
    assert abs(smeared.box.center_m[0] - (20.0 + v * smeared.time_offset_s)) > 0.3


def test_a_cars_roof_seen_apart_from_its_side_is_part_of_the_same_car(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The side face and a strip of roof further in, more than a clustering radius apart (the windows
    return nothing): the roof's own box, grown to a car away from the sensor, lies beyond the side's
    box, but its points are inside it."""
    side = _side_face(17.75, 22.25, 150, 8, y=4.1)  # the sensor is at the origin: this is the near side
    rng = np.random.default_rng(9)
    roof = np.column_stack([rng.uniform(17.9, 22.1, 60), rng.uniform(5.2, 5.85, 60), np.full(60, 1.42)])
    points = np.vstack([side, roof])
    track = _prior([(20.0, 5.0)], [0.0], [(4.5, 1.8)], [True])
    found = _objects_with(points, track)
    assert [(d.object_class, d.num_points) for d in found] == [("car", 210)]
    assert found[0].box.center_m[:2] == pytest.approx((20.0, 5.0), abs=0.1)
    import services.detector.core as core

    monkeypatch.setattr(core, "PIECE_SHARE", 1.01)  # judged by the completed box's centre alone: two cars
    assert len(_objects_with(points, track)) == 2


def test_a_cars_side_partly_hidden_by_another_road_user_is_completed_towards_its_track() -> None:
    """3.75 m of a 4.5 m car's near side shows, its rear end behind a car crossing in front: grown away
    from the sensor the box would be 0.75 m ahead of the car (and the track's speed with it)."""
    from services.detector.priors import NO_PRIORS

    side = _side_face(18.5, 22.25, 120, 11, y=4.1)
    (alone,) = _objects_with(side, NO_PRIORS)
    assert alone.box.center_m[0] == pytest.approx(20.75, abs=0.05)
    (det,) = _objects_with(side, _prior([(20.0, 5.0)], [0.0], [(4.5, 1.8)], [True]))
    assert det.box.center_m[:2] == pytest.approx((20.0, 5.0), abs=0.05)


def test_a_strip_of_a_cars_roof_takes_its_tracks_axes() -> None:
    """A strip of roof between two shadows is bounded by the shadows' rays, slanted to the car: its own
    rectangle is skewed; the track's heading gives the car's axes."""
    rng = np.random.default_rng(10)
    y = rng.uniform(-0.85, 0.85, 80)
    strip = np.column_stack([20.0 + 0.5 * y + rng.uniform(0.0, 0.6, 80), y, np.full(80, 1.42)])
    (det,) = _objects_with(strip, _prior([(20.2, 0.0)], [0.0], [(4.5, 1.8)], [True]))
    assert det.object_class == "car"
    assert abs(det.box.yaw_rad) < np.radians(1.0)


def _car_side(rng: np.random.Generator, x0: float, x1: float) -> np.ndarray:
    """A windowless car's near side 2.1 m off the x axis (its body, sill to belt line) between x0 and x1,
    and its roof over the cabin: what a sensor at the origin sees of a car at y = 3 m."""
    side = np.column_stack([rng.uniform(x0, x1, 120), np.full(120, 2.1), rng.uniform(0.3, 0.9, 120)])
    cabin = (x0 + x1) / 2
    roof = np.column_stack(
        [rng.uniform(cabin - 1.3, cabin + 0.8, 40), rng.uniform(2.2, 3.8, 40), np.full(40, 1.45)]
    )
    return np.vstack([side, roof])


def test_someone_a_step_behind_a_tracked_car_is_split_off_it_and_a_piece_of_the_car_is_not() -> None:
    """A pedestrian 0.6 m behind a tracked car's rear, their own track lost while the car hid them,
    joins the car's cluster: the car's box stretched over both (its centre 0.4 m back). An upright,
    person-sized group beyond the car's predicted footprint is split off. The car's own low front, beyond
    a prediction 0.8 m behind, is not."""
    rng = np.random.default_rng(12)
    car = _car_side(rng, 17.75, 22.25)
    walker = np.column_stack(
        [rng.normal(17.0, 0.08, 40), rng.normal(2.3, 0.08, 40), rng.uniform(0.1, 1.7, 40)]
    )
    prior = _prior([(20.0, 3.0)], [0.0], [(4.5, 1.8)], [True], [(6.0, 0.0)])
    found = _objects_with(np.vstack([car, walker]), prior)
    assert sorted(d.object_class for d in found) == ["car", "pedestrian"], [d.box for d in found]
    by_class = {d.object_class: d for d in found}
    assert np.hypot(*(np.array(by_class["car"].box.center_m[:2]) - (20.0, 3.0))) <= 0.15
    assert np.hypot(*(np.array(by_class["pedestrian"].box.center_m[:2]) - (17.0, 2.3))) <= 0.3
    ahead = _car_side(rng, 18.55, 23.05)  # the car 0.8 m ahead of its prediction
    (det,) = _objects_with(ahead, prior)
    assert det.object_class == "car"


def test_a_cars_prediction_is_moved_on_to_the_time_its_points_were_scanned() -> None:
    from services.detector.priors import known_car

    prior = _prior([(20.0, 0.0)], [0.0], [(4.5, 1.8)], [True], [(8.0, 0.0)], t_s=10.05)
    car = known_car(np.zeros((40, 1)), prior, 10.005)
    assert car is not None and car.center_xy == pytest.approx((20.0 - 8.0 * 0.045, 0.0))


def test_arcas_detect_tells_a_fixed_sensor_from_a_moving_one(capsys: pytest.CaptureFixture[str]) -> None:
    """The einride VLP-16 stands at a roadside; the HDL-32E capture (GPS sentences in it) is on a vehicle."""
    from arcas.detect_capture import main, revolutions

    fixed = list(revolutions(capture("vlp16_einride_strongest.pcap")))
    moving = list(revolutions(capture("hdl32e_rustlidar_example.pcap")))
    assert max(r["changed_fraction"] or 0.0 for r in fixed) < 0.01
    assert min(r["changed_fraction"] for r in moving[1:]) > 0.15
    assert [r["background"] for r in fixed][-1] == "ready" and sum(r["detections"] for r in fixed) <= 4
    assert main([str(capture("vlp16_einride_strongest.pcap")), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(rows) == len(fixed) and rows[-1]["revolution"] == len(fixed) - 1
    assert main(["/nonexistent.pcap"]) == 2


def test_a_coasting_track_is_still_a_prior_for_a_few_revolutions() -> None:
    """A car hidden for a revolution or two (another car crossing in front) is still where its track
    says: its footprint keeps completing its pieces; after three misses it is no longer used."""
    from services.detector.priors import priors_from
    from services.tracker.core import Tracker
    from shared.schemas import Box, Detection, DetectionList

    tracker = Tracker()
    seen = [
        Detection(
            box=Box(center_m=(8.0 * 0.1 * k, 0.0, 0.75), size_m=(4.5, 1.8, 1.5), yaw_rad=0.0),
            num_points=300,
            object_class="car",
            class_confidence=0.9,
            sensor_id="s",
        )
        for k in range(10)
    ]
    listed = None
    counts = []
    for k in range(15):
        listed = tracker.update(
            DetectionList(
                stamp_s=0.1 * k,
                frame_id="site",
                sensor_id="s",
                scan_index=k,
                detections=[seen[k]] if k < 10 else [],
            )
        )
        counts.append((listed.tracks[0].state, len(priors_from(listed, listed.stamp_s + 0.05))))
    assert counts[9] == ("confirmed", 1)
    assert ("coasting", 1) in counts[10:]
    assert counts[-1] == ("coasting", 0)


def test_a_cyclist_cut_in_two_by_a_pedestrian_in_front_is_joined_by_its_track() -> None:
    """The middle 0.5 m of a cyclist hidden (its parts more than a clustering radius apart): two
    pedestrian-sized pieces alone; inside one established cyclist's footprint, one cyclist. Two
    pedestrians side by side, each with its own track, stay two."""
    from services.detector.priors import NO_PRIORS

    rng = np.random.default_rng(13)

    def piece(x0: float, x1: float, n: int) -> np.ndarray:
        return np.column_stack([rng.uniform(x0, x1, n), rng.normal(4.0, 0.05, n), rng.uniform(0.2, 1.7, n)])

    cyclist = np.vstack([piece(19.1, 19.5, 40), piece(20.3, 20.9, 50)])
    assert len(_objects_with(cyclist, NO_PRIORS)) == 2
    track = _prior([(20.0, 4.0)], [0.0], [(1.8, 0.6)], [False])
    (det,) = _objects_with(cyclist, track)
    assert det.num_points == 90 and det.object_class == "cyclist"
    walkers = np.vstack([piece(19.0, 19.4, 40), piece(20.6, 21.0, 40)])
    two = _prior([(19.2, 4.0), (20.8, 4.0)], [0.0, 0.0], [(0.5, 0.5), (0.5, 0.5)], [False, False])
    assert len(_objects_with(walkers, two)) == 2


def test_warm_up_compiles_every_loop_the_service_meets_on_clouds_from_the_bus() -> None:
    """Compiled on the first cloud instead, the detector's loops held it for seconds and the service's
    inbox dropped the clouds behind it (the fault tests counted one rejection short). After ``warm_up``,
    clouds as the bus delivers them (read-only, decoded) through learning and detection compile nothing."""
    import numba

    from arcas.bench.detector import clouds
    from services.detector import background, boxes, clustering, core
    from shared.schemas.codec import decode, encode

    core.warm_up()
    kernels = [
        obj
        for module in (background, boxes, clustering, core)
        for obj in vars(module).values()
        if isinstance(obj, numba.core.registry.CPUDispatcher)
    ]
    assert len(kernels) >= 8
    compiled = {k: len(k.signatures) for k in kernels}
    detector = core.Detector(core.DetectorSettingsCore(background=background.BackgroundSettings(learn_s=0.3)))
    found = 0
    for cloud in clouds(1.0):
        found += len(detector.detect(decode(encode(cloud), PointCloud)).detections)
    assert found > 0
    assert {k.__name__: len(k.signatures) for k in kernels} == {k.__name__: n for k, n in compiled.items()}


def test_the_compiled_cells_and_ranges_are_numpys_to_the_bit() -> None:
    """``cells_and_ranges`` (one compiled pass) against ``cells`` and numpy's float32 range, on
    simulated revolutions and on azimuths either side of every bin edge."""
    from arcas.bench.detector import clouds

    model = RangeImageBackground(16)
    for cloud in clouds(0.3):
        p = cloud.points
        cell, range_m = model.cells_and_ranges(p)
        np.testing.assert_array_equal(cell, model.cells(p["ring"], p["azimuth_deg"]))
        np.testing.assert_array_equal(range_m, np.sqrt(p["x"] * p["x"] + p["y"] * p["y"] + p["z"] * p["z"]))
        assert range_m.dtype == np.float32
    edges = np.arange(0.0, 360.0, 0.2, dtype=np.float32)
    points = np.zeros(3 * len(edges), POINT_DTYPE)
    points["azimuth_deg"] = np.concatenate(
        [edges, np.nextafter(edges, np.float32(0.0)), np.nextafter(edges, np.float32(400.0))]
    )
    points["ring"] = np.arange(len(points)) % 16
    cell, _ = model.cells_and_ranges(points)
    np.testing.assert_array_equal(cell, model.cells(points["ring"], points["azimuth_deg"]))
