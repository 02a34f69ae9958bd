"""Real Zenoh sessions through an embedded router on a loopback port."""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from shared.bus import BusSettings, Inbox, StatusBoard, decode_or_count, open_bus
from shared.schemas import PointCloud, TrackList, encode
from shared.schemas.lidar import POINT_DTYPE
from shared.topics import Topics
from tests.conftest import wait_until


def test_two_sessions_exchange_typed_messages(bus_settings: BusSettings) -> None:
    topics = Topics(bus_settings.site)
    inbox = Inbox()
    with open_bus(bus_settings) as sub_bus, open_bus(bus_settings) as pub_bus:
        name = sub_bus.subscribe(topics.lidar_cloud("*"), inbox, depth=4)
        pub = pub_bus.publisher(topics.lidar_cloud("front"), PointCloud, congestion="block")
        pts = np.zeros(28_800, POINT_DTYPE)
        pts["x"] = np.arange(28_800)
        cloud = PointCloud(
            stamp_s=time.time(),
            frame_id="front",
            sensor_id="front",
            model="VLP-16",
            return_mode="strongest",
            scan_index=3,
            end_stamp_s=time.time() + 0.1,
            points=pts,
            coverage=1.0,
            complete=True,
            packets=75,
        )
        board = StatusBoard("t", "0")
        received = None
        deadline = time.monotonic() + 5
        while received is None and time.monotonic() < deadline:
            pub.put(cloud)  # the first puts may race the subscription's declaration
            raw = inbox.get(0.2)
            if raw is not None:
                assert raw.subscription == name and raw.key == topics.lidar_cloud("front")
                received = decode_or_count(raw, PointCloud, board)
        assert received is not None
        assert received.scan_index == 3
        np.testing.assert_array_equal(received.points, pts)


def test_malformed_samples_are_counted_by_reason(bus_settings: BusSettings) -> None:
    topics = Topics(bus_settings.site)
    inbox = Inbox()
    board = StatusBoard("t", "0")
    with open_bus(bus_settings) as sub_bus, open_bus(bus_settings) as pub_bus:
        sub_bus.subscribe(topics.tracks(), inbox, depth=64)
        time.sleep(0.3)
        good = encode(TrackList(stamp_s=1.0, frame_id="site", tracks=[]))
        for payload in [b"garbage", good, b"\x91\x01", good]:
            pub_bus.session.put(topics.tracks(), payload)
        decoded = []
        for _ in range(40):
            raw = inbox.get(0.1)
            if raw is not None:
                message = decode_or_count(raw, TrackList, board)
                if message is not None:
                    decoded.append(message)
            if len(decoded) == 2:
                break
    assert len(decoded) == 2
    assert board.rejected("not_msgpack") == 1 and board.rejected("not_a_map") == 1


def test_liveliness_and_status_queryable(bus_settings: BusSettings) -> None:
    topics = Topics(bus_settings.site)
    board = StatusBoard("tracker", "i1")
    board.count("updates", 5)
    board.reject("invalid_fields")
    board.set_state(background="ready")
    with open_bus(bus_settings) as service_bus, open_bus(bus_settings) as client:
        service_bus.serve_status(board)
        service_bus.declare_alive("tracker", "i1")
        assert wait_until(
            lambda: client.alive_keys(topics.alive("*", "*"), 1.0) == [topics.alive("tracker", "i1")], 5.0
        )
        started = time.monotonic()
        replies = client.get_json(topics.status("*", "*"), timeout_s=3.0)
        assert time.monotonic() - started < 1.5  # answered, not timed out
        assert len(replies) == 1
        key, body = replies[0]
        assert key == topics.status("tracker", "i1")
        assert body["service"] == "tracker" and body["counters"] == {"updates": 5}
        assert body["rejected"] == {"invalid_fields": 1} and body["state"] == {"background": "ready"}
        assert body["uptime_s"] >= 0
    # once the service's bus is closed its token is gone
    with open_bus(bus_settings) as client:
        assert wait_until(lambda: client.alive_keys(topics.alive("*", "*"), 1.0) == [], 5.0)


def test_status_is_json(bus_settings: BusSettings) -> None:
    board = StatusBoard("x", "0")
    with open_bus(bus_settings) as service_bus, open_bus(bus_settings) as client:
        service_bus.serve_status(board)
        time.sleep(0.2)
        replies = list(client.session.get(Topics(bus_settings.site).status("x", "0"), timeout=3))
        payload = replies[0].ok.payload.to_bytes()
        assert json.loads(payload)["service"] == "x"


def test_closing_the_bus_leaves_no_zenoh_threads_blocking_exit(bus_settings: BusSettings) -> None:
    before = threading.active_count()
    with open_bus(bus_settings) as bus:
        bus.serve_status(StatusBoard("x", "0"))
        bus.subscribe(Topics(bus_settings.site).tracks(), Inbox())
    assert wait_until(lambda: threading.active_count() <= before, 3.0)


def test_a_thinned_subscription_takes_one_sample_per_key_per_interval(bus_settings: BusSettings) -> None:
    """72 Hz on each of two keys, thinned to 25 ms: about 40 a second of each, neither key starving."""
    topics = Topics(bus_settings.site)
    inbox = Inbox()
    with open_bus(bus_settings) as sub, open_bus(bus_settings) as pub:
        name = sub.subscribe(topics.tracks() + "/*", inbox, depth=1000, min_interval_s=0.025)
        publishers = [pub.publisher(topics.tracks() + f"/{k}", TrackList) for k in ("a", "b")]
        time.sleep(0.5)
        start = time.monotonic()
        while time.monotonic() - start < 2.0:
            for p in publishers:
                p.put(TrackList(stamp_s=time.time(), frame_id="site", tracks=[]))
            time.sleep(1 / 72)
        time.sleep(0.3)
        keys = []
        while (sample := inbox.get(0.1)) is not None:
            assert sample.subscription == name
            keys.append(sample.key.rsplit("/", 1)[1])
    for k in ("a", "b"):
        assert 60 <= keys.count(k) <= 90, keys.count(k)  # 2 s at 40 Hz, not 144 at 72 Hz
