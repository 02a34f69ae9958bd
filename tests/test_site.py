"""Setting up a site: a sensor's pose from its data (survey), two sensors into one frame (register), the
site file, and ``arcas up --site-file`` running both sensors. Simulated sensors at known poses are the
judges of accuracy; the real captures of ../shared/testdata/velodyne say what happens on real data."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from arcas.site import sitefile
from arcas.site.register import MIN_CONSTRAINT, register, yaw_guess
from arcas.site.survey import learn_static, survey, tilt_from_up
from shared.errors import ConfigError
from simulator.run import sensor_clouds
from simulator.scene import StaticBox, load_scene
from tests.conftest import REPO, Processes, free_port, wait_until
from tests.velodyne_data import VELODYNE as DATA

pytest.importorskip("open3d", reason="arcas survey and register need open3d (scripts/setup installs it)")


def test_roll_and_pitch_from_the_up_direction_invert_the_sensor_rotation() -> None:
    for roll, pitch in [(0.0, 0.0), (2.3, -3.1), (-7.0, 4.5), (12.0, 11.0)]:
        rotation = Rotation.from_euler("ZYX", [37.0, pitch, roll], degrees=True).as_matrix()
        up_in_sensor = rotation.T @ np.array([0.0, 0.0, 1.0])
        assert tilt_from_up(up_in_sensor) == pytest.approx((roll, pitch), abs=1e-9)


@pytest.mark.parametrize(("height", "roll", "pitch", "seed"), [(4.37, 2.3, -3.1, 1), (2.8, -1.4, 0.9, 2)])
def test_survey_recovers_a_raised_tilted_sensor(height: float, roll: float, pitch: float, seed: int) -> None:
    scene = load_scene("ped_scooter")
    spec = scene.sensors[0]
    scene.sensors[0] = spec.model_copy(
        update={"position_m": (*spec.position_m[:2], height), "roll_deg": roll, "pitch_deg": pitch}
    )
    result = survey(learn_static(sensor_clouds(scene, seed, 4.0)))
    assert not result.refused, result.reason
    assert result.height_m == pytest.approx(height, abs=0.02)
    assert result.roll_deg == pytest.approx(roll, abs=0.2) and result.pitch_deg == pytest.approx(
        pitch, abs=0.2
    )
    assert result.static_share is not None and result.static_share > 0.95  # walkers are not the scene


def test_survey_refuses_two_ground_levels() -> None:
    scene = load_scene("ped_scooter")
    terrace = StaticBox(
        name="terrace", center_m=(14.0, -12.0, 0.4), size_m=(20.0, 14.0, 0.8), surface="concrete"
    )
    scene = scene.model_copy(update={"static": [*scene.static, terrace]})
    result = survey(learn_static(sensor_clouds(scene, 1, 3.0)))
    assert result.refused and "two ground planes" in (result.reason or "")


def test_survey_on_the_real_captures_flags_the_moving_one_and_trusts_no_unclear_ground() -> None:
    from arcas.site.survey import clouds_of

    moving = survey(learn_static(clouds_of(str(DATA / "hdl32e_rustlidar_example.pcap"), "auto", 10)))
    assert moving.refused and "does not stand still" in (moving.reason or "")
    for capture in sorted(DATA.glob("*.pcap")):
        result = survey(learn_static(clouds_of(str(capture), "auto", 10)))
        if result.refused:
            assert result.reason, capture.name
        else:  # a plausible mounting, and the data's own limits said
            assert result.height_m is not None and 0.3 < result.height_m < 10.0, capture.name
            assert abs(result.roll_deg or 0.0) < 15 and abs(result.pitch_deg or 0.0) < 15, capture.name
            assert result.residual_m is not None and result.residual_m < 0.05, capture.name
            assert result.static_share is not None or result.warnings, capture.name


# --- registration ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def corner() -> dict[str, np.ndarray]:
    """The two-sensor scene's static returns, each in its sensor's frame, and the truth (south -> north)."""
    scene = load_scene("two_sensors")
    out = {s.id: learn_static(sensor_clouds(scene, 1, 3.0, s.id)).points for s in scene.sensors}
    north, south = scene.sensors

    def pose(spec: object) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = spec.rotation()  # type: ignore[attr-defined]
        m[:3, 3] = spec.position_m  # type: ignore[attr-defined]
        return m

    out["truth"] = np.linalg.inv(pose(north)) @ pose(south)
    return out


def _error(found: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    d = np.linalg.inv(truth) @ found
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(Rotation.from_matrix(d[:3, :3]).magnitude()))


@pytest.mark.slow
@pytest.mark.parametrize("guess", ["none", "2 m and 20° off"])
def test_register_recovers_the_second_sensor(corner: dict[str, np.ndarray], guess: str) -> None:
    truth = corner["truth"]
    initial = None if guess == "none" else truth @ yaw_guess(1.4, -1.4, 20.0)
    result = register(corner["south"], corner["north"], initial)
    assert not result.refused, result.reason
    metres, degrees = _error(result.transform, truth)
    assert metres <= 0.02 and degrees <= 0.1, (metres, degrees)
    assert min(result.constraint.values()) > MIN_CONSTRAINT  # every direction held


@pytest.mark.slow
def test_register_refuses_a_wall_alone_and_two_unrelated_places() -> None:
    base = load_scene("two_sensors")
    wall = base.model_copy(
        update={"static": [s for s in base.static if getattr(s, "name", "") == "shop_front"]}
    )
    statics = {s.id: learn_static(sensor_clouds(wall, 1, 3.0, s.id)).points for s in wall.sensors}
    slide = register(statics["south"], statics["north"])
    assert slide.refused and "does not pin down" in (slide.reason or "")
    # the second sensor 120 m away, among other buildings: nothing in common with the first
    elsewhere = [
        s.model_copy(
            update={
                "center_m": (s.center_m[0] + 7, s.center_m[1] - 125, s.center_m[2] / 2),
                "size_m": (s.size_m[0] * 0.37, s.size_m[1] * 1.6, s.size_m[2] / 2),
                "yaw_deg": 33.0,
            }
        )
        for s in base.static
        if isinstance(s, StaticBox)
    ][:3]
    south = base.sensors[1].model_copy(update={"position_m": (9.0, -120.0, 4.1)})
    apart = base.model_copy(
        update={"sensors": [base.sensors[0], south], "static": [*base.static, *elsewhere]}
    )
    statics = {s.id: learn_static(sensor_clouds(apart, 1, 3.0, s.id)).points for s in apart.sensors}
    unrelated = register(statics["south"], statics["north"])
    assert unrelated.refused and unrelated.reason


# --- the commands and the site file ------------------------------------------------------------------


@pytest.mark.slow
def test_survey_and_register_write_the_site_file_and_keep_the_rest(
    processes: Processes, tmp_path: Path
) -> None:
    captures = {}
    for sensor in ("north", "south"):
        captures[sensor] = tmp_path / f"{sensor}.pcap"
        sim = processes.python(
            "-m",
            "arcas",
            "sim",
            "two_sensors",
            "--sensor",
            sensor,
            "--out",
            str(captures[sensor]),
            "--duration",
            "3",
        )
        assert sim.wait(120) == 0
    site = tmp_path / "site.yaml"
    site.write_text(
        "# our corner\nsite: corner\norigin: {latitude_deg: 48.1, longitude_deg: 11.5, bearing_deg: 90.0}\n"
        "sensors:\n  - id: north  # on the lamp post\n    model: VLP-16\n    source: udp://0.0.0.0:2368\n"
        "    pose: {x_m: 1.5, y_m: -2.0, yaw_deg: 10.0}\nzones: []\ngateway: {port: 7801}\n"
    )
    out = processes.python(
        "-m", "arcas", "survey", str(captures["north"]), "--sensor", "north", "--out", str(site), "--json"
    )
    stdout, _ = out.communicate(timeout=120)
    assert out.returncode == 0, stdout
    surveyed = _json_line(stdout)
    assert set(surveyed) >= {"height_m", "roll_deg", "pitch_deg", "ground_inliers", "residual_m", "refused"}
    assert surveyed["height_m"] == pytest.approx(3.6, abs=0.02)
    north = sitefile.load(site).sensor("north").pose
    assert (north.x_m, north.y_m, north.yaw_deg) == (1.5, -2.0, 10.0)  # not what a survey computes: kept
    assert north.z_m == pytest.approx(3.6, abs=0.02)
    text = site.read_text()
    assert "# our corner" in text and "# on the lamp post" in text and "port: 7801" in text

    reg = processes.python(
        "-m", "arcas", "register", "--sensor", f"north={captures['north']}",
        "--sensor", f"south={captures['south']}", "--out", str(site), "--json",
    )  # fmt: skip
    stdout, _ = reg.communicate(timeout=300)
    assert reg.returncode == 0, stdout
    report = _json_line(stdout)
    south = report["sensors"]["south"]
    assert set(south) >= {"position_m", "yaw_deg", "roll_deg", "pitch_deg", "fitness", "rmse_m"}
    assert report["refused"] is False
    # south in the site frame: north's pose in the file composed with the registration, against the truth
    scene = load_scene("two_sensors")
    spec_n, spec_s = scene.sensors
    north_pose = sitefile.load(site).sensor("north").pose
    a = np.eye(4)
    a[:3, :3] = Rotation.from_quat(north_pose.as_pose().orientation_xyzw).as_matrix()
    a[:3, 3] = (north_pose.x_m, north_pose.y_m, north_pose.z_m)
    truth_rel = np.linalg.inv(_pose(spec_n)) @ _pose(spec_s)
    found = sitefile.load(site).sensor("south").pose
    b = np.eye(4)
    b[:3, :3] = Rotation.from_quat(found.as_pose().orientation_xyzw).as_matrix()
    b[:3, 3] = (found.x_m, found.y_m, found.z_m)
    metres, degrees = _error(np.linalg.inv(a) @ b, truth_rel)
    assert metres <= 0.02 and degrees <= 0.1
    assert sitefile.load(site).sensor("south").source == "udp://0.0.0.0:2369"  # its own port
    assert "# on the lamp post" in site.read_text()


def _json_line(output: str) -> dict:
    """The command's JSON document among its lines (its notes go to stderr, merged here)."""
    return json.loads(next(line for line in output.splitlines() if line.startswith("{")))


