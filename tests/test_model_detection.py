"""An "auto" sensor's model comes from what its packets are, not only from their product byte."""

from __future__ import annotations

import json
import subprocess
import sys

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
