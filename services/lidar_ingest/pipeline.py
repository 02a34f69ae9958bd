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
from shared.velodyne import (
    DATA_PACKET_BYTES,
    MODELS,
    POSITION_PACKET_BYTES,
    LaserModel,
    ReturnModeByte,
    model_for_product,
)

log = logging.getLogger(__name__)

Reject = Callable[[str, str], None]


@dataclass
class Output:
    scans: list[Scan] = field(default_factory=list)
    batch: tuple[list[bytes], list[float]] | None = None


_NOTHING = Output()

DETECT_FROM_PACKETS = 8  # data packets looked at before an "auto" sensor's model is decided


def model_from_timing(payloads: list[bytes]) -> LaserModel | None:
    """The model whose packet period (in this return mode) the packets' device clock shows, or None.

    A VLP-16 packet spans 1,327 µs in single-return mode, a VLP-32C 664 µs, an HDL-32E 553 µs (dual
    return: half): far enough apart that the median step of a few packets tells them apart whatever
    the product byte says (some VLP-16 firmware says 0x21, the HDL-32E's).
    """
    if len(payloads) < 2:
        return None
    stamps = np.array([int.from_bytes(p[1200:1204], "little") for p in payloads], dtype=np.int64)
    step_s = float(np.median(np.diff(stamps) % 3_600_000_000)) * 1e-6  # µs past the hour, wrapped
    dual = payloads[-1][1204] == ReturnModeByte.DUAL
    for model in MODELS.values():
        period = model.packet_period_s / (2 if dual else 1)
        if abs(step_s - period) < 0.1 * period:
            return model
    return None


class SensorPipeline:
    """Validates, assembles and batches the packets of one sensor.

    ``model`` None means "detect": from the first packets' timing (``model_from_timing``), else their
    product byte, with a warning when the two disagree; a configured model decodes packets whose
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
        self.warnings: list[str] = []  # said once each, also logged at WARNING
        self._first: list[tuple[bytes, float]] = []  # an "auto" sensor's packets until its model is known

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
            self._first.append((payload, stamp_s))
            if len(self._first) < DETECT_FROM_PACKETS:
                return out
            return self._detect()
        return self._feed_data(payload, stamp_s)

    def _detect(self) -> Output:
        """Decide an "auto" sensor's model from its first packets, then feed them."""
        first, self._first = self._first, []
        payloads = [p for p, _ in first]
        said = model_for_product(payloads[-1][-1])
        timed = model_from_timing(payloads)
        detected = timed or said
        if detected is None:
            for payload, _ in first:
                self._reject(PacketRejection.UNKNOWN_PRODUCT, f"product byte 0x{payload[-1]:02x}")
            return _NOTHING
        if timed is not None and said is not timed:
            self._warn(
                f"{self.sensor_id}: packets say product 0x{payloads[-1][-1]:02x} "
                f"({said.name if said else 'unknown'}) but their timing is a {timed.name}'s: "
                f"decoding as {timed.name}"
            )
            self._configured = True  # the product byte is known to be wrong: decode, count, go on
            self._warned_product = True  # said here, once
        self.model = detected
        self.assembler = ScanAssembler(detected, **self._assembler_args)  # type: ignore[arg-type]
        log.info("%s: detected %s", self.sensor_id, detected.name)
        outs = [self._feed_data(payload, stamp) for payload, stamp in first]
        outs.append(Output(batch=self.take_batch()))
        scans = [scan for o in outs for scan in o.scans]
        batches = [o.batch for o in outs if o.batch is not None]
        batch = ([p for b in batches for p in b[0]], [t for b in batches for t in b[1]]) if batches else None
        return Output(scans=scans, batch=batch) if scans or batch else _NOTHING

    def _warn(self, text: str) -> None:
        if text not in self.warnings:
            self.warnings.append(text)
            log.warning("%s", text)

    def _feed_data(self, payload: bytes, stamp_s: float) -> Output:
        out = _NOTHING
        assert self.model is not None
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
        early = self._detect() if self._first else _NOTHING  # fewer packets than it takes to decide
        out = Output(scans=list(early.scans), batch=early.batch or self.take_batch())
        if self.assembler is not None:
            out.scans = self.assembler.flush()
            for scan in out.scans:
                self.counts["revolutions"] += 1
                self.counts["incomplete_revolutions"] += not scan.complete
        return out


def scan_points(scan: Scan) -> np.ndarray:
    """A revolution's points as the cloud message carries them (``POINT_DTYPE``, times from its start)."""
    p = scan.points
    points = np.empty(len(p), POINT_DTYPE)
    points["x"], points["y"], points["z"] = p.xyz[:, 0], p.xyz[:, 1], p.xyz[:, 2]
    points["intensity"] = p.intensity
    points["ring"] = p.ring
    points["return_type"] = p.return_type
    points["azimuth_deg"] = p.azimuth / 100.0
    points["time_s"] = p.time_s - scan.start_s
    return points


def scan_to_cloud(scan: Scan, sensor_id: str, model: LaserModel, pose: Pose) -> PointCloud:
    points = scan_points(scan)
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
