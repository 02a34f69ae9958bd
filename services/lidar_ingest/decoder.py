"""Velodyne 16/32-beam data packets to points: validation and one vectorised decode per revolution.

Geometry follows the manuals and the ROS velodyne driver (and so ``velodyne-decoder``):

* each point's azimuth is its block azimuth advanced by the packet's mean rotation rate over the
  laser's firing-time offset (so every laser of every firing sequence gets its own azimuth), rounded
  to 0.01° and looked up in a sin/cos table of that resolution;
* x = r·cos(el)·cos(az'), y = −r·cos(el)·sin(az'), z = r·sin(el) + vertical offset, where az' adds the
  laser's azimuth offset: x forward at azimuth 0, y left, z up;
* in dual-return mode blocks come in pairs sharing one firing: even blocks hold the last return, odd
  ones the strongest (or, when both are the same echo, the second strongest). An echo that is both the
  strongest and the last is emitted once, as ``RETURN_BOTH``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from shared.schemas.lidar import RETURN_BOTH, RETURN_LAST, RETURN_STRONGEST
from shared.velodyne import (
    BLOCK_FLAG,
    BLOCKS_PER_PACKET,
    CHANNELS_PER_BLOCK,
    DATA_PACKET_BYTES,
    PACKET_DTYPE,
    LaserModel,
    ReturnModeByte,
)
from shared.velodyne.packet import MAX_AZIMUTH
from shared.velodyne.tables import PRODUCT_IDS

AZIMUTH_UNITS = 36000  # 0.01° per unit

# sin/cos of every azimuth unit, float32 like the reference decoders
_AZ_RAD = np.deg2rad(np.arange(AZIMUTH_UNITS, dtype=np.float64) / 100.0)
COS_TABLE = np.cos(_AZ_RAD).astype(np.float32)
SIN_TABLE = np.sin(_AZ_RAD).astype(np.float32)


class PacketRejection:
    """Reasons a datagram is refused (rejection counter names)."""

    WRONG_SIZE = "wrong_size"
    BAD_BLOCK_FLAG = "bad_block_flag"
    BAD_AZIMUTH = "azimuth_out_of_range"
    UNKNOWN_RETURN_MODE = "unknown_return_mode"
    UNKNOWN_PRODUCT = "unknown_product_id"
    WRONG_PRODUCT = "product_id_mismatch"
    OUT_OF_ORDER = "out_of_order"


# Status codes of ``packet_status``, in the order they are checked.
(
    PACKET_OK,
    PACKET_BAD_FLAG,
    PACKET_BAD_AZIMUTH,
    PACKET_BAD_MODE,
    PACKET_UNKNOWN_PRODUCT,
    PACKET_OTHER_PRODUCT,
) = range(6)
STATUS_REASON = {
    PACKET_BAD_FLAG: PacketRejection.BAD_BLOCK_FLAG,
    PACKET_BAD_AZIMUTH: PacketRejection.BAD_AZIMUTH,
    PACKET_BAD_MODE: PacketRejection.UNKNOWN_RETURN_MODE,
    PACKET_UNKNOWN_PRODUCT: PacketRejection.UNKNOWN_PRODUCT,
    PACKET_OTHER_PRODUCT: PacketRejection.WRONG_PRODUCT,
}
_RETURN_MODES = frozenset(int(m) for m in ReturnModeByte)
# flag and azimuth of each of the 12 blocks, in one C-level read (this runs for every packet)
_BLOCK_HEADERS = struct.Struct("<" + "HH96x" * BLOCKS_PER_PACKET)


class PacketHeader(NamedTuple):  # a tuple: built for every packet, so cheap to make
    status: int
    first_azimuth: int  # 0.01°, block 0
    last_azimuth: int  # 0.01°, block 11
    return_mode: int


def packet_header(payload: bytes, model: LaserModel) -> PacketHeader:
    """Validate one 1206-byte data packet against ``model`` and read what the assembler needs."""
    fields = _BLOCK_HEADERS.unpack_from(payload)
    flags, azimuths = fields[0::2], fields[1::2]
    mode, product = payload[1204], payload[1205]
    if flags.count(BLOCK_FLAG) != BLOCKS_PER_PACKET:
        status = PACKET_BAD_FLAG
    elif max(azimuths) > MAX_AZIMUTH:
        status = PACKET_BAD_AZIMUTH
    elif mode not in _RETURN_MODES:
        status = PACKET_BAD_MODE
    elif product != model.product_id:
        status = PACKET_OTHER_PRODUCT if product in PRODUCT_IDS else PACKET_UNKNOWN_PRODUCT
    else:
        status = PACKET_OK
    return PacketHeader(status, azimuths[0], azimuths[-1], mode)


def packet_status(payload: bytes, model: LaserModel) -> int:
    """``PACKET_OK`` or the code of the first fault of one data packet."""
    return packet_header(payload, model).status


def check_packets(raw: np.ndarray, model: LaserModel) -> np.ndarray:
    """``packet_status`` of each packet of ``raw`` (PACKET_DTYPE, (N,))."""
    return np.array([packet_status(row.tobytes(), model) for row in np.atleast_1d(raw)], np.int8)


def as_packets(payloads: np.ndarray) -> np.ndarray:
    """View an (N, 1206) uint8 array as N structured packets without copying."""
    if payloads.ndim != 2 or payloads.shape[1] != DATA_PACKET_BYTES:
        raise ValueError(f"payloads must be (N, {DATA_PACKET_BYTES}) bytes, got {payloads.shape}")
    return np.ascontiguousarray(payloads).view(PACKET_DTYPE).reshape(len(payloads))


@dataclass
class DecodedPoints:
    """Points of several packets, in firing order. All arrays have one entry per point."""

    xyz: np.ndarray  # (M, 3) float32, m
    intensity: np.ndarray  # (M,) uint8
    ring: np.ndarray  # (M,) uint8
    azimuth: np.ndarray  # (M,) int32, 0.01° units, laser azimuth offset included (where the beam points)
    rotation: np.ndarray  # (M,) int32, 0.01° units, rotor position at the firing (where revolutions are cut)
    time_s: np.ndarray  # (M,) float64, absolute firing time
    return_type: np.ndarray  # (M,) uint8
    packet: np.ndarray  # (M,) int32, index of the packet the point came from

    def __len__(self) -> int:
        return len(self.ring)

    def select(self, mask: np.ndarray | slice) -> DecodedPoints:
        return DecodedPoints(
            self.xyz[mask],
            self.intensity[mask],
            self.ring[mask],
            self.azimuth[mask],
            self.rotation[mask],
            self.time_s[mask],
            self.return_type[mask],
            self.packet[mask],
        )


@dataclass(frozen=True)
class _Geometry:
    cos_el: np.ndarray  # (32,) float32 per channel
    sin_el: np.ndarray
    cos_off: np.ndarray
    sin_off: np.ndarray
    z_off: np.ndarray
    ring: np.ndarray
    azimuth_offset_cdeg: np.ndarray  # (32,) int32
    offsets_single: np.ndarray  # (12, 32) s
    offsets_dual: np.ndarray
    offsets32_single: np.ndarray  # the same in float32, for the azimuth advance
    offsets32_dual: np.ndarray


_GEOMETRY: dict[str, _Geometry] = {}


def _geometry(model: LaserModel) -> _Geometry:
    if model.name not in _GEOMETRY:
        laser = model.channel_laser
        el = np.deg2rad(np.asarray(model.elevation_deg, np.float64))[laser]
        off = np.deg2rad(np.asarray(model.azimuth_offset_deg, np.float64))[laser]
        _GEOMETRY[model.name] = _Geometry(
            cos_el=np.cos(el).astype(np.float32),
            sin_el=np.sin(el).astype(np.float32),
            cos_off=np.cos(off).astype(np.float32),
            sin_off=np.sin(off).astype(np.float32),
            z_off=np.asarray(model.vertical_offset_m, np.float32)[laser],
            ring=model.ring_of_laser[laser],
            azimuth_offset_cdeg=np.rint(np.asarray(model.azimuth_offset_deg) * 100).astype(np.int32)[laser],
            offsets_single=model.firing_offsets_s(dual=False),
            offsets_dual=model.firing_offsets_s(dual=True),
            offsets32_single=model.firing_offsets_s(dual=False).astype(np.float32),
            offsets32_dual=model.firing_offsets_s(dual=True).astype(np.float32),
        )
    return _GEOMETRY[model.name]


def decode(
    raw: np.ndarray,
    packet_times_s: np.ndarray,
    model: LaserModel,
    min_range_m: float = 0.3,
    max_range_m: float | None = None,
    cut: int = 0,
    keep_from: np.ndarray | None = None,
    keep_below: np.ndarray | None = None,
) -> DecodedPoints:
    """Decode N validated packets (PACKET_DTYPE) whose first firings happened at ``packet_times_s``.

    With ``keep_from`` / ``keep_below`` ((N,) int, 0.01°), packet p keeps only the points whose rotor
    phase ``(rotation − cut) mod 360°`` lies in [keep_from[p], keep_below[p]): how a revolution takes
    its share of the packets that straddle its cut.
    """
    n_packets = len(raw)
    keep_from = np.zeros(n_packets, np.int32) if keep_from is None else np.asarray(keep_from, np.int32)
    keep_below = (
        np.full(n_packets, AZIMUTH_UNITS + 1, np.int32)
        if keep_below is None
        else np.asarray(keep_below, np.int32)
    )
    g = _geometry(model)
    max_range_m = model.max_range_m if max_range_m is None else max_range_m
    data = np.ascontiguousarray(raw).view(np.uint8).reshape(len(raw), DATA_PACKET_BYTES)
    capacity = len(raw) * BLOCKS_PER_PACKET * CHANNELS_PER_BLOCK
    out = DecodedPoints(
        xyz=np.empty((capacity, 3), np.float32),
        intensity=np.empty(capacity, np.uint8),
        ring=np.empty(capacity, np.uint8),
        azimuth=np.empty(capacity, np.int32),
        rotation=np.empty(capacity, np.int32),
        time_s=np.empty(capacity, np.float64),
        return_type=np.empty(capacity, np.uint8),
        packet=np.empty(capacity, np.int32),
    )
    n = _decode_kernel(
        data,
        np.ascontiguousarray(packet_times_s, np.float64),
        g.offsets_single,
        g.offsets_dual,
        g.offsets32_single,
        g.offsets32_dual,
        g.cos_el,
        g.sin_el,
        g.cos_off,
        g.sin_off,
        g.z_off,
        g.ring,
        g.azimuth_offset_cdeg,
        COS_TABLE,
        SIN_TABLE,
        np.float32(model.distance_resolution_m),
        np.float32(min_range_m),
        np.float32(max_range_m),
        np.int32(cut),
        keep_from,
        keep_below,
        out.xyz,
        out.intensity,
        out.ring,
        out.azimuth,
        out.rotation,
        out.time_s,
        out.return_type,
        out.packet,
    )
    return out.select(slice(0, n))


@numba.njit(cache=True, nogil=True)
def _decode_kernel(
    data,
    packet_times,
    offsets_single,
    offsets_dual,
    offsets32_single,
    offsets32_dual,
    cos_el,
    sin_el,
    cos_off,
    sin_off,
    z_off,
    ring,
    az_off_cdeg,
    cos_table,
    sin_table,
    resolution,
    min_range,
    max_range,
    cut,
    keep_from,
    keep_below,
    xyz,
    intensity,
    ring_out,
    azimuth_out,
    rotation_out,
    time_out,
    return_type,
    packet_out,
):  # pragma: no cover - compiled
    n = 0
    for p in range(data.shape[0]):
        pkt = data[p]
        mode = pkt[1204]
        dual = mode == 0x39
        offsets = offsets_dual if dual else offsets_single
        az_first = np.int32(pkt[2]) | (np.int32(pkt[3]) << 8)
        az_last = np.int32(pkt[1102]) | (np.int32(pkt[1103]) << 8)
        offsets32 = offsets32_dual if dual else offsets32_single
        # float32 like the reference decoders, so half-way azimuths round the same way
        rate = np.float32((az_last - az_first) % 36000) / (offsets32[11, 0] - offsets32[0, 0])
        single_type = RETURN_LAST if mode == 0x38 else RETURN_STRONGEST
        for b in range(12):
            base = b * 100
            block_az = np.int32(pkt[base + 2]) | (np.int32(pkt[base + 3]) << 8)
            t0 = offsets32[b, 0]
            for c in range(32):
                o = base + 4 + 3 * c
                raw_distance = np.int32(pkt[o]) | (np.int32(pkt[o + 1]) << 8)
                if raw_distance == 0:
                    continue
                rtype = single_type
                if dual:
                    if b % 2 == 0:
                        o2 = o + 100  # the strongest block of this pair
                        same = raw_distance == (np.int32(pkt[o2]) | (np.int32(pkt[o2 + 1]) << 8))
                        rtype = RETURN_BOTH if same else RETURN_LAST
                    else:
                        o1 = o - 100
                        if raw_distance == (np.int32(pkt[o1]) | (np.int32(pkt[o1 + 1]) << 8)):
                            continue  # already emitted from the last-return block as "both"
                        rtype = RETURN_STRONGEST
                r = np.float32(raw_distance) * resolution
                if r < min_range or r > max_range:
                    continue
                advanced = np.float32(block_az) + rate * (offsets32[b, c] - t0) + np.float32(36000.0)
                az = np.int32(np.floor(np.float64(advanced) + 0.5)) % 36000
                phase = (az - cut) % 36000
                if phase < keep_from[p] or phase >= keep_below[p]:
                    continue
                ca = cos_table[az]
                sa = sin_table[az]
                cos_rot = ca * cos_off[c] - sa * sin_off[c]
                sin_rot = sa * cos_off[c] + ca * sin_off[c]
                xy = r * cos_el[c]
                xyz[n, 0] = xy * cos_rot
                xyz[n, 1] = -xy * sin_rot
                xyz[n, 2] = r * sin_el[c] + z_off[c]
                intensity[n] = pkt[o + 2]
                ring_out[n] = ring[c]
                azimuth_out[n] = (az + az_off_cdeg[c]) % 36000
                rotation_out[n] = az
                time_out[n] = packet_times[p] + offsets[b, c]
                return_type[n] = rtype
                packet_out[n] = p
                n += 1
    return n
