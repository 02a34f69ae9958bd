"""The `arcas` codec for the zenoh CLI, tested with the real `zenoh` command."""

from __future__ import annotations

import json
import shutil
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from shared.bus import BusSettings, StatusBoard, open_bus
from shared.schemas import POINT_DTYPE, PointCloud, TrackList, encode
from shared.schemas.cli_codec import decode_to_json_line, encode_from_json
from shared.topics import Topics
from tests.conftest import Processes


def _cloud() -> PointCloud:
    return PointCloud(
        stamp_s=1.5,
        frame_id="front",
        sensor_id="front",
        model="VLP-16",
        return_mode="dual",
        scan_index=9,
        end_stamp_s=1.6,
        points=np.zeros(500, POINT_DTYPE),
        coverage=0.5,
        complete=False,
        packets=40,
    )


def test_arrays_are_summarised_not_dumped() -> None:
    line = decode_to_json_line("arcas/demo/lidar/front/cloud", encode(_cloud()))
    body = json.loads(line)
    assert body["msg_type"] == "lidar.PointCloud" and body["scan_index"] == 9
    assert body["points"] == {
        "dtype": body["points"]["dtype"],
        "shape": [500],
        "nbytes": 500 * POINT_DTYPE.itemsize,
    }
    assert len(line) < 2000


def test_json_status_passes_through_and_garbage_is_explained() -> None:
    assert json.loads(decode_to_json_line("k", b'{"service": "x"}'))["json"] == {"service": "x"}
    body = json.loads(decode_to_json_line("k", b"\xc1\xc1"))
    assert body["error"] == "not_msgpack" and body["bytes"] == 2


def test_encoder_builds_a_real_message() -> None:
    payload = encode_from_json(
        "k",
        json.dumps(
            {
                "msg_type": "perception.TrackList",
                "schema_version": TrackList.schema_version,
                "stamp_s": 3.0,
                "frame_id": "site",
                "tracks": [],
            }
        ),
    )
    assert json.loads(decode_to_json_line("k", payload))["stamp_s"] == 3.0


def _zenoh_cli() -> str:
    found = shutil.which("zenoh", path=str(Path(sys.executable).parent))
    if found is None:
        pytest.fail("the zenoh CLI (zenoh-cli package, a dev dependency) is not installed")
    return found


def test_zenoh_cli_subscribe_prints_each_message_as_one_json_line(
    processes: Processes, router_endpoint: str
) -> None:
    settings = BusSettings(site="cli", connect=[router_endpoint])
    topics = Topics("cli")
    proc = processes.start(
        [
            _zenoh_cli(),
            "--mode",
            "client",
            "--connect",
            router_endpoint,
            "subscribe",
            "-k",
            "arcas/**",
            "--decoder",
            "arcas",
        ]
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    with open_bus(settings) as bus:
        cloud_pub = bus.publisher(topics.lidar_cloud("front"), PointCloud)
        tracks_pub = bus.publisher(topics.tracks(), TrackList)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (
            any('"lidar.PointCloud"' in ln for ln in lines)
            and any('"perception.TrackList"' in ln for ln in lines)
        ):
            cloud_pub.put(_cloud())
            tracks_pub.put(TrackList(stamp_s=2.0, frame_id="site", tracks=[]))
            time.sleep(0.2)
    proc.terminate()
    proc.wait(10)
    decoded = [json.loads(ln) for ln in lines if ln.startswith("{")]
    cloud = next(d for d in decoded if d.get("msg_type") == "lidar.PointCloud")
    assert cloud["key"] == topics.lidar_cloud("front") and cloud["points"]["shape"] == [500]
    assert any(d.get("msg_type") == "perception.TrackList" for d in decoded)


def test_zenoh_cli_get_reads_a_status_queryable(processes: Processes, router_endpoint: str) -> None:
    settings = BusSettings(site="cli", connect=[router_endpoint])
    board = StatusBoard("detector", "0")
    board.count("frames", 3)
    with open_bus(settings) as bus:
        bus.serve_status(board)
        proc = processes.start(
            [
                _zenoh_cli(),
                "--mode",
                "client",
                "--connect",
                router_endpoint,
                "get",
                "-s",
                Topics("cli").status("*", "*"),
                "--decoder",
                "arcas",
            ]
        )
        out, _ = proc.communicate(timeout=30)
    body = json.loads(next(ln for ln in out.splitlines() if ln.startswith("{")))
    assert body["json"]["counters"] == {"frames": 3}
