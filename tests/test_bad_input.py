"""Malformed datagrams and captures: each is refused and counted by reason; nothing escapes; good data
around them is untouched."""

from __future__ import annotations

import socket
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.lidar_ingest.offline import data_packets
from services.lidar_ingest.pipeline import SensorPipeline
from services.lidar_ingest.sources import UdpSource, read_capture
from shared.velodyne import MODELS
from tests.velodyne_data import capture

VLP16 = MODELS["VLP-16"]
GOOD = data_packets(capture("vlp16_einride_strongest.pcap"))[:300]


def _pipeline(rejected: Counter[str]) -> SensorPipeline:
    return SensorPipeline("fuzz", VLP16, lambda reason, detail: rejected.update([reason]))


def corrupt(payload: bytes, kind: str) -> bytes:
    b = bytearray(payload)
    if kind == "flag":
        b[500] = 0x00  # block 5's flag
    elif kind == "azimuth":
        b[2:4] = (36000).to_bytes(2, "little")
    elif kind == "mode":
        b[1204] = 0x11
    elif kind == "product":
        b[1205] = 0x99
    elif kind == "short":
        return bytes(b[:1000])
    elif kind == "long":
        return bytes(b) + b"\x00" * 100
    return bytes(b)


@pytest.mark.parametrize(
    ("kind", "reason"),
    [
        ("flag", "bad_block_flag"),
        ("azimuth", "azimuth_out_of_range"),
        ("mode", "unknown_return_mode"),
        ("product", "unknown_product_id"),
        ("short", "wrong_size"),
        ("long", "wrong_size"),
    ],
)
def test_each_fault_is_counted_and_neighbouring_scans_are_untouched(kind: str, reason: str) -> None:
    clean: Counter[str] = Counter()
    pipeline = _pipeline(clean)
    reference = [s for i, p in enumerate(GOOD) for s in pipeline.feed(p, i * 0.001327).scans]

    rejected: Counter[str] = Counter()
    pipeline = SensorPipeline(
        "fuzz", VLP16, lambda reason, detail: rejected.update([reason]), strict_product_id=kind == "product"
    )
    scans = []
    for i, p in enumerate(GOOD):
        scans += pipeline.feed(p, i * 0.001327).scans
        if i == 120:  # a bad datagram between two good ones
            scans += pipeline.feed(corrupt(p, kind), i * 0.001327 + 0.0005).scans
    assert rejected == Counter({reason: 1})
    assert [len(s.points) for s in scans] == [len(s.points) for s in reference]
    for a, b in zip(scans, reference, strict=True):
        np.testing.assert_array_equal(a.points.xyz, b.points.xyz)


def test_position_packets_are_recognised_not_rejected() -> None:
    rejected: Counter[str] = Counter()
    pipeline = _pipeline(rejected)
    pipeline.feed(b"\x00" * 512, 0.0)
    assert pipeline.counts["position_packets"] == 1 and not rejected


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_fuzzed_datagrams_never_escape_and_are_all_accounted_for(data: st.DataObject) -> None:
    rejected: Counter[str] = Counter()
    pipeline = _pipeline(rejected)
    fed = 0
    for i in range(data.draw(st.integers(1, 40))):
        base = bytearray(GOOD[(i * 7) % len(GOOD)])
        choice = data.draw(st.sampled_from(["good", "flip", "random", "resize"]))
        if choice == "flip":
            for _ in range(data.draw(st.integers(1, 8))):
                base[data.draw(st.integers(0, 1205))] = data.draw(st.integers(0, 255))
        elif choice == "random":
            base = bytearray(data.draw(st.binary(min_size=0, max_size=1300)))
        elif choice == "resize":
            base = base[: data.draw(st.integers(0, 1300))]
        pipeline.feed(bytes(base), i * 0.001327)
        fed += 1
    pipeline.finish()
    counts = pipeline.counts
    accounted = counts["data_packets"] + counts["position_packets"] + sum(rejected.values())
    assert counts["datagrams"] == fed == accounted


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, 4000), noise=st.binary(max_size=64))
def test_truncated_or_damaged_captures_are_counted_not_raised(tmp_path: Path, cut: int, noise: bytes) -> None:
    original = capture("vlp16_rustlidar_productid21.pcap").read_bytes()
    damaged = tmp_path / "damaged.pcap"
    damaged.write_bytes(original[: 24 + cut] + noise)
    rejected: Counter[str] = Counter()
    try:
        datagrams = list(read_capture(damaged, lambda reason: rejected.update([reason])))
    except Exception as exc:  # only a clear "this is not a capture" is allowed out
        from shared.errors import ConfigError

        assert isinstance(exc, ConfigError)
        return
    complete = [d for d in datagrams if len(d.payload) in (512, 1206)]
    assert len(complete) == len(datagrams) or rejected


def test_a_truncated_last_record_is_counted(tmp_path: Path) -> None:
    original = capture("vlp16_einride_strongest.pcap").read_bytes()
    damaged = tmp_path / "cut.pcap"
    damaged.write_bytes(original[:-500])
    rejected: Counter[str] = Counter()
    datagrams = list(read_capture(damaged, lambda reason: rejected.update([reason])))
    assert len(datagrams) == 999 and rejected == Counter({"truncated_capture_record": 1})


def test_not_a_capture_is_a_clear_error(tmp_path: Path) -> None:
    from shared.errors import ConfigError

    junk = tmp_path / "junk.pcap"
    junk.write_bytes(b"this is not a pcap file at all")
    with pytest.raises(ConfigError, match="not a pcap or pcapng"):
        list(read_capture(junk, lambda reason: None))


def test_udp_source_sees_the_true_size_of_an_oversize_datagram() -> None:
    source = UdpSource("127.0.0.1", 0, rcvbuf_bytes=1 << 20)
    try:
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        port = source.address[1]
        for size in (1206, 2000, 512, 1205):
            sender.sendto(bytes(size), ("127.0.0.1", port))
        sender.close()
        rejected: list[str] = []
        got = [source.receive(rejected.append) for _ in range(4)]
        # recvfrom(1206) would have truncated the 2000-byte datagram to a "valid" size
        assert [len(d.payload) for d in got if d is not None] == [1206, 2000, 512, 1205]
        assert source.stats.rcvbuf_bytes >= 212_992
        assert source.drops_supported
    finally:
        source.close()


def test_udp_source_filters_by_sensor_address() -> None:
    source = UdpSource("127.0.0.1", 0, sensor_ip="127.0.0.9")
    try:
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sender.sendto(bytes(1206), ("127.0.0.1", source.address[1]))
        sender.close()
        rejected: list[str] = []
        assert source.receive(rejected.append) is None
        assert rejected == ["foreign_source"]
    finally:
        source.close()


def test_pcapng_reads_the_same_datagrams_as_pcap(tmp_path: Path) -> None:
    import dpkt

    source = capture("vlp16_rustlidar_productid21.pcap")
    converted = tmp_path / "same.pcapng"
    with source.open("rb") as f, converted.open("wb") as out:
        writer = dpkt.pcapng.Writer(out)
        for stamp, frame in dpkt.pcap.Reader(f):
            writer.writepkt(frame, ts=stamp)
    as_pcap = list(read_capture(source, lambda reason: None))
    as_pcapng = list(read_capture(converted, lambda reason: None))
    assert [d.payload for d in as_pcapng] == [d.payload for d in as_pcap]
    assert {d.dst_port for d in as_pcap} == {2368, 8308}
