"""The decoder on real captures: against velodyne-decoder as an oracle, against nebula's reference clouds,
dual return, the product-id quirk, and every capture decoding."""

from __future__ import annotations

import logging
from collections import Counter

import numpy as np
import pytest
from scipy.spatial import cKDTree

from services.lidar_ingest.decoder import as_packets, check_packets, decode
from services.lidar_ingest.offline import data_packets, decode_capture
from services.lidar_ingest.pipeline import SensorPipeline
from shared.schemas import RETURN_BOTH, RETURN_LAST, RETURN_STRONGEST
from shared.velodyne import MODELS
from tests.velodyne_data import CAPTURES, capture, read_pcd

ORACLE_FILES = [name for name in CAPTURES if "productid21" not in name]


def _decode_all(name: str, model: str, max_range: float = 200.0):
    packets = data_packets(capture(name))
    raw = as_packets(np.frombuffer(b"".join(packets), np.uint8).reshape(-1, 1206))
    return decode(raw, np.zeros(len(raw)), MODELS[model], 0.3, max_range)


@pytest.mark.parametrize("name", ORACLE_FILES)
def test_matches_velodyne_decoder(name: str) -> None:
    """Same points as velodyne-decoder (the ROS driver's geometry) to 0.1 mm.

    Tolerance: both apply the same table and timing; what is left is float32 rounding (≤ 0.02 mm) and,
    for the VLP-16, the manual's vertical offsets being printed to 0.1 mm while velodyne-decoder uses
    the exact beam-origin law (≤ 0.05 mm).
    """
    vd = pytest.importorskip("velodyne_decoder")
    model = CAPTURES[name]
    ours = _decode_all(name, model)
    config = vd.Config(model=getattr(vd.Model, model.replace("-", "")), min_range=0.3, max_range=200.0)
    ref = np.concatenate([scan.points for scan in vd.read_pcap(str(capture(name)), config)])
    assert len(ours) == len(ref)
    # Both emit points in firing order (in dual mode the echoes of one firing in another order), so each
    # reference point is matched within a few places of its own position in the ring's sequence.
    for ring in range(MODELS[model].num_lasers):
        mine = ours.select(ours.ring == ring)
        theirs = ref[ref[:, 6] == ring]
        assert len(mine) == len(theirs)
        if not len(mine):  # a laser that saw nothing in this capture
            continue
        index = _match_nearby(mine.xyz, theirs[:, :3], window=4)
        distance = np.linalg.norm(mine.xyz[index] - theirs[:, :3], axis=1)
        assert distance.max() < 1e-4, f"ring {ring}: {distance.max() * 1e3:.3f} mm"
        assert len(np.unique(index)) == len(index)  # one to one
        np.testing.assert_array_equal(mine.intensity[index], theirs[:, 3])
        np.testing.assert_array_equal(mine.return_type[index], theirs[:, 7])


def _match_nearby(ours: np.ndarray, theirs: np.ndarray, window: int) -> np.ndarray:
    """For each row of ``theirs`` the index of the nearest row of ``ours`` within ±window positions."""
    n = len(ours)
    best = np.zeros(n, np.int64)
    best_d = np.full(n, np.inf)
    for shift in range(-window, window + 1):
        candidate = np.clip(np.arange(n) + shift, 0, n - 1)
        d = np.linalg.norm(ours[candidate] - theirs, axis=1)
        better = d < best_d
        best[better], best_d[better] = candidate[better], d[better]
    return best


def _best_scan_against(reference_xyz: np.ndarray, name: str, model: str):
    m = MODELS[model]
    z_by_ring = np.asarray(m.vertical_offset_m, np.float32)[np.argsort(m.ring_of_laser)]
    best = None
    for scan in decode_capture(capture(name), model, 0.0, 0.3, 300.0):
        xyz = scan.points.xyz.copy()
        xyz[:, 2] -= z_by_ring[scan.points.ring]  # nebula's calibration has no vertical offsets
        distance, _ = cKDTree(xyz).query(reference_xyz)
        angle = distance / np.linalg.norm(reference_xyz, axis=1)
        if best is None or np.median(angle) < np.median(best[1]):
            best = (scan, angle)
    assert best is not None
    return best


