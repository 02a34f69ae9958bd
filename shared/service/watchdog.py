"""Is a service making progress? Each of its loops beats; a loop silent too long makes it unhealthy.

Health is reported two ways, neither of which needs the bus:
- in the status (``healthy``, and which loop is ``stalled``), answered from the status thread, so a
  service whose main loop hangs still says so while its process runs;
- to a supervisor, by the systemd notify protocol (``sd_notify``): with ``NOTIFY_SOCKET`` set, a
  healthy service sends ``READY=1`` once and ``WATCHDOG=1`` every half ``WATCHDOG_USEC``; a frozen or
  hung one stops sending, and the supervisor (``arcas up``'s, or systemd with ``WatchdogSec=``) kills
  and restarts it. A stopped process (SIGSTOP) sends nothing either, and its liveliness token would
  stay for a whole lease: this is what notices it.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time

log = logging.getLogger(__name__)


def _notify_address() -> str | None:
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return None
    return "\0" + address[1:] if address.startswith("@") else address  # '@': Linux abstract namespace


class Watchdog:
    """Beats of named loops; ``tick`` from the main loop reports health to a supervisor."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._beats: dict[str, float] = {}
        self._lock = threading.Lock()
        self._address = _notify_address()
        self._socket: socket.socket | None = None
        usec = os.environ.get("WATCHDOG_USEC", "")
        self._notify_every_s = int(usec) / 2e6 if usec.isdigit() and int(usec) > 0 else timeout_s / 2
        self._last_notify = 0.0
        self._ready_sent = False

    def beat(self, loop: str) -> None:
        with self._lock:
            self._beats[loop] = time.monotonic()

    def done(self, loop: str) -> None:
        """``loop`` ended on purpose (a capture played once): it is no longer watched."""
        with self._lock:
            self._beats.pop(loop, None)

    def stalled(self) -> list[str]:
        now = time.monotonic()
        with self._lock:
            return sorted(name for name, t in self._beats.items() if now - t > self.timeout_s)

    @property
    def healthy(self) -> bool:
        return not self.stalled()

    def tick(self) -> None:
        """From the main loop: it beats, and a healthy service tells its supervisor it is."""
        self.beat("main")
        if self._address is None:
            return
        now = time.monotonic()
        if now - self._last_notify < self._notify_every_s or not self.healthy:
            return
        self._last_notify = now
        self._send(b"WATCHDOG=1" if self._ready_sent else b"READY=1\nWATCHDOG=1")
        self._ready_sent = True

    def _send(self, message: bytes) -> None:
        assert self._address is not None
        try:
            if self._socket is None:
                self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._socket.sendto(message, self._address)
        except OSError as exc:  # the supervisor is gone or restarting: health is still in the status
            log.debug("watchdog notification failed: %s", exc)

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
