"""A service's counters, rejections and last error: what its status queryable reports."""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from shared import __version__
from shared.schemas import ServiceStatus

log = logging.getLogger(__name__)

# After this many identical rejection reasons, further ones are logged at debug only.
LOUD_REJECTIONS_PER_REASON = 1


class StatusBoard:
    """Thread-safe counters of one service instance."""

    def __init__(self, service: str, instance: str) -> None:
        self.service = service
        self.instance = instance
        self.started_s = time.time()
        self._started_mono = time.monotonic()
        self._lock = threading.Lock()
        self._counters: dict[str, int] = {}
        self._rejected: dict[str, int] = {}
        self._state: dict[str, Any] = {}
        self._state_providers: list[Callable[[], dict[str, Any]]] = []
        self._stalled: Callable[[], list[str]] = list  # the watchdog's, once the service has one
        self._last_error: str | None = None
        self._last_error_s: float | None = None

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counters[name] = self._counters.get(name, 0) + n

    def reject(self, reason: str, detail: str = "") -> None:
        """Count one rejected input; log the first of each reason as a warning, the rest at debug."""
        with self._lock:
            seen = self._rejected.get(reason, 0)
            self._rejected[reason] = seen + 1
        level = logging.WARNING if seen < LOUD_REJECTIONS_PER_REASON else logging.DEBUG
        log.log(
            level,
            "%s rejected input (%s): %s%s",
            self.service,
            reason,
            detail,
            " (further ones counted in status)" if seen == 0 else "",
        )

    def error(self, message: str) -> None:
        with self._lock:
            self._last_error = message
            self._last_error_s = time.time()
            self._counters["errors"] = self._counters.get("errors", 0) + 1

    def set_state(self, **values: Any) -> None:
        with self._lock:
            self._state.update(values)

    def add_state_provider(self, provider: Callable[[], dict[str, Any]]) -> None:
        """A function called at each status query, for values the service computes on demand."""
        with self._lock:
            self._state_providers.append(provider)

    def watch_with(self, stalled: Callable[[], list[str]]) -> None:
        """Report health from ``stalled()``: the names of the loops that stopped making progress."""
        self._stalled = stalled

    def counter(self, name: str) -> int:
        with self._lock:
            return self._counters.get(name, 0)

    def rejected(self, reason: str) -> int:
        with self._lock:
            return self._rejected.get(reason, 0)

    def snapshot(self) -> ServiceStatus:
        with self._lock:
            state = dict(self._state)
            providers = list(self._state_providers)
            counters, rejected = dict(self._counters), dict(self._rejected)
            last_error, last_error_s = self._last_error, self._last_error_s
        for provider in providers:
            try:
                state.update(provider())
            except Exception as exc:  # a broken provider must not break the status query
                state.setdefault("provider_errors", []).append(repr(exc))
        stalled = self._stalled()
        return ServiceStatus(
            service=self.service,
            instance=self.instance,
            version=__version__,
            pid=os.getpid(),
            host=socket.gethostname(),
            started_s=self.started_s,
            uptime_s=time.monotonic() - self._started_mono,
            counters=counters,
            rejected=rejected,
            healthy=not stalled,
            stalled=stalled,
            last_error=last_error,
            last_error_s=last_error_s,
            state=state,
        )


def status_rows(alive: set[tuple[str, str]], statuses: dict[tuple[str, str], Any]) -> list[dict[str, Any]]:
    """One row per (service, instance) that holds a liveliness token or answered: what ``arcas status``
    prints (and the web view's side panel shows)."""
    rows = []
    for service, instance in sorted(alive | set(statuses)):
        status = statuses.get((service, instance), {})
        rows.append(
            {
                "service": service,
                "instance": instance,
                "alive": (service, instance) in alive,
                # A process that holds its token but does not answer (frozen, its status thread stuck)
                # is not healthy; one that answers says so itself (its watchdog).
                "healthy": bool(status.get("healthy", False)),
                "stalled": status.get("stalled", []) if status else ["no status reply"],
                "uptime_s": status.get("uptime_s"),
                "counters": status.get("counters", {}),
                "rejected": status.get("rejected", {}),
                "last_error": status.get("last_error"),
                "state": status.get("state", {}),
                "version": status.get("version"),
                "pid": status.get("pid"),
            }
        )
    return rows