def _pose(spec: object) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = spec.rotation()  # type: ignore[attr-defined]
    m[:3, 3] = spec.position_m  # type: ignore[attr-defined]
    return m


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("sensors: []\n", "sensors"),
        ("sensors: [{id: a, source: 'udp://:2368'}, {id: a, source: 'udp://:2369'}]\n", "unique"),
        ("sensors: [{id: a, source: 'udp://:2368'}]\ngateway: {porto: 1}\n", "porto"),
        ("sensors: [{id: a/b, source: 'udp://:2368'}]\n", "sensor id"),
        ("sensors: [{id: a, source: 'udp://:2368', pose: {roll_deg: 200}}]\n", "roll_deg"),
        ("sensors: [\n", "not YAML"),
        (
            "sensors: [{id: a, source: 'udp://:2368'}]\n"
            "lanes: [{group: tram, centre_m: [[0, 0], [1, 0]], speed_mps: 5}]\n",
            "lanes",
        ),
    ],
)
def test_a_bad_site_file_says_what_is_wrong(tmp_path: Path, text: str, says: str) -> None:
    path = tmp_path / "site.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=says):
        sitefile.load(path)


def test_the_site_file_lanes_reach_the_paths_service(tmp_path: Path) -> None:
    from arcas.launcher import build_parser, child_commands
    from services.paths.core import load_site_lanes

    path = tmp_path / "site.yaml"
    path.write_text(
        "site: corner\nsensors: [{id: a, source: 'udp://127.0.0.1:2368'}]\n"
        "lanes:\n  - {group: vehicle, centre_m: [[-20, -1.75], [20, -1.75]], width_m: 0.8, speed_mps: 11}\n"
    )
    assert len(sitefile.load(path).lanes) == 1
    args = build_parser().parse_args(["--site-file", str(path), "--state-dir", str(tmp_path / "state")])
    env = next(env for name, _, env in child_commands(args, tmp_path / "state") if name == "paths")
    assert env["ARCAS_PATHS__SITE_PATHS_FILE"] == str(path)
    (lane,) = load_site_lanes(path)  # the service reads the lanes alone from the whole site file
    assert lane.group == "vehicle" and lane.source == "site_file" and len(lane.centre_m) == 41


