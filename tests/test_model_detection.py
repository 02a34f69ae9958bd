"""An "auto" sensor's model comes from what its packets are, not only from their product byte."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

from services.lidar_ingest.offline import data_packets, decode_capture
from services.lidar_ingest.pipeline import model_from_timing
from shared.velodyne import MODELS, ReturnModeByte
from shared.velodyne.encode import RotatingSensor
from tests.conftest import REPO
from tests.test_assembly import wall_at
from tests.velodyne_data import CAPTURES, capture


@pytest.mark.parametrize("name", sorted(CAPTURES))
def test_every_real_capture_is_timed_as_the_model_it_was_recorded_with(name: str) -> None:
    model = model_from_timing(data_packets(capture(name))[:8])
    assert model is not None and model.name == CAPTURES[name]


@pytest.mark.parametrize("model", sorted(MODELS))
@pytest.mark.parametrize("mode", [ReturnModeByte.STRONGEST, ReturnModeByte.DUAL])
def test_each_model_and_return_mode_is_told_apart_by_its_packet_period(model: str, mode: int) -> None:
    sensor = RotatingSensor(MODELS[model], rpm=600, return_mode=mode)
    payloads = [p for _, p in sensor.packets(wall_at(10.0), 1000.0, 8)]
    detected = model_from_timing(payloads)
    assert detected is not None and detected.name == model


def test_the_product_id_21_vlp16_decodes_as_a_vlp16_with_a_warning() -> None:
    report: dict = {}
    scans = list(decode_capture(capture("vlp16_rustlidar_productid21.pcap"), "auto", report=report))
    assert report["model"] == "VLP-16"
    assert len(report["warnings"]) == 1 and "0x21" in report["warnings"][0]
    z = np.concatenate([s.points.xyz[:, 2] for s in scans])
    assert np.median(z) > -3.0  # as an HDL-32E its points lay 25 m under the ground
    assert max(s.points.ring.max() for s in scans) == 15


def test_decode_json_names_the_model_and_the_warnings() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "arcas", "decode", str(capture("vlp16_rustlidar_productid21.pcap")), "--json"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["model"] == "VLP-16" and result["revolutions"] >= 1 and result["points"] > 10_000
    assert result["warnings"] and "WARNING" in done.stderr  # said loudly, at the default level


def _two_sensor_capture(path) -> int:
    """A pcap of two VLP-16s (other source addresses, other rotor phases), their packets interleaved."""
    from simulator.outputs import PcapWriter

    streams = []
    for ip, start_az in (("192.168.1.201", 0.0), ("192.168.1.202", 170.0)):
        sensor = RotatingSensor(MODELS["VLP-16"], rpm=600, start_azimuth_deg=start_az)
        count = int(sensor.packets_per_revolution * 3.5)
        streams += [
            (t, ip, p) for t, p in sensor.packets(wall_at(8.0), 5000.0 + 0.0003 * (ip[-1] == "2"), count)
        ]
    writer = PcapWriter(path)
    for t, ip, payload in sorted(streams, key=lambda s: s[0]):
        writer.write(payload, t, source_ip=ip)
    writer.close()
    return len(streams) // 2


def test_a_capture_of_two_sensors_is_decoded_as_two_streams(tmp_path) -> None:
    from services.lidar_ingest.offline import capture_sources
    from services.lidar_ingest.sources import replay

    path = tmp_path / "two.pcap"
    per_sensor = _two_sensor_capture(path)
    found = capture_sources(path)
    assert sorted(ip for ip, _, _ in found) == ["192.168.1.201", "192.168.1.202"]
    for ip, port, n in found:
        assert n == per_sensor
        rejected: Counter = Counter()
        scans = list(decode_capture(path, "auto", rejections=rejected, source=(ip, port)))
        assert sum(s.complete for s in scans) >= 2 and "out_of_order" not in rejected
    done = subprocess.run(
        [sys.executable, "-m", "arcas", "decode", str(path), "--json"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    result = json.loads(done.stdout)
    assert len(result["sources"]) == 2 and any("2 sensors" in w for w in result["warnings"])
    # The service's replay keeps to the first sensor and counts the other's datagrams.
    reasons: Counter = Counter()
    kept = list(replay(path, lambda reason: reasons.update([reason]), speed=0, one_source=True))
    assert len(kept) == per_sensor and reasons["foreign_source"] == per_sensor
