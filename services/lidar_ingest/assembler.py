"""Packets to revolutions: cut at a rotor azimuth, robust to loss, jumps and stalls.

A revolution holds the points whose rotor phase ``(rotation − cut) mod 360°`` runs once from 0 to 360°.
The packet that straddles the cut is decoded once and split: points before the cut end this
revolution, points after it start the next. A revolution also ends, marked incomplete, when packets
stop for ``max_packet_gap_s``, when it has lasted ``max_revolution_s`` (so a stalled or jumping
stream never produces a scan longer than one turn), or when time runs backwards. A packet whose phase
steps back by less than half a turn is out of order and is refused (counted by the caller) — unless its
time is well after the last packet's: then packets were lost (a burst longer than half a turn ends
with the rotor behind where it stopped) and the stream resumes with a new revolution. Packets lost
are counted from the time gap (``lost_packets``), apart from those truly out of order.

Coverage is the fraction of 1° rotor bins swept by the revolution's firing blocks, so it does not
depend on what the lasers hit; a revolution is complete when coverage is at least
``complete_coverage`` and no guard cut it short.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.lidar_ingest.decoder import AZIMUTH_UNITS, DecodedPoints, PacketHeader, decode
from shared.velodyne import PACKET_DTYPE, LaserModel, ReturnModeByte

HALF_TURN = AZIMUTH_UNITS // 2
COVERAGE_BIN = 100  # 1°


@dataclass
class Scan:
    points: DecodedPoints
    scan_index: int
    start_s: float
    end_s: float
    coverage: float
    complete: bool
    packets: int
    return_mode: str


@dataclass
class _Revolution:
    payloads: list[bytes] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    head: bool = False  # the first packet straddled the previous cut: keep only its points after the cut
    last_phase0: int = -1
    modes: set[int] = field(default_factory=set)


class ScanAssembler:
    def __init__(
        self,
        model: LaserModel,
        cut_azimuth_deg: float = 0.0,
        min_range_m: float = 0.3,
        max_range_m: float | None = None,
        max_revolution_s: float = 0.25,
        max_packet_gap_s: float = 0.1,
        complete_coverage: float = 0.995,
    ) -> None:
        self.model = model
        self.cut = round(cut_azimuth_deg * 100) % AZIMUTH_UNITS
        self.min_range_m = min_range_m
        self.max_range_m = max_range_m
        self.max_revolution_s = max_revolution_s
        self.max_packet_gap_s = max_packet_gap_s
        self.complete_coverage = complete_coverage
        self.scans_emitted = 0
        self.lost_packets = 0
        self._period_s: float | None = None
        self._longest_s = max_revolution_s
        self._block_period_s = model.block_period_s
        self._packet_period_s = model.packet_period_s
        self._rev = _Revolution()

    def push(self, payload: bytes, first_firing_s: float, header: PacketHeader) -> tuple[list[Scan], bool]:
        """Add one validated data packet (``header`` from ``packet_header``). Returns the revolutions it
        completed, and False if it was refused as out of order (or a duplicate)."""
        phase0 = (header.first_azimuth - self.cut) % AZIMUTH_UNITS
        phase_last = (header.last_azimuth - self.cut) % AZIMUTH_UNITS
        dual = header.return_mode == ReturnModeByte.DUAL
        sweep = (phase_last - phase0) % AZIMUTH_UNITS  # first block to last block of this packet
        rev = self._rev
        step = phase0 - rev.last_phase0 if rev.last_phase0 >= 0 else 1
        period = self._packet_period_s / (2 if dual else 1)
        gap = first_firing_s - rev.times[-1] if rev.times else 0.0
        resumed = False
        if -HALF_TURN <= step <= 0:
            if gap <= 1.5 * period:  # no later than the next packet would be: reordered or a duplicate
                return [], False
            resumed = True  # the rotor went on while packets were lost
        if gap > 1.5 * period:
            self.lost_packets += round(gap / period) - 1
        self._track_period(sweep, dual)
        done: list[Scan] = []
        if rev.payloads:
            too_long = first_firing_s - rev.times[0] > self._longest_s
            if resumed or gap < -1e-3 or gap > self.max_packet_gap_s or too_long:
                done += self._emit(cut_short=True)
            elif step < -HALF_TURN:  # the cut fell between the previous packet and this one
                done += self._emit(cut_short=False)
        rev = self._rev
        rev.payloads.append(payload)
        rev.times.append(first_firing_s)
        rev.last_phase0 = phase0
        rev.modes.add(header.return_mode)
        # The packet's firings sweep from its first block to one block step past its last.
        columns = 6 if dual else 12
        if phase0 + sweep + sweep / (columns - 1) >= AZIMUTH_UNITS:
            done += self._emit(cut_short=False, split_last=True)
        return done, True

    def _track_period(self, sweep: int, dual: bool) -> None:
        """Smoothed time of one turn, from the rotation measured inside packets; it bounds a revolution to
        one measured turn plus one packet of slack (never more than ``max_revolution_s``)."""
        if sweep <= 0:
            return
        period = AZIMUTH_UNITS / sweep * (5 if dual else 11) * self._block_period_s
        self._period_s = period if self._period_s is None else 0.9 * self._period_s + 0.1 * period
        self._longest_s = min(self.max_revolution_s, 1.02 * self._period_s + self._packet_period_s)

    def flush(self) -> list[Scan]:
        """Emit what is buffered (end of stream), as an incomplete revolution."""
        return self._emit(cut_short=True) if self._rev.payloads else []

    def _emit(self, cut_short: bool, split_last: bool = False) -> list[Scan]:
        rev = self._rev
        self._rev = _Revolution()
        raw = np.frombuffer(b"".join(rev.payloads), PACKET_DTYPE)
        block_phase = (raw["blocks"]["azimuth"].astype(np.int32) - self.cut) % AZIMUTH_UNITS  # (N, 12)
        keep_from = np.zeros(len(raw), np.int32)
        keep_below = np.full(len(raw), AZIMUTH_UNITS + 1, np.int32)
        if rev.head:  # its points before the cut went to the previous revolution
            keep_below[0] = block_phase[0, 0]
        if split_last:  # its points after the cut start the next revolution
            keep_from[-1] = block_phase[-1, 0]
            # last_phase0 stays unset: the head's own first block lies before the cut, not after it
            self._rev = _Revolution(
                payloads=[rev.payloads[-1]], times=[rev.times[-1]], head=True, modes={rev.payloads[-1][1204]}
            )
        points = decode(
            raw,
            np.asarray(rev.times),
            self.model,
            self.min_range_m,
            self.max_range_m,
            self.cut,
            keep_from,
            keep_below,
        )
        swept = (block_phase >= keep_from[:, None]) & (block_phase < keep_below[:, None])
        coverage = len(np.unique(block_phase[swept] // COVERAGE_BIN)) / (AZIMUTH_UNITS // COVERAGE_BIN)
        start = float(points.time_s.min()) if len(points) else rev.times[0]
        end = float(points.time_s.max()) if len(points) else rev.times[-1]
        scan = Scan(
            points=points,
            scan_index=self.scans_emitted,
            start_s=start,
            end_s=end,
            coverage=min(1.0, coverage),
            complete=(not cut_short) and coverage >= self.complete_coverage,
            packets=len(rev.payloads),
            return_mode=_mode_name(rev.modes),
        )
        self.scans_emitted += 1
        return [scan]


def _mode_name(modes: set[int]) -> str:
    if ReturnModeByte.DUAL in modes:
        return "dual"
    if modes == {int(ReturnModeByte.LAST)}:
        return "last"
    return "strongest"