def test_a_site_pose_is_the_rotation_the_simulator_mounts_a_sensor_with() -> None:
    spec = load_scene("two_sensors").sensors[1]
    pose = sitefile.SensorPose(
        x_m=spec.position_m[0], y_m=spec.position_m[1], z_m=spec.position_m[2],
        roll_deg=spec.roll_deg, pitch_deg=spec.pitch_deg, yaw_deg=spec.yaw_deg,
    ).as_pose()  # fmt: skip
    assert np.allclose(Rotation.from_quat(pose.orientation_xyzw).as_matrix(), spec.rotation(), atol=1e-12)
    back = sitefile.SensorPose.from_matrix(spec.rotation(), spec.position_m)
    assert (back.roll_deg, back.pitch_deg, back.yaw_deg) == pytest.approx(
        (spec.roll_deg, spec.pitch_deg, spec.yaw_deg)
    )


def test_the_shipped_two_sensor_site_is_valid_and_wires_a_simulator_per_sensor(tmp_path: Path) -> None:
    from arcas.launcher import build_parser, child_commands

    site = REPO / "config" / "sites" / "two_sensors.yaml"
    args = build_parser().parse_args(["--site-file", str(site), "--state-dir", str(tmp_path)])
    commands = {name: (argv, env) for name, argv, env in child_commands(args, tmp_path)}
    sensors = json.loads(commands["lidar_ingest"][1]["ARCAS_LIDAR_INGEST__SENSORS"])
    assert [s["id"] for s in sensors] == ["north", "south"] and all(
        s["source"].startswith("udp://127.0.0.1:") for s in sensors
    )
    sims = [argv for name, (argv, _) in commands.items() if name.startswith("simulator")]
    assert len(sims) == 2
    ports = sorted(argv[argv.index("--udp") + 1] for argv in sims)
    assert ports == sorted(s["source"].removeprefix("udp://") for s in sensors)
    epochs = {argv[argv.index("--epoch") + 1] for argv in sims}
    assert len(epochs) == 1  # one world: both play the same trials from the same time
    assert "--headsets" in commands["simulator"][0] and "--headsets" not in commands["simulator-2"][0]
    assert commands["tcp_gateway"][1]["ARCAS_TCP_GATEWAY__MAX_DATA_AGE_S"] == "0.4"


