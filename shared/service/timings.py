"""A rolling window of durations with its p50 / p90, as services report them in status."""

from __future__ import annotations

import numpy as np

WINDOW = 2000


class Timings:
    """The last ``window`` values in a preallocated ring: memory is fixed from the start."""

    def __init__(self, window: int = WINDOW) -> None:
        self._ring = np.empty(window, dtype=np.float64)
        self._next = 0
        self._count = 0

    def add(self, value: float) -> None:
        self._ring[self._next] = value
        self._next = (self._next + 1) % len(self._ring)
        self._count = min(self._count + 1, len(self._ring))

    def __len__(self) -> int:
        return self._count

    def summary(self) -> dict[str, float] | None:
        """{"p50", "p90"} of the window, or None before the first value."""
        if not self._count:
            return None
        values = self._ring[: self._count]
        return {
            "p50": round(float(np.percentile(values, 50)), 3),
            "p90": round(float(np.percentile(values, 90)), 3),
        }
