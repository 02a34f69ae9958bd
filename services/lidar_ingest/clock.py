"""Absolute times for packets whose device clock counts microseconds past the top of the hour.

Live packets: the hour comes from the receive clock (nearest hour, so a packet stamped 59:59.9 and
received at 00:00.1 lands in the previous hour). When the sensor is not synchronised (no GPS/PTP, its
"hour" is arbitrary) its clock is re-based on the receive clock: the offset is the smallest
receive-minus-device difference seen (the least-delayed packet), allowed to rise slowly for drift.
Relative timing inside a revolution always comes from the device clock, which is exact.

Replayed captures: device time is unwrapped across hour roll-overs and shifted by a constant, so a
capture whose file timestamps are all identical still replays with correct timing.
"""

from __future__ import annotations

import math
from typing import Literal

HOUR_S = 3600.0
ClockMode = Literal["auto", "device", "receive"]


def device_time_near(timestamp_us: int, reference_s: float) -> float:
    """The absolute time ``timestamp_us`` past some hour that is nearest to ``reference_s``."""
    t = math.floor(reference_s / HOUR_S) * HOUR_S + timestamp_us * 1e-6
    if t - reference_s > HOUR_S / 2:
        t -= HOUR_S
    elif reference_s - t > HOUR_S / 2:
        t += HOUR_S
    return t


class LiveClock:
    """Stamps live packets: ``auto`` (device time, re-based if unsynchronised), ``device`` or ``receive``."""

    def __init__(self, mode: ClockMode = "auto", synced_within_s: float = 0.05, drift_s_per_s: float = 1e-3):
        self.mode = mode
        self.synced_within_s = synced_within_s
        self.drift_s_per_s = drift_s_per_s
        self.offset_s: float | None = None  # receive - device, smallest seen
        self._last_recv_s = 0.0

    @property
    def synchronised(self) -> bool:
        return self.offset_s is not None and abs(self.offset_s) <= self.synced_within_s

    def stamp(self, timestamp_us: int, recv_s: float) -> float:
        if self.mode == "receive":
            return recv_s
        device = device_time_near(timestamp_us, recv_s)
        if self.mode == "device":
            return device
        candidate = recv_s - device
        if self.offset_s is None or candidate < self.offset_s:
            self.offset_s = candidate
        else:  # let the estimate follow a slowly drifting device clock
            self.offset_s = min(
                candidate, self.offset_s + self.drift_s_per_s * max(0.0, recv_s - self._last_recv_s)
            )
        self._last_recv_s = recv_s
        return device if self.synchronised else device + self.offset_s


class ReplayClock:
    """Device time unwrapped across hours, shifted so the first packet lands on ``start_s``."""

    def __init__(self, start_s: float) -> None:
        self.start_s = start_s
        self._first_us: int | None = None
        self._hours = 0
        self._last_us = 0

    def stamp(self, timestamp_us: int) -> float:
        if self._first_us is None:
            self._first_us = self._last_us = timestamp_us
        if timestamp_us < self._last_us - 1_800_000_000:  # wrapped past the top of the hour
            self._hours += 1
        elif timestamp_us > self._last_us + 1_800_000_000:  # a late packet from before the wrap
            return self.start_s + (timestamp_us - self._first_us) * 1e-6 + (self._hours - 1) * HOUR_S
        self._last_us = timestamp_us
        return self.start_s + (timestamp_us - self._first_us) * 1e-6 + self._hours * HOUR_S