def test_up_can_start_a_detector_per_sensor(tmp_path: Path) -> None:
    """``--detector-per-sensor``: instance k takes sensor k's clouds, its metrics on a port of its own."""
    from arcas.launcher import build_parser, child_commands

    site = REPO / "config" / "sites" / "two_sensors.yaml"
    argv = ["--site-file", str(site), "--state-dir", str(tmp_path), "--metrics", "9300"]
    one = {name: cmd for name, cmd, _ in child_commands(build_parser().parse_args(argv), tmp_path)}
    assert [n for n in one if n.startswith("detector")] == ["detector"] and "--sensors" not in one["detector"]
    each = {
        name: cmd
        for name, cmd, _ in child_commands(
            build_parser().parse_args([*argv, "--detector-per-sensor"]), tmp_path
        )
    }
    detectors = {n: c for n, c in each.items() if n.startswith("detector")}
    assert list(detectors) == ["detector", "detector-1"]
    assert [json.loads(c[c.index("--sensors") + 1]) for c in detectors.values()] == [["north"], ["south"]]
    assert [c[c.index("--instance") + 1] for c in detectors.values()] == ["0", "1"]
    ports = [c[c.index("--metrics.port") + 1] for c in each.values() if "--metrics.port" in c]
    assert len(ports) == len(set(ports))  # every service and both detectors on ports of their own


