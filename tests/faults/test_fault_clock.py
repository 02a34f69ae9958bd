"""One forged packet must not move the sensor clock (issue: a poisoned clock put people kilometres away)."""

from __future__ import annotations

import numpy as np
import pytest

from services.lidar_ingest.clock import HOUR_S, LiveClock

PERIOD_S = 1 / 754.0  # VLP-16, strongest return


def _device_us(t: float, device_offset_s: float) -> int:
    return round(((t - device_offset_s) % HOUR_S) * 1e6)


def _stream(clock: LiveClock, start: float, n: int, device_offset_s: float, delay_s: float = 3e-4) -> list:
    return [
        clock.stamp(_device_us(start + k * PERIOD_S, device_offset_s), start + k * PERIOD_S + delay_s)
        for k in range(n)
    ]


@pytest.mark.parametrize("forged_shift_s", [1800.0, -1750.0, 5.0, 0.05, -0.5])
def test_one_forged_packet_is_refused_and_leaves_the_clock_where_it_was(forged_shift_s: float) -> None:
    clock = LiveClock()  # a free-running device, 17 minutes behind the host
    t0 = 1_700_000_000.0
    _stream(clock, t0, 300, 1020.0)
    offset = clock.offset_s
    t = t0 + 300 * PERIOD_S
    forged = clock.stamp(_device_us(t + forged_shift_s, 1020.0), t + 3e-4)
    if not -1.0 < forged_shift_s < 0:  # ahead of the clock, or further behind than any buffer delay: refused
        assert forged is None and clock.refused in ("clock_jump", "clock_skew")
    else:  # as old as a packet delayed in a buffer: stamped as old, and the clock not moved
        assert forged == pytest.approx(t + forged_shift_s, abs=1e-3)
    assert offset is not None and clock.offset_s == pytest.approx(offset, abs=1e-5)  # drift only
    after = np.asarray(_stream(clock, t + PERIOD_S, 300, 1020.0), dtype=float)
    truth = t + PERIOD_S + np.arange(300) * PERIOD_S
    assert np.abs(after - truth).max() < 1e-3


def test_a_burst_of_forged_packets_between_two_real_ones_is_not_a_clock_jump() -> None:
    clock = LiveClock()
    t0 = 1_700_000_000.0
    _stream(clock, t0, 100, 0.3)
    t = t0 + 100 * PERIOD_S
    burst = [clock.stamp(_device_us(t + 1750.0, 0.3), t + k * 1e-6) for k in range(500)]
    assert all(b is None for b in burst)
    good = _stream(clock, t + PERIOD_S, 100, 0.3)
    assert all(g is not None for g in good)
    assert clock.jumps == 0


def test_a_device_whose_clock_really_jumps_is_believed_after_a_revolution() -> None:
    clock = LiveClock()
    t0 = 1_700_000_000.0
    _stream(clock, t0, 300, 600.0)
    t = t0 + 300 * PERIOD_S
    # The sensor locks onto GPS: its clock now reads the host's time.
    after = _stream(clock, t, 300, 0.0)
    refused = sum(a is None for a in after)
    assert clock.jumps == 1
    assert 75 <= refused <= 80  # a revolution's worth (75 packets and 0.1 s), then believed
    stamps = np.asarray([a for a in after if a is not None])
    truth = t + np.arange(300)[[a is not None for a in after]] * PERIOD_S
    assert np.abs(stamps - truth).max() < 1e-3


def test_a_device_half_an_hour_off_the_host_stays_in_one_hour() -> None:
    # A device 30 min off: the nearest hour to the receive time flips between two hours; it must not.
    for offset in (1799.95, -1799.95, 1800.0):
        clock = LiveClock()
        t0 = 1_700_000_000.0
        stamps = np.asarray(_stream(clock, t0, 2000, offset), dtype=float)
        truth = t0 + np.arange(2000) * PERIOD_S
        assert np.abs(stamps - truth).max() < 1e-3
        assert np.all(np.diff(stamps) > 0)


def test_a_clock_started_from_late_packets_corrects_itself_through_jittery_delays() -> None:
    clock = LiveClock()
    rng = np.random.default_rng(3)
    t0 = 1_700_000_000.0
    stamps, refused = [], 0
    for k in range(1500):
        t = t0 + k * PERIOD_S
        delay = 0.030 if k < 100 else 3e-4 + (rng.uniform(0.0, 0.04) if rng.random() < 0.3 else 0.0)
        stamp = clock.stamp(_device_us(t, 60.0), t + delay)
        refused += stamp is None
        stamps.append((t, stamp))
    assert clock.jumps == 1 and refused <= 160  # about a revolution, though delayed packets interleave
    late = [abs(s - t) for t, s in stamps[-500:] if s is not None]
    assert max(late) < 1e-3


