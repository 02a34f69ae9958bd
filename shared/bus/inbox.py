"""Bounded hand-off from Zenoh's callback threads to a service's own worker.

Zenoh callbacks must not block or call Zenoh, so they only append the raw sample here; decoding and
processing happen on the worker. Each subscription has its own queue, bounded in samples and in
bytes: when a consumer falls behind, the oldest samples of that subscription are dropped and counted
(newest data wins, memory never grows). A sample larger than its subscription allows is refused before
it is copied (``oversize``).
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field


@dataclass(frozen=True)
class RawSample:
    subscription: str
    key: str
    payload: bytes
    received_s: float


@dataclass
class _Queue:
    items: deque[RawSample]
    max_bytes: int | None = None
    max_sample_bytes: int | None = None
    bytes: int = 0
    dropped: int = 0
    oversize: int = 0


@dataclass
class Inbox:
    _queues: dict[str, _Queue] = field(default_factory=dict)
    _order: deque[str] = field(default_factory=deque)  # round-robin so one busy topic cannot starve others
    _depths: dict[str, int] = field(default_factory=dict)
    _cond: threading.Condition = field(default_factory=threading.Condition)
    _closed: bool = False

    def add_queue(
        self, name: str, depth: int, max_bytes: int | None = None, max_sample_bytes: int | None = None
    ) -> None:
        """A queue of at most ``depth`` samples and ``max_bytes`` bytes of payload, taking samples of at
        most ``max_sample_bytes`` (None: unbounded)."""
        with self._cond:
            self._queues[name] = _Queue(deque(), max_bytes, max_sample_bytes)
            self._order.append(name)
            self._depths[name] = depth

    def accepts(self, name: str, size: int) -> bool:
        """Whether a payload of ``size`` bytes may enter queue ``name``; a refusal is counted."""
        queue = self._queues[name]
        if queue.max_sample_bytes is None or size <= queue.max_sample_bytes:
            return True
        with self._cond:
            queue.oversize += 1
        return False

    def push(self, sample: RawSample) -> None:
        with self._cond:
            queue = self._queues[sample.subscription]
            size = len(sample.payload)
            depth = self._depths[sample.subscription]
            items = queue.items
            while items and (
                len(items) >= depth or (queue.max_bytes is not None and queue.bytes + size > queue.max_bytes)
            ):
                queue.bytes -= len(items.popleft().payload)
                queue.dropped += 1
            items.append(sample)
            queue.bytes += size
            self._cond.notify()

    def get(self, timeout_s: float) -> RawSample | None:
        """Next sample (round-robin across subscriptions), or None after ``timeout_s`` or once closed."""
        with self._cond:
            if not self._cond.wait_for(self._has_items_or_closed, timeout_s):
                return None
            for _ in range(len(self._order)):
                name = self._order[0]
                self._order.rotate(-1)
                queue = self._queues[name]
                if queue.items:
                    sample = queue.items.popleft()
                    queue.bytes -= len(sample.payload)
                    return sample
            return None

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def dropped(self) -> dict[str, int]:
        with self._cond:
            return {name: q.dropped for name, q in self._queues.items()}

    def oversize(self) -> dict[str, int]:
        with self._cond:
            return {name: q.oversize for name, q in self._queues.items() if q.oversize}

    def queued_bytes(self) -> dict[str, int]:
        with self._cond:
            return {name: q.bytes for name, q in self._queues.items()}

    def _has_items_or_closed(self) -> bool:
        return self._closed or any(q.items for q in self._queues.values())
