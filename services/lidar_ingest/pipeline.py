"""One sensor's path from datagrams to revolutions and packet batches. No I/O: the service feeds it.

Bad input never stops the stream: each refused datagram is reported once through ``reject(reason,
detail)`` and the next one is processed as usual; a refused packet never reaches a revolution, so it
cannot corrupt a neighbouring scan.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services.lidar_ingest.assembler import Scan, ScanAssembler
from services.lidar_ingest.decoder import (
    PACKET_OK,
    PACKET_OTHER_PRODUCT,
    PACKET_UNKNOWN_PRODUCT,
    STATUS_REASON,
    PacketRejection,
    packet_header,
)
from shared.schemas import POINT_DTYPE, PacketBatch, PointCloud, Pose
from shared.velodyne import DATA_PACKET_BYTES, MODELS, POSITION_PACKET_BYTES, LaserModel, model_for_product

log = logging.getLogger(__name__)

Reject = Callable[[str, str], None]


@dataclass
class Output:
    scans: list[Scan] = field(default_factory=list)
    batch: tuple[list[bytes], list[float]] | None = None


_NOTHING = Output()


class SensorPipeline:
    """Validates, assembles and batches the packets of one sensor.

    ``model`` None means "detect from the product byte"; a configured model decodes packets whose
    product byte disagrees (some firmware reports a wrong id) unless ``strict_product_id``.
    """

    def __init__(
        self,
        sensor_id: str,
        model: LaserModel | None,
        reject: Reject,
        *,
        strict_product_id: bool = False,
        cut_azimuth_deg: float = 0.0,
        min_range_m: float = 0.3,
        max_range_m: float | None = None,
        packets_per_batch: int = 32,
        batch_max_age_s: float = 0.05,
        max_revolution_s: float = 0.25,
    ) -> None:
        self.sensor_id = sensor_id
        self.model = model
        self._configured = model is not None
        self.strict_product_id = strict_product_id
        self._reject = reject
        self._assembler_args = dict(
            cut_azimuth_deg=cut_azimuth_deg,
            min_range_m=min_range_m,
            max_range_m=max_range_m,
            max_revolution_s=max_revolution_s,
        )
        self.assembler = ScanAssembler(model, **self._assembler_args) if model else None  # type: ignore[arg-type]
        self.packets_per_batch = packets_per_batch
        self.batch_max_age_s = batch_max_age_s
        self._batch: list[bytes] = []
        self._batch_stamps: list[float] = []
        self.counts = {
            "datagrams": 0,
            "data_packets": 0,
            "position_packets": 0,
            "revolutions": 0,
            "incomplete_revolutions": 0,
            "product_id_overridden": 0,
            "lost_packets": 0,
        }
        self._warned_product = False

    def feed(self, payload: bytes, stamp_s: float) -> Output:
        """One datagram whose first firing happened at ``stamp_s``."""
        self.counts["datagrams"] += 1
        out = _NOTHING  # most packets complete nothing: share one empty result
        if len(payload) == POSITION_PACKET_BYTES:
            self.counts["position_packets"] += 1
            return out
        if len(payload) != DATA_PACKET_BYTES:
            self._reject(PacketRejection.WRONG_SIZE, f"{len(payload)}-byte datagram, data packets are 1206")
            return out
        if self.model is None:
            detected = model_for_product(payload[-1])
            if detected is None:
                self._reject(PacketRejection.UNKNOWN_PRODUCT, f"product byte 0x{payload[-1]:02x}")
                return out
            self.model = detected
            self.assembler = ScanAssembler(detected, **self._assembler_args)  # type: ignore[arg-type]
            log.info("%s: detected %s from the product byte", self.sensor_id, detected.name)
        header = packet_header(payload, self.model)
        status = header.status
        if status in (PACKET_OTHER_PRODUCT, PACKET_UNKNOWN_PRODUCT):
            if self.strict_product_id or not self._configured:
                self._reject(
                    STATUS_REASON[status],
                    f"product byte 0x{payload[-1]:02x}, expected "
                    f"0x{self.model.product_id:02x} ({self.model.name})",
                )
                return out
            self.counts["product_id_overridden"] += 1
            if not self._warned_product:
                self._warned_product = True
                said = model_for_product(payload[-1])
                log.warning(
                    "%s: packets say product 0x%02x (%s) but the sensor is configured as %s; decoding as %s "
                    "(known firmware quirk; set strict_product_id to refuse such packets)",
                    self.sensor_id,
                    payload[-1],
                    said.name if said else "unknown",
                    self.model.name,
                    self.model.name,
                )
        elif status != PACKET_OK:
            self._reject(STATUS_REASON[status], f"packet refused: {STATUS_REASON[status]}")
            return out
        assert self.assembler is not None
        scans, accepted = self.assembler.push(payload, stamp_s, header)
        if not accepted:
            self._reject(
                PacketRejection.OUT_OF_ORDER, "azimuth did not advance (reordered or duplicate packet)"
            )
            return out
        self.counts["data_packets"] += 1
        self.counts["lost_packets"] = self.assembler.lost_packets
        for scan in scans:
            self.counts["revolutions"] += 1
            self.counts["incomplete_revolutions"] += not scan.complete
        self._batch.append(payload)
        self._batch_stamps.append(stamp_s)
        if scans:
            out = Output(scans=scans)
        if (
            len(self._batch) >= self.packets_per_batch
            or scans
            or stamp_s - self._batch_stamps[0] >= self.batch_max_age_s
        ):
            out = Output(scans=scans, batch=self.take_batch())
        return out

    def take_batch(self) -> tuple[list[bytes], list[float]] | None:
        if not self._batch:
            return None
        batch = (self._batch, self._batch_stamps)
        self._batch, self._batch_stamps = [], []
        return batch

    def finish(self) -> Output:
        """End of stream: the last partial revolution and batch."""
        out = Output(batch=self.take_batch())
        if self.assembler is not None:
            out.scans = self.assembler.flush()
            for scan in out.scans:
                self.counts["revolutions"] += 1
                self.counts["incomplete_revolutions"] += not scan.complete
        return out


def scan_to_cloud(scan: Scan, sensor_id: str, model: LaserModel, pose: Pose) -> PointCloud:
    p = scan.points
    points = np.empty(len(p), POINT_DTYPE)
    points["x"], points["y"], points["z"] = p.xyz[:, 0], p.xyz[:, 1], p.xyz[:, 2]
    points["intensity"] = p.intensity
    points["ring"] = p.ring
    points["return_type"] = p.return_type
    points["azimuth_deg"] = p.azimuth / 100.0
    points["time_s"] = p.time_s - scan.start_s
    return PointCloud(
        stamp_s=scan.start_s,
        frame_id=sensor_id,
        sensor_id=sensor_id,
        model=model.name,  # type: ignore[arg-type]
        return_mode=scan.return_mode,  # type: ignore[arg-type]
        scan_index=scan.scan_index,
        end_stamp_s=scan.end_s,
        points=points,
        sensor_pose=pose,
        coverage=scan.coverage,
        complete=scan.complete,
        packets=scan.packets,
    )


def batch_message(
    sensor_id: str, model: LaserModel, payloads: list[bytes], stamps: list[float]
) -> PacketBatch:
    array = np.frombuffer(b"".join(payloads), np.uint8).reshape(len(payloads), DATA_PACKET_BYTES)
    return PacketBatch(
        stamp_s=stamps[-1],
        frame_id=sensor_id,
        sensor_id=sensor_id,
        model=model.name,  # type: ignore[arg-type]
        payloads=array,
        stamps_s=np.asarray(stamps, np.float64),
    )


def model_by_name(name: str) -> LaserModel | None:
    return None if name == "auto" else MODELS[name]