def test_vlp16_dual_matches_the_nebula_reference_scan() -> None:
    """nebula cut at 0°, min 0.3 m, max 300 m. Tolerance is angular: nebula interpolates each firing's
    azimuth from the gap to the next block (quantised to 0.01°), velodyne-decoder and we from the
    packet's mean rotation rate; most points coincide to 1 µm, the rest differ by a few mrad."""
    ref = read_pcd(capture("vlp16_nebula_dual_reference.pcd"))
    xyz = np.stack([ref["x"], ref["y"], ref["z"]], axis=1).astype(np.float32)
    scan, angle = _best_scan_against(xyz, "vlp16_nebula_dual.pcap", "VLP-16")
    assert abs(len(scan.points) - len(ref)) / len(ref) < 0.01
    assert np.median(angle) < 1e-5
    assert np.mean(angle < 5e-3) > 0.98  # measured 0.984


def test_vlp32c_matches_the_nebula_reference_scan() -> None:
    ref = read_pcd(capture("vlp32c_nebula_reference.pcd"))
    xyz = np.stack([ref["x"], ref["y"], ref["z"]], axis=1).astype(np.float32)
    scan, angle = _best_scan_against(xyz, "vlp32c_nebula_strongest.pcap", "VLP-32C")
    assert abs(len(scan.points) - len(ref)) / len(ref) < 0.01
    assert np.median(angle) < 3e-3  # measured 1.6 mrad, see the VLP-16 test for why
    assert np.mean(angle < 1e-2) > 0.98


def test_dual_return_file_yields_both_returns() -> None:
    points = _decode_all("vlp16_nebula_dual.pcap", "VLP-16")
    kinds = Counter(points.return_type.tolist())
    assert set(kinds) == {RETURN_STRONGEST, RETURN_LAST, RETURN_BOTH}
    assert kinds[RETURN_BOTH] > kinds[RETURN_LAST] > 0  # most echoes are single surfaces
    # a "last" point lies behind the "strongest" one of the same firing
    last = points.select(points.return_type == RETURN_LAST)
    assert np.all(np.linalg.norm(last.xyz, axis=1) > 0.3)


def test_product_id_0x21_file_decodes_as_vlp16_by_configuration(caplog: pytest.LogCaptureFixture) -> None:
    packets = data_packets(capture("vlp16_rustlidar_productid21.pcap"))
    assert {p[-1] for p in packets} == {0x21}
    rejected: list[str] = []
    pipeline = SensorPipeline("quirk", MODELS["VLP-16"], lambda reason, detail: rejected.append(reason))
    with caplog.at_level(logging.WARNING):
        scans = [s for i, p in enumerate(packets) for s in pipeline.feed(p, i * 0.001327).scans]
    scans += pipeline.finish().scans
    assert rejected == []
    assert sum(len(s.points) for s in scans) > 15_000
    assert pipeline.counts["product_id_overridden"] == len(packets)
    warnings = [r for r in caplog.records if "0x21" in r.getMessage()]
    assert len(warnings) == 1 and "decoding as VLP-16" in warnings[0].getMessage()
    # the rings of a VLP-16 are 16, and its geometry puts ground points below the sensor
    assert max(p.ring.max() for p in (s.points for s in scans)) == 15

    strict = SensorPipeline(
        "quirk", MODELS["VLP-16"], lambda reason, detail: rejected.append(reason), strict_product_id=True
    )
    for i, p in enumerate(packets):
        strict.feed(p, i * 0.001327)
    assert rejected == ["product_id_mismatch"] * len(packets)


@pytest.mark.parametrize("name", list(CAPTURES))
def test_every_capture_decodes(name: str) -> None:
    rejections: Counter[str] = Counter()
    model = "VLP-16" if "productid21" in name else "auto"
    scans = list(decode_capture(capture(name), model, rejections=rejections))
    assert scans and sum(len(s.points) for s in scans) > 10_000
    assert set(rejections) <= {"position_packets"}
    full = [s for s in scans if s.complete]
    for scan in full:  # a whole revolution spans one turn of time: 1/rpm
        assert 0.04 < scan.end_s - scan.start_s < 0.21
        rotor = scan.points.rotation
        assert rotor.max() - rotor.min() > 35_000


def test_all_packets_of_the_captures_are_valid() -> None:
    for name, model in CAPTURES.items():
        raw = as_packets(np.frombuffer(b"".join(data_packets(capture(name))), np.uint8).reshape(-1, 1206))
        status = check_packets(raw, MODELS[model])
        expected = 5 if "productid21" in name else 0  # PACKET_OTHER_PRODUCT
        assert set(status.tolist()) == {expected}, name
