"""The foxglove service: its core's Foxglove messages decoded with their own schemas, and the service on a
real bus seen through a client of Foxglove's WebSocket protocol."""

from __future__ import annotations

import math
import time

import jsonschema
import numpy as np
import pytest

from services.foxglove import core
from services.hazards.core import HazardConfig, HazardStage
from shared.alignment import RigidTransform
from shared.bus import BusSettings, open_bus
from shared.schemas import (
    POINT_DTYPE,
    REGISTRY,
    FrameTransform,
    HeadsetPose,
    PointCloud,
    Pose,
    SiteHazards,
    TrackList,
    hazard_list,
)
from shared.topics import Topics
from tests.conftest import free_port, wait_until
from tests.foxglove_ws import FoxgloveClient, decoder_of
from tests.test_gateway import calibrated, tracks_at
from tests.test_hazards_stage import walking


def decoded(message: object) -> dict:
    """A Foxglove message as the app reads it: encoded, then decoded with the schema it declares."""
    schema = type(message).get_schema()  # type: ignore[attr-defined]
    import base64

    decode = decoder_of(
        {"encoding": "protobuf", "schemaName": schema.name, "schema": base64.b64encode(schema.data).decode()}
    )
    return decode(message.encode())  # type: ignore[attr-defined]


def cloud(n: int, sensor: str = "s1", pose: Pose | None = None, stamp: float = 1000.0) -> PointCloud:
    points = np.zeros(n, POINT_DTYPE)
    points["x"] = np.arange(n, dtype=np.float32) * 0.01
    points["y"] = -points["x"]
    points["z"] = 0.5
    points["intensity"] = np.arange(n) % 256
    points["ring"] = np.arange(n) % 16
    return PointCloud(
        stamp_s=stamp,
        frame_id=sensor,
        sensor_id=sensor,
        model="VLP-16",
        return_mode="strongest",
        scan_index=1,
        end_stamp_s=stamp + 0.1,
        points=points,
        sensor_pose=pose or Pose(),
        coverage=1.0,
        complete=True,
        packets=75,
    )


def apply_foxglove(tf: dict, point: np.ndarray) -> np.ndarray:
    """A Foxglove FrameTransform applied as the app does: the child's point in the parent frame."""
    t, q = tf.get("translation", {}), tf.get("rotation", {})
    transform = RigidTransform.from_quaternion(
        tuple(q.get(k, 0.0) for k in "xyzw"), tuple(t.get(k, 0.0) for k in "xyz")
    )
    return transform.apply(point[None])[0]


# ---- the pure core --------------------------------------------------------------------------------


@pytest.mark.parametrize(("n", "limit"), [(28_000, 30_000), (28_000, 10_000), (100, 7)])
def test_a_cloud_is_decimated_evenly_and_keeps_xyz_intensity_ring(n: int, limit: int) -> None:
    message = decoded(core.point_cloud(cloud(n), limit))
    assert message["frame_id"] == "lidar/s1" and message["point_stride"] == 14
    data = np.frombuffer(__import__("base64").b64decode(message["data"]), core.CLOUD_DTYPE)
    step = math.ceil(n / limit)
    assert len(data) <= limit and len(data) == len(range(0, n, step))
    source = cloud(n).points[::step]
    for name in ("x", "y", "z", "intensity", "ring"):
        assert np.array_equal(data[name], source[name])
    assert [f["name"] for f in message["fields"]] == ["x", "y", "z", "intensity", "ring"]


def test_a_cloud_topic_names_its_sensor_and_no_other_topic_does() -> None:
    assert core.sensor_of_cloud_topic(core.cloud_topic("vlp16")) == "vlp16"
    for topic in ("/arcas/demo/tracks", "/arcas/demo/lidar/vlp16/cloud", "/arcas/scene", "/tf"):
        assert core.sensor_of_cloud_topic(topic) is None


