"""Hostile payloads on the bus: size amplification, object counts, headers that lie."""

from __future__ import annotations

import time
import tracemalloc

import msgpack
import pytest

from shared.bus import BusSettings, Inbox, RawSample, open_bus
from shared.errors import SchemaError
from shared.schemas import PointCloud, TrackList, decode, encode
from shared.topics import Topics
from tests.test_gateway import tracks_at


def _empty_arrays(n: int) -> bytes:
    """A valid TrackList header whose tracks are ``n`` empty arrays: 1 byte each on the wire."""
    head = msgpack.packb(
        {
            "msg_type": "perception.TrackList",
            "schema_version": TrackList.schema_version,
            "stamp_s": 1.0,
            "frame_id": "site",
        }
    )
    return (
        bytes([head[0] + 1])
        + head[1:]
        + msgpack.packb("tracks")
        + b"\xdd"
        + n.to_bytes(4, "big")
        + b"\x90" * n
    )


def _refused(payload: bytes, expected: type | None) -> tuple[str, int]:
    """Why ``decode`` refused ``payload``, and the most memory it took meanwhile (bytes)."""
    tracemalloc.start()
    try:
        with pytest.raises(SchemaError) as err:
            decode(payload, expected)
        return err.value.reason, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_payload_over_its_types_byte_limit_is_refused_before_it_is_unpacked() -> None:
    payload = _empty_arrays(8_000_000)  # the 8 MB message that cost each subscriber 550 MB
    reason, peak = _refused(payload, TrackList)
    assert reason == "too_large"
    assert peak < 1_000_000


@pytest.mark.parametrize("expected", [TrackList, PointCloud, None])
def test_many_small_objects_within_the_byte_limit_are_refused_with_little_memory(expected) -> None:
    payload = _empty_arrays(1_500_000)  # 1.5 MB: under TrackList's byte limit, 1.5 million lists
    reason, peak = _refused(payload, expected)
    assert reason in ("too_many_objects", "too_large")
    assert peak < 20_000_000  # unbounded, it was about 100 MB


def test_nested_arrays_each_short_enough_are_stopped_by_the_container_count() -> None:
    head = msgpack.packb(
        {
            "msg_type": "perception.TrackList",
            "schema_version": TrackList.schema_version,
            "stamp_s": 1.0,
            "frame_id": "site",
        }
    )
    inner = b"\xdc" + (4000).to_bytes(2, "big") + b"\x90" * 4000  # 4,000 empty arrays: each under max_len
    payload = bytes([head[0] + 1]) + head[1:] + msgpack.packb("tracks") + b"\xdc" + (375).to_bytes(2, "big")
    payload += inner * 375  # 1.5 MB, 1.5 million lists
    reason, peak = _refused(payload, TrackList)
    assert reason == "too_many_objects"
    assert peak < 5_000_000


def test_real_messages_are_within_their_limits() -> None:
    tracks = tracks_at(1.0, [(k, (float(k), 0.0, 0.0), (1.0, 0.0, 0.0)) for k in range(1000)])
    assert len(decode(encode(tracks), TrackList).tracks) == 1000


def test_a_schema_version_that_is_a_boolean_is_not_version_1() -> None:
    payload = msgpack.packb(
        {
            "msg_type": "perception.TrackList",
            "schema_version": True,
            "stamp_s": 1.0,
            "frame_id": "s",
            "tracks": [],
        }
    )
    with pytest.raises(SchemaError) as err:
        decode(payload)
    assert err.value.reason == "no_header"


def test_an_inbox_queue_is_bounded_in_bytes_and_refuses_oversize_samples() -> None:
    inbox = Inbox()
    inbox.add_queue("q", depth=100, max_bytes=10_000, max_sample_bytes=4_000)
    assert not inbox.accepts("q", 4_001)
    for k in range(50):
        inbox.push(RawSample("q", "k", bytes(3_000), float(k)))
        assert inbox.queued_bytes()["q"] <= 10_000
    assert inbox.oversize() == {"q": 1}
    assert inbox.dropped()["q"] == 47  # the newest three kept
    got = [inbox.get(0.01) for _ in range(3)]
    assert [s.received_s for s in got if s] == [47.0, 48.0, 49.0] and inbox.queued_bytes()["q"] == 0


def test_an_oversize_message_on_a_real_topic_is_dropped_before_decoding_and_good_ones_flow(
    bus_settings: BusSettings,
) -> None:
    topics = Topics(bus_settings.site)
    inbox = Inbox()
    good = encode(tracks_at(time.time(), [(1, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))]))
    with open_bus(bus_settings) as sub, open_bus(bus_settings) as pub:
        name = sub.subscribe(topics.tracks(), inbox, depth=4, accepts=TrackList)
        time.sleep(0.3)
        pub.session.put(topics.tracks(), _empty_arrays(8_000_000))
        pub.session.put(topics.tracks(), good)
        got = []
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not got:
            sample = inbox.get(0.1)
            if sample is not None:
                got.append(sample)
        assert [s.payload for s in got] == [good]
        assert inbox.oversize() == {name: 1}
