"""A rolling window of durations with its p50 / p90, as services report them in status."""

from __future__ import annotations

from collections import deque

import numpy as np

WINDOW = 2000


class Timings:
    def __init__(self, window: int = WINDOW) -> None:
        self._values: deque[float] = deque(maxlen=window)

    def add(self, value: float) -> None:
        self._values.append(value)

    def __len__(self) -> int:
        return len(self._values)

    def summary(self) -> dict[str, float] | None:
        """{"p50", "p90"} of the window, or None before the first value."""
        if not self._values:
            return None
        values = np.asarray(self._values)
        return {
            "p50": round(float(np.percentile(values, 50)), 3),
            "p90": round(float(np.percentile(values, 90)), 3),
        }