def test_the_headset_frame_hangs_under_the_site_by_the_inverse_of_the_calibration() -> None:
    scene = core.BusScene()
    site_to_headset = RigidTransform.from_yaw(1.1, (3.0, -2.0, 0.4))
    tf = scene.on_transform(calibrated("w1", site_to_headset))
    assert tf is not None
    [frame] = decoded(tf)["transforms"]
    assert (frame["parent_frame_id"], frame["child_frame_id"]) == ("site", "headset/w1")
    p_site = np.array([5.0, 1.0, 1.6])
    p_headset = site_to_headset.apply(p_site[None])[0]
    assert np.allclose(apply_foxglove(frame, p_headset), p_site, atol=1e-9)


def test_an_uncalibrated_member_hangs_under_its_group_and_a_sensor_under_the_site() -> None:
    scene = core.BusScene()
    member_to_group = RigidTransform.from_yaw(-0.4, (1.0, 2.0, 0.0))
    x, y, z, w = member_to_group.quaternion_xyzw()
    group_tf = FrameTransform(
        stamp_s=1.0,
        frame_id="g1",
        headset_id="w2",
        source_frame="w2",
        group_id="g1",
        status="calibrated",
        rotation_xyzw=(x, y, z, w),
        translation_m=member_to_group.translation_tuple(),
    )
    [frame] = decoded(scene.on_transform(group_tf))["transforms"]
    assert (frame["parent_frame_id"], frame["child_frame_id"]) == ("group/g1", "headset/w2")
    p = np.array([0.5, -1.0, 1.7])
    assert np.allclose(apply_foxglove(frame, p), member_to_group.apply(p[None])[0], atol=1e-9)
    sensor_pose = Pose(position_m=(0.0, 0.0, 2.1), orientation_xyzw=(0.0, 0.0, math.sin(0.2), math.cos(0.2)))
    [frame] = decoded(scene.on_sensor_pose("s1", sensor_pose, 1.0))["transforms"]
    assert (frame["parent_frame_id"], frame["child_frame_id"]) == ("site", "lidar/s1")
    assert scene.on_sensor_pose("s1", sensor_pose, 2.0) is None  # unchanged: nothing new to say
    everything = decoded(scene.transforms(3.0))["transforms"]
    assert {f["child_frame_id"] for f in everything} == {"lidar/s1", "headset/w2"}


def _scene() -> tuple[core.BusScene, TrackList, SiteHazards]:
    stage, scene = HazardStage(HazardConfig(sustain_hits=1)), core.BusScene()  # one update's risk
    now = time.time()
    walking(stage, "w1", now, (0.0, 0.0), (1.0, 0.0))
    transform = calibrated("w1", RigidTransform.identity(), ego=1)
    stage.on_transform(transform)
    scene.on_transform(transform)
    for pose in [stage_pose for stage_pose in _poses("w1", now)]:
        scene.on_pose(pose)
    tracks = tracks_at(now, [(1, (0.0, 0.0, 0.9), (1.0, 0.0, 0.0)), (2, (6.0, 0.5, 0.9), (-2.0, 0.0, 0.0))])
    tracks.tracks[0].state = "coasting"
    hazards = stage.update(tracks, now)
    assert hazards is not None
    scene.on_hazards(hazards)
    return scene, tracks, hazards


def _poses(headset: str, now: float) -> list[HeadsetPose]:
    from tests.test_hazards_stage import pose

    return [pose(headset, now - 0.1 + 0.01 * k, (0.01 * k - 0.1, 0.0, 1.6)) for k in range(11)]


