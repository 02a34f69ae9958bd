"""Decoding a whole capture without a bus: what ``arcas decode`` and the decode benchmark run."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from services.lidar_ingest.assembler import Scan
from services.lidar_ingest.pipeline import SensorPipeline, model_by_name, scan_to_cloud
from services.lidar_ingest.sources import read_capture, replay
from shared.schemas import PointCloud, Pose
from shared.velodyne import DATA_PACKET_BYTES, LaserModel


def data_packets(path: Path, rejections: Counter[str] | None = None) -> list[bytes]:
    """The 1206-byte payloads of a capture, in order."""
    rejections = Counter() if rejections is None else rejections
    return [
        d.payload
        for d in read_capture(path, lambda reason: rejections.update([reason]))
        if len(d.payload) == DATA_PACKET_BYTES
    ]


def capture_sources(path: Path) -> list[tuple[str | None, int | None, int]]:
    """The sensors in a capture: (source address, destination port, data packets), busiest first."""
    counts: Counter[tuple[str | None, int | None]] = Counter(
        (d.source_ip, d.dst_port)
        for d in read_capture(path, lambda reason: None)
        if len(d.payload) == DATA_PACKET_BYTES
    )
    return [(ip, port, n) for (ip, port), n in counts.most_common()]


def decode_capture(
    path: Path,
    model: str = "auto",
    cut_azimuth_deg: float = 0.0,
    min_range_m: float = 0.3,
    max_range_m: float | None = None,
    rejections: Counter[str] | None = None,
    report: dict[str, object] | None = None,
    source: tuple[str | None, int | None] = (None, None),
) -> Iterator[Scan]:
    """Every revolution of a capture (of one ``source``: address, port), stamped in capture time (the
    first packet at its file time). ``report`` gets the ``model`` decoded with and the ``warnings``."""
    for scan, _ in _scans(path, model, cut_azimuth_deg, min_range_m, max_range_m, rejections, report, source):
        yield scan


def capture_clouds(path: Path, model: str = "auto", sensor_id: str = "capture") -> Iterator[PointCloud]:
    """Every revolution of a capture as the cloud ``lidar_ingest`` would publish (sensor frame = site
    frame), with the laser table the packets named."""
    for scan, laser in _scans(path, model, 0.0, 0.3, None, None):
        yield scan_to_cloud(scan, sensor_id, laser, Pose())


def _scans(
    path: Path,
    model: str,
    cut_azimuth_deg: float,
    min_range_m: float,
    max_range_m: float | None,
    rejections: Counter[str] | None,
    report: dict[str, object] | None = None,
    source: tuple[str | None, int | None] = (None, None),
) -> Iterator[tuple[Scan, LaserModel]]:
    rejections = Counter() if rejections is None else rejections
    pipeline = SensorPipeline(
        "capture",
        model_by_name(model),
        lambda reason, detail: rejections.update([reason]),
        cut_azimuth_deg=cut_azimuth_deg,
        min_range_m=min_range_m,
        max_range_m=max_range_m,
    )
    for payload, stamp in replay(
        path,
        lambda reason: rejections.update([reason]),
        speed=0,
        capture_time=True,
        source_ip=source[0],
        dst_port=source[1],
    ):
        for scan in pipeline.feed(payload, stamp).scans:
            assert pipeline.model is not None  # known once a data packet has been read
            yield scan, pipeline.model
    for scan in pipeline.finish().scans:
        assert pipeline.model is not None
        yield scan, pipeline.model
    rejections.update({k: v for k, v in pipeline.counts.items() if k == "position_packets" and v})
    if report is not None:
        report["model"] = pipeline.model.name if pipeline.model else None
        report["warnings"] = list(pipeline.warnings)