@pytest.mark.slow
@pytest.mark.parametrize("per_sensor", [False, True], ids=["one detector", "a detector per sensor"])
def test_up_with_the_two_sensor_site_tracks_what_both_sensors_see(
    processes: Processes, tmp_path: Path, per_sensor: bool
) -> None:
    from shared.bus import BusSettings, Inbox, open_bus
    from shared.schemas import TrackList, decode
    from shared.topics import Topics

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    site = REPO / "config" / "sites" / "two_sensors.yaml"
    launcher = processes.python(
        "-m", "arcas", "up", "--site-file", str(site), "--listen", endpoint, "--state-dir", str(tmp_path),
        "--gateway-port", str(free_port()), "--web-port", str(free_port()), "--no-foxglove",
        "--view", "lines", *(["--detector-per-sensor"] if per_sensor else []),
    )  # fmt: skip
    inbox = Inbox()
    with open_bus(BusSettings(site="corner", connect=[endpoint])) as bus:
        if per_sensor:  # two detector instances, alive
            alive = Topics("corner").alive("detector", "*")
            assert wait_until(lambda: len(bus.alive_keys(alive, 1.0)) == 2, 60.0)
        bus.subscribe(Topics("corner").tracks(), inbox, depth=256)
        fused: list[TrackList] = []

        def both() -> bool:
            while (sample := inbox.get(0.05)) is not None:
                tracks = decode(sample.payload, TrackList)
                if set(tracks.sensors) == {"north", "south"} or tracks.sensors in (["north"], ["south"]):
                    fused.append(tracks)
            sensors = {s for t in fused for s in t.sensors}
            confirmed = [t for t in fused[-50:] for tr in t.tracks if tr.state == "confirmed"]
            return sensors == {"north", "south"} and len(confirmed) > 10

        assert wait_until(both, 90.0, 0.2), {s for t in fused for s in t.sensors}
    launcher.send_signal(signal.SIGINT)
    assert launcher.wait(30) == 0
    # both sensors' revolutions went into one tracker: its lists name either, and their tracks continue
    ids = [{tr.track_id for tr in t.tracks if tr.state == "confirmed"} for t in fused[-100:]]
    north_lists = [i for t, i in zip(fused[-100:], ids, strict=True) if t.sensors == ["north"]]
    south_lists = [i for t, i in zip(fused[-100:], ids, strict=True) if t.sensors == ["south"]]
    assert north_lists and south_lists
    assert set().union(*north_lists) & set().union(*south_lists)  # the same tracks, updated by both


def test_the_agreement_pairs_detections_by_their_own_times_and_moves_one_by_the_walkers_velocity() -> None:
    from arcas.site.agreement import measure

    walk = np.array([1.2, 0.0])
    north = [(10.0 + 0.1 * k, np.array([0.12 * k, 0.0])) for k in range(10)]  # exactly on the walk
    # south sees it 30 ms later each time, 4 cm to the side; one detection 2 s away pairs with nothing
    south = [(t + 0.03, p + walk * 0.03 + [0.0, 0.04]) for t, p in north] + [(30.0, np.zeros(2))]
    tracks = [(t, [("pedestrian", "confirmed", p, walk)]) for t, p in north]  # one walker, one track
    result = measure({"north": north, "south": south}, tracks)
    assert result["pairs"] == 10
    assert result["agreement_p50_m"] == pytest.approx(0.04, abs=1e-6)  # the motion taken out, the offset left
    assert result["pairs_on_one_track"] == 10 and result["pairs_on_two_tracks_or_more"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_both_sensors_place_the_walker_within_5_cm_of_each_other(seed: int) -> None:
    from arcas.site.agreement import offline

    # the shipped corner at its true poses, shaped walker, mixed pixels: each sensor sees the near half
    # of the body from its own side, so a centre taken from what returned would put the two apart
    result = offline("two_sensors", seed, 20.0)
    assert result["pairs"] >= 80
    assert result["agreement_p50_m"] <= 0.05 and result["agreement_p90_m"] <= 0.12, result