def test_the_scene_has_a_box_per_track_the_headset_with_its_cone_and_a_line_per_hazard() -> None:
    scene, tracks, hazards = _scene()
    update = decoded(scene.scene(tracks, tracks.stamp_s))
    assert update["deletions"][0]["type"] == "ALL"
    entities = {e["id"]: e for e in update["entities"]}
    assert {i for i in entities if i.startswith("track/")} == {"track/1", "track/2"}
    confirmed, coasting = entities["track/2"], entities["track/1"]
    assert confirmed["cubes"][0]["color"]["a"] > coasting["cubes"][0]["color"]["a"]  # coasting dimmed
    assert confirmed["texts"][0]["text"] == "#2 cyclist 2.0 m/s"
    arrow = confirmed["arrows"][0]["pose"]["orientation"]
    assert 2 * math.atan2(arrow["z"], arrow["w"]) == pytest.approx(math.pi)  # moving -x
    headset = entities["headset/w1"]
    assert headset["frame_id"] == "headset/w1" and "calibrated" in headset["texts"][0]["text"]
    cone = headset["lines"][0]["points"]
    edge = cone[1]
    assert math.degrees(math.atan2(edge.get("y", 0.0), edge["x"])) == pytest.approx(106.0 / 2)
    assert cone[0] == cone[-1] == {}  # starts and ends at the eye (all zero: protobuf leaves them out)
    [item] = hazard_list(hazards, "w1").items
    line = entities[f"hazard/w1/lidar/{item.id}"]
    end = line["lines"][0]["points"][1]
    assert np.allclose([end.get(k, 0.0) for k in "xyz"], item.p)
    assert item.risk in line["texts"][0]["text"] and "TTC" in line["texts"][0]["text"]


def test_without_tracks_the_scene_keeps_the_headsets_and_deletes_nothing() -> None:
    scene, _, _ = _scene()
    update = decoded(scene.scene(None, time.time()))
    assert "deletions" not in update and not any(e["id"].startswith("track/") for e in update["entities"])
    assert any(e["id"] == "headset/w1" for e in update["entities"])


@pytest.mark.parametrize("key", [k for k in REGISTRY])
def test_every_message_schema_is_a_json_schema(key: tuple[str, int]) -> None:
    jsonschema.Draft202012Validator.check_schema(core.json_schema(REGISTRY[key]))


def test_the_json_of_a_message_follows_its_schema_with_small_arrays_listed_and_nan_as_null() -> None:
    _, tracks, hazards = _scene()
    for message in (tracks, hazards, hazard_list(hazards, "w1")):
        body = core.as_json(message)
        jsonschema.validate(body, core.json_schema(type(message)))
    body = core.as_json(hazards)
    assert isinstance(body["items"], list) and body["items"][0]["target"] in (0, 1)
    assert body["items"][0]["ttc_other_s"] is None  # NaN on the wire: JSON's null
    big = core.as_json(cloud(1000))
    assert big["points"] == {
        "dtype": str(POINT_DTYPE),
        "shape": [1000],
        "nbytes": 1000 * POINT_DTYPE.itemsize,
    }


# ---- the service on a bus, through Foxglove's protocol --------------------------------------------


class Site:
    """A foxglove service process on a loopback router, and a publisher of one scene."""

    def __init__(self, processes, router_endpoint: str, site: str = "fx") -> None:
        self.port, self.topics = free_port(), Topics(site)
        processes.python(
            "-m", "services.foxglove", "--bus.site", site, "--bus.connect", router_endpoint,
            "--port", str(self.port), "--message-backlog", "8",
        )  # fmt: skip
        self.settings = BusSettings(site=site, connect=[router_endpoint])
        self.scene, self.tracks, self.hazards = _scene()
        self.tracks.sensors = ["s1"]
        self.pose = _poses("w1", time.time())[-1]
        self.clouds_put: list[float] = []

    def serve(self, bus) -> None:
        """Answer for the latest cloud as lidar_ingest does (the view pulls clouds)."""
        self.latest: bytes | None = None
        bus.serve_latest(self.topics.lidar_latest("s1"), lambda: self.latest, PointCloud)

    def counters(self, bus) -> dict:
        return bus.get_json(self.topics.status("foxglove", "*"), 2.0)[0][1]["counters"]

    def play(self, bus, seconds: float, clouds: bool = True) -> None:
        t = self.topics
        end = time.time() + seconds
        while time.time() < end:
            now = time.time()
            bus.publisher(t.headset_pose("w1"), HeadsetPose).put(
                self.pose.model_copy(update={"stamp_s": now})
            )
            bus.publisher(t.headset_transform("w1"), FrameTransform).put(
                calibrated("w1", RigidTransform.identity(), ego=1)
            )
            bus.publisher(t.tracks(), TrackList).put(self.tracks.model_copy(update={"stamp_s": now}))
            bus.publisher(t.hazards(), SiteHazards).put(self.hazards)
            if clouds:
                self.latest = bus.publisher(t.lidar_cloud("s1"), PointCloud).put_encoded(
                    cloud(28_000, stamp=now)
                )
                self.clouds_put.append(now)
            time.sleep(0.1)

    def advertised(self, bus, viewer: FoxgloveClient, topics: set[str]) -> None:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not topics <= set(viewer.topics()):
            self.play(bus, 0.3)
            viewer.pump(0.1)
        assert topics <= set(viewer.topics()), sorted(viewer.topics())


