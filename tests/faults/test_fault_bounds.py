"""Every table keyed by an id from the bus is bounded: a flood of fake ids is counted, not kept."""

from __future__ import annotations

import json
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from evaluation.calibration import _pose, _track
from services.calibration.core import CalibrationConfig, CalibrationCore
from services.calibration.store import TransformStore
from services.multi_headset_sync.core import MultiHeadsetCore
from shared.bus import BusSettings, open_bus
from shared.errors import ConfigError, SchemaError
from shared.schemas import POINT_DTYPE, GroupCommand, PointCloud, TrackList, decode, encode
from shared.topics import Topics
from tests.conftest import Processes, service_argv, wait_until


def test_a_thousand_fake_headsets_are_refused_past_the_calibration_cap() -> None:
    core = CalibrationCore(CalibrationConfig(max_headsets=64))
    for k in range(1000):
        core.on_pose(_pose(f"fake{k}", 100.0 + k * 1e-3, np.zeros(3), 0.0))
    assert len(core.headsets) == 64 and len(core.snapshot(101.0)) == 64
    assert core.counters["headsets_refused"] == 936


def test_silent_headsets_leave_the_table_and_make_room() -> None:
    core = CalibrationCore(CalibrationConfig(max_headsets=2, forget_after_s=60.0))
    core.on_pose(_pose("a", 0.0, np.zeros(3), 0.0))
    core.on_pose(_pose("b", 1.0, np.zeros(3), 0.0))
    core.on_pose(_pose("c", 30.0, np.zeros(3), 0.0))
    assert "c" not in core.headsets  # a and b still count
    core.on_pose(_pose("b", 70.0, np.zeros(3), 0.0))
    core.on_pose(_pose("c", 70.5, np.zeros(3), 0.0))  # a has been silent 70 s: forgotten
    assert set(core.headsets) == {"b", "c"} and core.counters["headsets_forgotten"] == 1


def test_calibration_ignores_track_lists_stamped_far_from_the_poses() -> None:
    core = CalibrationCore(CalibrationConfig())
    core.on_pose(_pose("hs1", 5000.0, np.zeros(3), 0.0))
    tracks = TrackList(stamp_s=5000.0 - 1750.0, frame_id="site", tracks=[_track(1, np.zeros(3), 1.7)])
    assert core.on_tracks(tracks) == []
    assert core.counters["stale_tracks"] == 1 and core.track_history == {}


def test_forged_group_joins_stop_at_the_group_cap() -> None:
    core = MultiHeadsetCore()
    for k in range(1000):
        core.on_command(
            GroupCommand(stamp_s=1.0, frame_id=f"g{k}", group_id=f"g{k}", headset_id=f"h{k}", action="join")
        )
        core.on_command(
            GroupCommand(stamp_s=1.0, frame_id="g0", group_id="g0", headset_id=f"m{k}", action="join")
        )
    assert len(core.groups) == core.config.max_groups
    assert len(core.groups["g0"].members) == core.config.max_members
    assert core.counters["commands_refused"] == 2000 - core.config.max_groups - (core.config.max_members - 1)


@pytest.mark.parametrize("bad", ["../../etc", "*", "a/b", ""])
def test_an_id_that_is_not_a_key_chunk_is_refused_at_decoding(bad: str) -> None:
    raw = msgpack.unpackb(encode(_cloud("ok")), raw=False)
    raw["sensor_id"] = bad
    with pytest.raises(SchemaError) as err:
        decode(msgpack.packb(raw, use_bin_type=True), PointCloud)
    assert err.value.reason == "invalid_fields"


def test_the_transform_store_refuses_a_pattern_for_a_headset_id(tmp_path: Path) -> None:
    outside = tmp_path / "keep__s1.json"
    outside.write_text("{}")
    store = TransformStore(tmp_path / "store")
    for bad in ("*", "../keep", "[k]eep"):
        with pytest.raises(ConfigError):
            store.forget(bad)
    assert outside.exists()


def _cloud(sensor: str, stamp: float = 1.0) -> PointCloud:
    points = np.zeros(64, POINT_DTYPE)
    points["x"], points["ring"] = np.linspace(5, 6, 64), np.arange(64) % 16
    return PointCloud(
        stamp_s=stamp,
        frame_id=sensor,
        sensor_id=sensor,
        model="VLP-16",
        return_mode="strongest",
        scan_index=0,
        end_stamp_s=stamp + 0.1,
        points=points,
        coverage=1.0,
        complete=True,
        packets=1,
    )


def test_the_detector_keeps_a_background_for_at_most_max_sensors_and_checks_the_key(
    processes: Processes, router_endpoint: str
) -> None:
    settings = BusSettings(site="test", connect=[router_endpoint])
    topics = Topics("test")
    proc = processes.python(*service_argv("detector", router_endpoint, instance="d1"), "--max-sensors", "2")
    with open_bus(settings) as bus:
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("detector", "d1"), 1.0)), 30.0), (
            proc.poll()
        )
        for k in range(6):
            bus.session.put(topics.lidar_cloud(f"s{k}"), encode(_cloud(f"s{k}", time.time())))
            time.sleep(0.05)
        bus.session.put(topics.lidar_cloud("s0"), encode(_cloud("s1", time.time())))  # the key says s0

        def rejected() -> dict:
            replies = bus.get_json(topics.status("detector", "d1"), 2.0)
            return replies[0][1]["rejected"] if replies else {}

        assert wait_until(lambda: rejected().get("too_many_sensors") == 4, 10.0), json.dumps(rejected())
        assert rejected().get("sensor_id_mismatch") == 1
        background = bus.get_json(topics.status("detector", "d1"), 2.0)[0][1]["state"]["background"]
        assert set(background) == {"s0", "s1"}


BAD_IDS = ["../x", "/etc/passwd", "..", ".hidden", "a\x00b", "a" * 65, "*", "$x", "a?", "#", "a\n", "a b", ""]


@pytest.mark.parametrize("bad", BAD_IDS)
def test_one_id_pattern_refuses_every_path_trick_in_settings_messages_and_frames(bad: str) -> None:
    from services.lidar_ingest.settings import SensorSettings
    from shared.headset_protocol.protocol import Hello
    from shared.topics import check_chunk

    with pytest.raises(ConfigError):
        check_chunk(bad, "id")
    with pytest.raises((ValueError, ConfigError)):
        SensorSettings(id=bad)
    with pytest.raises((ValueError, ConfigError)):
        Hello(type="hello", headset_id=bad, versions=[1])
    raw = msgpack.unpackb(encode(_cloud("ok")), raw=False)
    raw["sensor_id"] = bad
    with pytest.raises(SchemaError):
        decode(msgpack.packb(raw, use_bin_type=True), PointCloud)


def test_files_named_after_ids_stay_in_their_directory(tmp_path: Path) -> None:
    from shared.files import inside

    assert inside(tmp_path, "background_front.npz") == (tmp_path / "background_front.npz").resolve()
    for name in ("../x.npz", "/tmp/x.npz", "a/b.npz", ".."):
        with pytest.raises(ConfigError):
            inside(tmp_path, name)
    assert check_ok("a" * 64)


def check_ok(value: str) -> bool:
    from shared.topics import check_chunk

    return check_chunk(value, "id") == value
