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
    """Stamps live packets: ``auto`` (device time, re-based if unsynchronised), ``device`` or ``receive``.

    One packet never moves the clock. In ``auto`` the offset (receive − device, the least delayed
    packet's) follows the least delayed of the first ``confirm_packets``; after that single packets
    lower it by at most ``jitter_s`` a second, and a packet more than ``jitter_s`` ahead is refused
    (``clock_jump``) unless it is one of ``confirm_packets`` (over ``confirm_s``) that agree with each
    other within ``max_delay_s`` while every packet in between is explained by them with a delay
    under ``max_delay_s`` — a revolution's worth of a new clock is a real jump (the sensor locked onto
    GPS, a restart) and is believed; forged packets between real ones never move it further. In every
    mode a stamp more than ``max_skew_s`` from the receive time (in the future, or older) is refused
    (``clock_skew``): a forged time, or a packet that sat so long in a buffer that whatever it shows
    is gone. ``stamp`` returns None for a refused packet and leaves the reason in ``refused``.
    """

    def __init__(
        self,
        mode: ClockMode = "auto",
        synced_within_s: float = 0.05,
        drift_s_per_s: float = 1e-3,
        *,
        max_skew_s: float = 1.0,
        jitter_s: float = 0.01,
        confirm_packets: int = 75,
        confirm_s: float = 0.1,
        max_delay_s: float = 0.1,
    ):
        self.mode = mode
        self.synced_within_s = synced_within_s
        self.drift_s_per_s = drift_s_per_s
        self.max_skew_s = max_skew_s
        self.jitter_s = jitter_s
        self.confirm_packets = confirm_packets
        self.confirm_s = confirm_s
        self.max_delay_s = max_delay_s
        self.offset_s: float | None = None  # receive - device, smallest seen
        self.jumps = 0  # offsets believed after a run of agreeing packets
        self.refused: str | None = None
        self._last_recv_s = 0.0
        self._candidate_s = 0.0  # a run of packets that disagree with offset_s but agree with each other
        self._candidate_run = 0
        self._candidate_since_s = 0.0
        self._accepted = 0
        self._walk_s = 0.0  # how far single packets may still lower the offset (refills at jitter_s/s)

    @property
    def synchronised(self) -> bool:
        return self.offset_s is not None and abs(self.offset_s) <= self.synced_within_s

    def stamp(self, timestamp_us: int, recv_s: float) -> float | None:
        self.refused = None
        if self.mode == "receive":
            return recv_s
        if self.mode == "device":
            return self._checked(device_time_near(timestamp_us, recv_s), recv_s)
        if self.offset_s is None:
            self.offset_s = recv_s - device_time_near(timestamp_us, recv_s)
        # The hour nearest to where the device's clock should be now: a device 30 min off the host
        # stays in one hour instead of flipping between two.
        device = device_time_near(timestamp_us, recv_s - self.offset_s)
        candidate = recv_s - device
        deviation = candidate - self.offset_s
        if deviation < -self.jitter_s and self._accepted < self.confirm_packets:
            deviation = 0.0  # starting up: the first packets may have waited in a buffer, follow the least
            self.offset_s = candidate  # delayed (a start poisoned by a forged time heals by the jump rule)
        if -self.jitter_s <= deviation <= self.max_skew_s:
            self._accepted += 1
            # A packet the pending clock explains only by a delay longer than max_delay_s shows that
            # clock is not real (a forged run between real packets); one it explains as a delayed
            # packet leaves the run alone. So a forged run never moves the clock past max_delay_s.
            if self._candidate_run and abs(candidate - self._candidate_s) > self.max_delay_s:
                self._candidate_run = 0
            elapsed = max(0.0, recv_s - self._last_recv_s)
            # Down (a less delayed packet) by at most jitter_s a second outside start-up: packets each
            # a little earlier than the last cannot walk the clock; a real step goes by the jump rule.
            self._walk_s = min(self.jitter_s, self._walk_s + self.jitter_s * elapsed)
            if deviation < 0:
                step = -deviation if self._accepted <= self.confirm_packets else min(-deviation, self._walk_s)
                self.offset_s -= step
                self._walk_s = max(0.0, self._walk_s - step)
            else:  # let the estimate follow a slowly drifting device clock
                self.offset_s = min(candidate, self.offset_s + self.drift_s_per_s * elapsed)
            self._last_recv_s = recv_s
        elif self._believe_jump(candidate, recv_s):
            device = device_time_near(timestamp_us, recv_s - self.offset_s)
        else:  # far off: a forged or stale time (skew), or a small step ahead of the clock (jump)
            self.refused = "clock_skew" if abs(deviation) > self.max_skew_s else "clock_jump"
            return None
        stamped = device if self.synchronised else device + self.offset_s
        return self._checked(stamped, recv_s)

    def _believe_jump(self, candidate: float, recv_s: float) -> bool:
        if self._candidate_run and abs(candidate - self._candidate_s) <= self.max_delay_s:
            self._candidate_run += 1
            self._candidate_s = min(self._candidate_s, candidate)
        else:
            self._candidate_s, self._candidate_run, self._candidate_since_s = candidate, 1, recv_s
        # A run must also last: a burst squeezed between two real packets is not a new clock.
        if self._candidate_run < self.confirm_packets or recv_s - self._candidate_since_s < self.confirm_s:
            return False
        self.offset_s = self._candidate_s
        self._candidate_run = 0
        self._last_recv_s = recv_s
        self.jumps += 1
        return True

    def _checked(self, stamped: float, recv_s: float) -> float | None:
        if abs(stamped - recv_s) > self.max_skew_s:
            self.refused = "clock_skew"
            return None
        return stamped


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