def test_the_service_serves_the_scene_tf_stats_and_every_message_as_json(processes, router_endpoint) -> None:
    site = Site(processes, router_endpoint)
    wanted = {
        "/arcas/scene", "/tf", "/arcas/stats", "/arcas/fx/tracks", "/arcas/fx/hazards",
        "/arcas/fx/headsets/w1/pose", "/arcas/fx/headsets/w1/transform", "/arcas/fx/headsets/w1/hazards",
    }  # fmt: skip
    with open_bus(site.settings) as bus:
        assert wait_until(lambda: bool(bus.alive_keys(site.topics.alive("foxglove", "*"), 1.0)), 20.0)
        site.serve(bus)
        with FoxgloveClient(f"ws://127.0.0.1:{site.port}") as viewer:
            site.advertised(bus, viewer, wanted | {"/arcas/s1/cloud"})
            channels = viewer.topics()
            assert channels["/arcas/scene"]["schemaName"] == "foxglove.SceneUpdate"
            assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
            assert channels["/arcas/s1/cloud"]["schemaName"] == "foxglove.PointCloud"
            assert channels["/arcas/fx/tracks"]["schemaName"] == "arcas.perception.TrackList"
            assert channels["/arcas/fx/tracks"]["encoding"] == "json"
            viewer.subscribe(sorted(wanted))
            site.play(bus, 2.0, clouds=False)
            viewer.pump(0.5)
            got = viewer.received
            assert wanted <= set(got), sorted(got)
            # the last whole scene (a track list's: it deletes what came before; an update on a pose or
            # hazards alone adds to it and may come last)
            last_scene = [m for _, m in got["/arcas/scene"] if m.get("deletions")][-1]
            assert {e["id"] for e in last_scene["entities"]} >= {"track/1", "track/2", "headset/w1"}
            assert [t["track_id"] for t in got["/arcas/fx/tracks"][-1][1]["tracks"]] == [1, 2]
            assert got["/arcas/stats"][-1][1]["tracks"] == 2
            assert got["/arcas/fx/headsets/w1/hazards"][-1][1]["items"][0]["risk"] in ("medium", "high")
            assert any(t["child_frame_id"] == "headset/w1" for _, m in got["/tf"] for t in m["transforms"])
        assert site.counters(bus).get("clouds_received", 0) == 0  # nobody showed the cloud: never taken


def core_stamp(t: float) -> str:
    """A stamp as the protobuf decoder writes a Timestamp (RFC 3339, nanoseconds)."""
    from google.protobuf.timestamp_pb2 import Timestamp

    stamp = Timestamp()
    ts = core.stamp(t)
    stamp.seconds, stamp.nanos = ts.sec, ts.nsec
    return stamp.ToJsonString()


