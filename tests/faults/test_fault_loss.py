"""A burst of loss longer than half a turn must not make the next half turn of good packets 'out of order'."""

from __future__ import annotations

import pytest

from services.lidar_ingest.pipeline import SensorPipeline
from shared.velodyne import MODELS, ReturnModeByte
from shared.velodyne.encode import RotatingSensor
from tests.test_assembly import wall_at

VLP16 = MODELS["VLP-16"]


@pytest.mark.parametrize("mode", [ReturnModeByte.STRONGEST, ReturnModeByte.DUAL])
@pytest.mark.parametrize("lost_turns", [0.3, 0.6, 0.8, 0.97, 1.3])
def test_a_burst_of_loss_starts_a_new_revolution_and_keeps_every_good_packet(
    mode: int, lost_turns: float
) -> None:
    sensor = RotatingSensor(VLP16, rpm=600, return_mode=mode)
    per_turn = sensor.packets_per_revolution
    packets = list(sensor.packets(wall_at(10.0), 1_000_000.0, int(per_turn * 6)))
    start = int(per_turn * 2.4)
    lost = int(per_turn * lost_turns)
    kept = packets[:start] + packets[start + lost :]
    rejected: list[str] = []
    pipeline = SensorPipeline("t", VLP16, lambda reason, detail: rejected.append(reason))
    scans = [s for t, p in kept for s in pipeline.feed(p, t).scans] + pipeline.finish().scans
    assert rejected == []  # nothing after the burst was refused
    assert pipeline.counts["lost_packets"] == lost
    assert pipeline.counts["data_packets"] == len(kept)
    assert sum(s.packets for s in scans) >= len(kept)  # each packet in a revolution (a cut one in two)
    assert all(s.end_s - s.start_s <= 0.1 + 2e-3 for s in scans)  # no revolution spans the burst
    assert sum(s.complete for s in scans) >= 3


def test_a_reordered_packet_is_still_out_of_order_and_not_counted_as_loss() -> None:
    sensor = RotatingSensor(VLP16, rpm=600)
    packets = list(sensor.packets(wall_at(10.0), 1_000_000.0, int(sensor.packets_per_revolution * 3)))
    swapped = [*packets[:100], packets[101], packets[100], *packets[102:], packets[50]]
    rejected: list[str] = []
    pipeline = SensorPipeline("t", VLP16, lambda reason, detail: rejected.append(reason))
    for t, p in swapped:
        pipeline.feed(p, t)
    assert rejected == ["out_of_order", "out_of_order"]  # the late one of the pair, and the replayed one
    assert pipeline.counts["lost_packets"] == 1  # packet 100 was missing when 101 came: it came late
