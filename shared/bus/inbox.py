"""Bounded hand-off from Zenoh's callback threads to a service's own worker.

Zenoh callbacks must not block or call Zenoh, so they only append the raw sample here; decoding and
processing happen on the worker. Each subscription has its own bounded queue: when a consumer falls
behind, the oldest samples of that subscription are dropped and counted (newest data wins, memory
never grows).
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
    dropped: int = 0


@dataclass
class Inbox:
    _queues: dict[str, _Queue] = field(default_factory=dict)
    _order: deque[str] = field(default_factory=deque)  # round-robin so one busy topic cannot starve others
    _cond: threading.Condition = field(default_factory=threading.Condition)
    _closed: bool = False

    def add_queue(self, name: str, depth: int) -> None:
        with self._cond:
            self._queues[name] = _Queue(deque(maxlen=depth))
            self._order.append(name)

    def push(self, sample: RawSample) -> None:
        with self._cond:
            queue = self._queues[sample.subscription]
            if len(queue.items) == queue.items.maxlen:
                queue.dropped += 1
            queue.items.append(sample)
            self._cond.notify()

    def get(self, timeout_s: float) -> RawSample | None:
        """Next sample (round-robin across subscriptions), or None after ``timeout_s`` or once closed."""
        with self._cond:
            if not self._cond.wait_for(self._has_items_or_closed, timeout_s):
                return None
            for _ in range(len(self._order)):
                name = self._order[0]
                self._order.rotate(-1)
                if self._queues[name].items:
                    return self._queues[name].items.popleft()
            return None

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def dropped(self) -> dict[str, int]:
        with self._cond:
            return {name: q.dropped for name, q in self._queues.items()}

    def _has_items_or_closed(self) -> bool:
        return self._closed or any(q.items for q in self._queues.values())