def test_clouds_are_taken_only_while_shown_and_a_slow_viewer_gets_the_newest(
    processes, router_endpoint
) -> None:
    site = Site(processes, router_endpoint)
    with open_bus(site.settings) as bus:
        assert wait_until(lambda: bool(bus.alive_keys(site.topics.alive("foxglove", "*"), 1.0)), 20.0)
        site.serve(bus)
        with FoxgloveClient(f"ws://127.0.0.1:{site.port}", rcvbuf=64 * 1024) as viewer:
            site.advertised(bus, viewer, {"/arcas/s1/cloud"})
            assert site.counters(bus).get("clouds_received", 0) == 0
            viewer.subscribe(["/arcas/s1/cloud"])
            site.play(bus, 1.0)
            viewer.pump(1.0)
            shown = viewer.received["/arcas/s1/cloud"]
            data = __import__("base64").b64decode(shown[-1][1]["data"])
            assert len(data) == 28_000 * core.CLOUD_DTYPE.itemsize  # every point, under the 30k default
            # The viewer reads nothing for 5 s while 50 clouds (21 MB) pass, then catches up.
            start, taken_before = time.time(), site.counters(bus)["clouds_received"]
            site.play(bus, 5.0)
            published = [t for t in site.clouds_put if t >= start]
            viewer.pump(3.0)
            taken = site.counters(bus)["clouds_received"] - taken_before
            assert taken >= 0.9 * len(published)  # the service kept taking them: nothing waited on the viewer
            during = [t for t, _ in viewer.received["/arcas/s1/cloud"] if t / 1e9 >= start]
            assert len(during) <= 0.6 * len(published), (len(during), len(published))  # dropped, not queued
            assert during[-1] / 1e9 >= published[-1] - 0.3  # and the last it got is the newest
            assert viewer.received["/arcas/s1/cloud"][-1][1]["timestamp"] == core_stamp(published[-1])
            viewer.unsubscribe_all()
            viewer.pump(1.0)
            stopped = site.counters(bus)["clouds_received"]
            site.play(bus, 1.5)
            assert site.counters(bus)["clouds_received"] == stopped  # unsubscribed: the bus is left alone


def test_off_loopback_the_view_needs_tls_and_serves_wss_with_the_sites_certificate(
    processes, router_endpoint, tmp_path
) -> None:
    import ssl

    from websockets.sync.client import connect

    from arcas.certs import init
    from services.foxglove.settings import FoxgloveSettings
    from tests.foxglove_ws import SUBPROTOCOL

    with pytest.raises(ValueError, match="not loopback"):
        FoxgloveSettings(host="0.0.0.0")
    files = init(tmp_path / "certs", ["localhost"])
    port = free_port()
    processes.python(
        "-m", "services.foxglove", "--bus.site", "fxs", "--bus.connect", router_endpoint,
        "--port", str(port),
        "--tls-cert", str(files["viewer"]), "--tls-key", str(files["viewer"].with_suffix(".key")),
    )  # fmt: skip
    context = ssl.create_default_context(cafile=str(files["ca"]))

    def hello() -> dict:
        with connect(
            f"wss://localhost:{port}", subprotocols=[SUBPROTOCOL], ssl=context, open_timeout=2
        ) as ws:
            return __import__("json").loads(ws.recv(timeout=5))

    assert wait_until(lambda: _answers(hello), 20.0, 0.3)
    assert hello()["op"] == "serverInfo"


def _answers(fn) -> bool:
    try:
        fn()
        return True
    except OSError:
        return False


def test_the_shipped_layout_is_the_one_the_code_builds_and_names_the_channels_served() -> None:
    import json

    from services.foxglove.layout import layout
    from tests.conftest import REPO

    shipped = (REPO / "docs" / "foxglove-layout.json").read_text()
    assert (
        shipped == layout().to_json() + "\n"
    )  # python -m services.foxglove.layout > docs/foxglove-layout.json
    text = json.dumps(json.loads(shipped))
    for topic in ("/arcas/scene", "/arcas/vlp16/cloud", "/arcas/stats.tracks", "/arcas/demo/tracks"):
        assert topic in text
