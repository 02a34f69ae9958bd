"""Keeps a set of child processes running: start, restart with backoff when one dies, stop in order.

Children get their own process group (a terminal Ctrl-C reaches only the launcher, which then stops
them in order: services first, router last) and, on Linux, a parent-death signal so none outlives a
launcher that was killed outright.

A child that is alive but stuck is found by the systemd watchdog protocol, with no bus involved: each
child gets its own notify socket (``NOTIFY_SOCKET``, ``WATCHDOG_USEC``); once a child has said
``WATCHDOG=1``, a silence longer than the watchdog period (a hung loop, a SIGSTOP) gets it killed and
restarted like a child that died. Children that never notify (the simulator) are not watched.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import IO

log = logging.getLogger("arcas.supervisor")

BACKOFF_INITIAL_S = 0.5
BACKOFF_MAX_S = 15.0
STABLE_AFTER_S = 30.0  # a child that ran this long without dying starts again from the initial backoff
STOP_TIMEOUT_S = 3.0


def next_backoff(previous_s: float | None, ran_for_s: float, signalled: bool = False) -> float:
    """Delay before restarting a child that died after running ``ran_for_s`` seconds.

    Only a child that exits by itself again and again backs off further (a crash loop: a bad config, a
    port taken); one killed by a signal (an operator, the OOM killer, the watchdog, a router killed
    under running services) is restarted after the initial delay however often it happens."""
    if previous_s is None or signalled or ran_for_s >= STABLE_AFTER_S:
        return BACKOFF_INITIAL_S
    return min(previous_s * 2.0, BACKOFF_MAX_S)


def _die_with_parent() -> None:
    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


@dataclass
class Child:
    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    process: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    restarts: int = 0
    backoff_s: float | None = None
    restart_at: float | None = None
    exit_codes: list[int] = field(default_factory=list)
    notify: socket.socket | None = None  # its watchdog socket, kept across restarts
    notify_address: str = ""
    last_notify: float | None = None  # when it last said WATCHDOG=1 (None: not since it started)

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None


class Supervisor:
    def __init__(
        self,
        env: dict[str, str] | None = None,
        on_event: Callable[[str, Child], None] | None = None,
        log: IO[bytes] | None = None,
        watchdog_s: float | None = None,
    ) -> None:
        self.children: list[Child] = []
        self._env = env
        self._on_event = on_event or (lambda event, child: None)
        self._log = log  # children's output goes here when given (the live view owns the terminal)
        self.watchdog_s = watchdog_s

    def add(self, name: str, argv: Sequence[str], env: dict[str, str] | None = None) -> Child:
        """A child; ``env`` is added to the launcher's environment for it."""
        child = Child(name, list(argv), dict(env or {}))
        self.children.append(child)
        return child

    def _watch(self, child: Child) -> dict[str, str]:
        """The child's notify socket (made once), as the environment that names it."""
        if self.watchdog_s is None:
            return {}
        if child.notify is None:
            child.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            # Linux abstract namespace: no file to clean up, unique to this launcher and child.
            child.notify_address = f"@arcas-{os.getpid()}-{len(self.children)}-{child.name}"
            child.notify.bind("\0" + child.notify_address[1:])
            child.notify.setblocking(False)
        self._drain(child)
        child.last_notify = None
        return {"NOTIFY_SOCKET": child.notify_address, "WATCHDOG_USEC": str(int(self.watchdog_s * 1e6))}

    def _drain(self, child: Child) -> bool:
        """Read what the child sent; True if it said WATCHDOG=1."""
        said = False
        while child.notify is not None:
            try:
                message = child.notify.recv(4096)
            except BlockingIOError:
                break
            said = said or b"WATCHDOG=1" in message.split(b"\n")
        return said

    def start(self, child: Child) -> None:
        env = {**(self._env if self._env is not None else os.environ), **child.env, **self._watch(child)}
        child.process = subprocess.Popen(
            child.argv,
            env=env,
            start_new_session=True,
            preexec_fn=_die_with_parent,
            stdout=self._log,
            stderr=subprocess.STDOUT if self._log is not None else None,
        )
        child.started_at = time.monotonic()
        child.restart_at = None
        self._on_event("started", child)

    def start_all(self) -> None:
        for child in self.children:
            self.start(child)

    def poll(self) -> None:
        """Notice dead children and restart them when their backoff has passed."""
        now = time.monotonic()
        for child in self.children:
            if child.running and self._drain(child):
                child.last_notify = now
            if (
                self.watchdog_s is not None
                and child.running
                and child.last_notify is not None
                and now - child.last_notify > self.watchdog_s
            ):
                assert child.process is not None
                child.last_notify = None
                self._on_event("unresponsive", child)
                os.killpg(child.process.pid, signal.SIGKILL)  # works on a stopped process too
                child.process.wait()
            if child.process is not None and child.restart_at is None:
                code = child.process.poll()
                if code is not None:
                    child.exit_codes.append(code)
                    child.backoff_s = next_backoff(child.backoff_s, now - child.started_at, code < 0)
                    child.restart_at = now + child.backoff_s
                    self._on_event("died", child)
            if child.restart_at is not None and now >= child.restart_at:
                child.restarts += 1
                self.start(child)

    def stop_all(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """SIGTERM every child in reverse start order, then SIGKILL what is left after ``timeout_s``."""
        for group in (self.children[1:][::-1], self.children[:1]):  # services first, the first child last
            live = [c for c in group if c.running]
            for child in live:
                assert child.process is not None
                child.process.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + timeout_s
            for child in live:
                assert child.process is not None
                try:
                    child.process.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop in %.1f s, killing it", child.name, timeout_s)
                    os.killpg(child.process.pid, signal.SIGKILL)
                    child.process.wait()
                self._on_event("stopped", child)
        for child in self.children:
            if child.notify is not None:
                child.notify.close()
                child.notify = None
