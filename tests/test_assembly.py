"""Revolutions from packet streams with known geometry: loss, jumps, stalls, reordering, cut angle, clocks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.lidar_ingest.clock import HOUR_S, LiveClock, ReplayClock, device_time_near
from services.lidar_ingest.decoder import AZIMUTH_UNITS
from services.lidar_ingest.pipeline import SensorPipeline
from shared.velodyne import MODELS, ReturnModeByte
from shared.velodyne.encode import RotatingSensor

VLP16 = MODELS["VLP-16"]


def wall_at(metres: float):
    return lambda i, az: np.full((12, 32), metres)


def run(packets, pipeline=None, rejected=None):
    rejected = [] if rejected is None else rejected
    pipeline = pipeline or SensorPipeline("t", VLP16, lambda reason, detail: rejected.append(reason))
    scans = [s for t, p in packets for s in pipeline.feed(p, t).scans]
    return scans + pipeline.finish().scans, rejected


def stream(
    revolutions: float, rpm: float = 600, mode=ReturnModeByte.STRONGEST, start_az: float = 0.0, metres=10.0
):
    sensor = RotatingSensor(VLP16, rpm=rpm, return_mode=mode, start_azimuth_deg=start_az)
    return sensor, list(
        sensor.packets(wall_at(metres), 1_000_000.0, int(sensor.packets_per_revolution * revolutions))
    )


@pytest.mark.parametrize("rpm", [300, 600, 1200])
@pytest.mark.parametrize("mode", [ReturnModeByte.STRONGEST, ReturnModeByte.DUAL])
def test_whole_revolutions_at_every_rpm_and_return_mode(rpm: float, mode: int) -> None:
    _, packets = stream(4.5, rpm=rpm, mode=mode)
    scans, rejected = run(packets)
    assert rejected == []
    full = [s for s in scans if s.complete]
    assert len(full) == 4
    period = 60.0 / rpm
    for scan in full:
        assert scan.end_s - scan.start_s == pytest.approx(period, rel=0.02)
        assert scan.coverage == pytest.approx(1.0)
        # every firing of the turn is there once: 16 lasers x (360 / degrees per firing sequence)
        per_sequence_deg = rpm * 6 * VLP16.sequence_period_s
        assert len(scan.points) == pytest.approx(16 * 360 / per_sequence_deg, rel=0.01)
        phase = scan.points.rotation
        assert phase.max() - phase.min() > AZIMUTH_UNITS * 0.99
    # ranges survive: a wall at 10 m on every laser
    p = full[0].points
    elevation = np.deg2rad(np.asarray(VLP16.elevation_deg)[np.argsort(VLP16.ring_of_laser)][p.ring])
    horizontal = np.linalg.norm(p.xyz[:, :2], axis=1)
    np.testing.assert_allclose(horizontal / np.cos(elevation), 10.0, atol=1e-5)


@pytest.mark.parametrize("cut", [0.0, 90.0, 271.3])
def test_revolutions_start_at_the_cut_azimuth(cut: float) -> None:
    _, packets = stream(3.5, start_az=45.0)
    pipeline = SensorPipeline("t", VLP16, lambda r, d: None, cut_azimuth_deg=cut)
    scans, _ = run(packets, pipeline)
    for scan in (s for s in scans if s.complete):
        first = scan.points.rotation[np.argmin(scan.points.time_s)] / 100.0
        last = scan.points.rotation[np.argmax(scan.points.time_s)] / 100.0
        assert (first - cut) % 360 < 0.5
        assert (cut - last) % 360 < 0.5


def test_packet_loss_flags_the_revolution_and_never_merges_two() -> None:
    sensor, packets = stream(3.5)
    lost = set(range(100, 110)) | {180}
    scans, rejected = run([p for i, p in enumerate(packets) if i not in lost])
    assert rejected == []
    period = 60.0 / sensor.rpm
    assert all(s.end_s - s.start_s <= period * 1.01 for s in scans)
    damaged = [s for s in scans if 0.3 < s.coverage < 0.995]
    assert len(damaged) >= 1 and not any(s.complete for s in damaged)
    assert damaged[0].coverage == pytest.approx(1 - 10 * 360 / sensor.packets_per_revolution / 360, abs=0.02)


def test_loss_across_the_cut_still_ends_the_revolution_there() -> None:
    sensor, packets = stream(3.2)
    per_rev = sensor.packets_per_revolution
    around_cut = set(range(int(per_rev) - 3, int(per_rev) + 3))
    scans, _ = run([p for i, p in enumerate(packets) if i not in around_cut])
    assert all(s.end_s - s.start_s <= 0.1005 for s in scans)
    assert sum(not s.complete for s in scans) >= 1


def test_a_stall_ends_the_revolution_instead_of_stretching_it() -> None:
    _, packets = stream(2.5)
    stalled = [(t + (0.5 if i >= 100 else 0.0), p) for i, (t, p) in enumerate(packets)]
    scans, _ = run(stalled)
    assert all(s.end_s - s.start_s < 0.11 for s in scans)
    assert any(not s.complete for s in scans)


def test_an_azimuth_jump_cuts_short_rather_than_merging() -> None:
    sensor, packets = stream(2.5)
    # the sensor (or a capture splice) jumps back a quarter turn mid-revolution
    spliced = packets[:100] + [(t + 100 * sensor.packet_period_s, p) for t, p in packets[60:140]]
    scans, rejected = run(spliced)
    assert all(s.end_s - s.start_s <= 60 / sensor.rpm * 1.01 for s in scans)
    assert rejected.count("out_of_order") >= 1 or any(not s.complete for s in scans)


def test_out_of_order_packets_are_refused_and_counted() -> None:
    _, packets = stream(1.5)
    swapped = [*packets[:30], packets[31], packets[30], *packets[32:]]
    scans, rejected = run(swapped)
    assert rejected == ["out_of_order"]
    # the stream goes on: the same revolutions, the first one missing the refused packet's points
    reference, _ = run(packets)
    assert len(scans) == len(reference)
    assert 0 < len(reference[0].points) - len(scans[0].points) <= 384


def test_device_time_near_handles_the_top_of_the_hour() -> None:
    hour = 1_800_000 * HOUR_S
    assert device_time_near(3_599_900_000, hour + 0.05) == pytest.approx(hour - 0.1)
    assert device_time_near(100_000, hour - 0.05) == pytest.approx(hour + 0.1)
    assert device_time_near(1_000_000, hour + 1.2) == pytest.approx(hour + 1.0)


def test_live_clock_uses_a_synchronised_device_and_rebases_a_free_running_one() -> None:
    synced = LiveClock()
    for k in range(100):
        t = 5000.0 + k * 0.001
        assert synced.stamp(round((t % HOUR_S) * 1e6), t + 0.0004) == pytest.approx(t, abs=1e-6)
    assert synced.synchronised

    free = LiveClock()  # the device thinks it is 17 minutes earlier
    stamps = []
    for k in range(200):
        t = 5000.0 + k * 0.001
        delay = 0.0003 + 0.002 * (k % 7 == 0)  # some packets arrive late
        stamps.append(free.stamp(round(((t - 1020.0) % HOUR_S) * 1e6), t + delay))
    assert not free.synchronised
    errors = np.asarray(stamps) - (5000.0 + np.arange(200) * 0.001)
    assert np.all(np.abs(errors[20:] - 0.0003) < 1e-5)  # re-based on the least delayed packets
    assert np.all(np.diff(stamps[20:]) > 0)


def test_replay_clock_unwraps_the_hour_and_starts_where_told() -> None:
    clock = ReplayClock(start_s=100.0)
    assert clock.stamp(3_599_999_000) == 100.0
    assert clock.stamp(500) == pytest.approx(100.0 + 0.0015)
    assert clock.stamp(1_000_500) == pytest.approx(101.0015)
    assert math.isclose(clock.stamp(3_599_999_500), 100.0005)  # a straggler from before the wrap


class FakeTime:
    """A clock for replay pacing: sleeping advances it, nothing waits."""

    def __init__(self) -> None:
        self.t = 1000.0
        self.slept = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> bool:
        self.t += seconds
        self.slept += seconds
        return False


@pytest.mark.parametrize("speed", [1.0, 4.0, 0.0])
def test_replay_is_paced_by_the_device_clock_at_any_speed(speed: float) -> None:
    from services.lidar_ingest.sources import replay
    from tests.velodyne_data import capture

    fake = FakeTime()
    stamps = [
        t
        for _, t in replay(
            capture("vlp16_einride_strongest.pcap"),
            lambda r: None,
            speed=speed,
            now=fake.now,
            sleep=fake.sleep,
        )
    ]
    recorded = stamps[-1] - stamps[0]
    assert recorded == pytest.approx(999 * VLP16.packet_period_s, rel=0.01)  # 1000 packets at 754/s
    assert stamps[0] == 1000.0  # replays start now
    expected_wall = recorded / speed if speed else 0.0
    assert fake.slept == pytest.approx(expected_wall, abs=0.003)


def test_replay_of_a_capture_with_bursty_file_stamps_uses_device_time() -> None:
    from services.lidar_ingest.sources import read_capture, replay
    from tests.velodyne_data import capture

    path = capture("vlp16_rustlidar_example.pcap")
    # its file stamps come in bursts (84 packets, 16 distinct stamps): useless for pacing
    assert len({d.recv_s for d in read_capture(path, lambda r: None)}) < 84 // 4
    stamps = [t for _, t in replay(path, lambda r: None, speed=0, capture_time=True)]
    assert np.all(np.diff(stamps) > 0) and stamps[-1] - stamps[0] == pytest.approx(
        83 * VLP16.packet_period_s, rel=0.02
    )