def test_forged_packets_each_a_little_earlier_cannot_walk_the_clock() -> None:
    clock = LiveClock()
    t0 = 1_700_000_000.0
    _stream(clock, t0, 200, 5.0)
    offset = clock.offset_s
    assert offset is not None
    for k in range(300):  # one forged packet after every real one, each 9 ms further ahead
        t = t0 + (200 + k) * PERIOD_S
        clock.stamp(_device_us(t, 5.0), t + 3e-4)
        clock.stamp(_device_us(t + 0.009 * (k + 1), 5.0), t + 3e-4)
    elapsed = 300 * PERIOD_S
    assert offset - clock.offset_s <= clock.jitter_s * (1 + elapsed)  # at most the walk budget, not 2.7 s


def test_device_mode_refuses_a_time_far_from_the_receive_clock() -> None:
    clock = LiveClock("device", max_skew_s=1.0)
    t = 1_700_000_000.0
    assert clock.stamp(_device_us(t, 0.0), t + 3e-4) == pytest.approx(t)
    assert clock.stamp(_device_us(t + 30.0, 0.0), t + 3e-4) is None
    assert clock.refused == "clock_skew"


def test_a_packet_that_sat_in_a_buffer_longer_than_the_skew_is_refused() -> None:
    clock = LiveClock(max_skew_s=1.0)
    t0 = 1_700_000_000.0
    _stream(clock, t0, 100, 5.0)
    t = t0 + 100 * PERIOD_S
    assert clock.stamp(_device_us(t, 5.0), t + 2.0) is None
    assert clock.refused == "clock_skew"


def test_a_running_lidar_ingest_refuses_a_forged_time_and_counts_a_burst_of_loss(
    processes, router_endpoint: str
) -> None:
    import json
    import socket
    import time

    from shared.bus import BusSettings, Inbox, open_bus
    from shared.schemas import PointCloud, decode
    from shared.topics import Topics
    from shared.velodyne import MODELS
    from shared.velodyne.encode import RotatingSensor
    from tests.conftest import wait_until
    from tests.test_assembly import wall_at
    from tests.test_ingest_service import _alive, _udp_port

    settings = BusSettings(site="clock", connect=[router_endpoint])
    port = _udp_port()
    sensors = json.dumps([{"id": "front", "source": f"udp://127.0.0.1:{port}"}])
    proc = processes.python(
        *("-m", "services.lidar_ingest", "--bus.site", "clock", "--bus.connect", router_endpoint),
        *("--instance", "c1", "--log-level", "WARNING"),
        env={"ARCAS_LIDAR_INGEST__SENSORS": sensors},
    )
    assert wait_until(lambda: _alive(settings, "lidar_ingest"), 20.0), proc.poll()
    topics = Topics("clock")
    inbox = Inbox()
    with open_bus(settings) as bus:
        bus.subscribe(topics.lidar_cloud("front"), inbox, depth=100)
        time.sleep(0.3)
        start = time.time() + 2.0  # the packets are made first, then sent at their times
        sensor = RotatingSensor(MODELS["VLP-16"], rpm=600)
        packets = list(sensor.packets(wall_at(10.0), start, int(754 * 2.0)))
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i, (t_device, payload) in enumerate(packets):
            if 800 <= i < 850:  # a burst of loss: two thirds of a turn
                continue
            while time.time() < t_device:
                time.sleep(0.0002)
            sender.sendto(payload, ("127.0.0.1", port))
            if i == 400:  # one forged copy, half an hour ahead
                forged = bytearray(payload)
                us = int.from_bytes(payload[1200:1204], "little")
                forged[1200:1204] = ((us + 1_750_000_000) % 3_600_000_000).to_bytes(4, "little")
                sender.sendto(bytes(forged), ("127.0.0.1", port))
        sender.close()
        clouds: list[tuple[float, PointCloud]] = []
        while (sample := inbox.get(1.0)) is not None:
            clouds.append((sample.received_s, decode(sample.payload, PointCloud)))
        status = bus.get_json(topics.status("lidar_ingest", "c1"), 2.0)[0][1]
    assert len(clouds) >= 18
    ages = [round(arrived - cloud.stamp_s, 3) for arrived, cloud in clouds]
    assert all(abs(a) < 5.0 for a in ages), ages  # none 1750 s off (this machine may be slow)
    # The forged one; on a loaded machine also up to a revolution of good packets while the clock
    # corrects a start it made from late packets (see the pure test of that case).
    assert 1 <= sum(status["rejected"].get(r, 0) for r in ("clock_jump", "clock_skew")) <= 160
    # 50 lost in the burst (more if this machine held the service back long enough that some good
    # packets were too old to keep), and none of the half turn after it refused as out of order
    assert status["counters"]["lost_packets"] >= 50 and "out_of_order" not in status["rejected"]
