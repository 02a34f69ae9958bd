"""The watchdog: a loop that stops beating makes the service unhealthy and silences its notifications."""

from __future__ import annotations

import socket
import time

import pytest

from arcas.status import collect
from shared.bus import BusSettings, StatusBoard, open_bus
from shared.service.watchdog import Watchdog


def test_a_silent_loop_is_stalled_and_a_finished_one_is_not_watched() -> None:
    dog = Watchdog(timeout_s=0.2)
    dog.beat("sensor:a")
    dog.beat("sensor:b")
    assert dog.healthy
    time.sleep(0.3)
    dog.beat("sensor:a")
    assert dog.stalled() == ["sensor:b"]
    dog.done("sensor:b")
    assert dog.healthy


def test_notifications_follow_the_systemd_protocol_and_stop_while_unhealthy(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    supervisor = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    name = f"arcas-test-{time.monotonic_ns()}"
    supervisor.bind("\0" + name)
    supervisor.settimeout(0.5)
    monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
    monkeypatch.setenv("WATCHDOG_USEC", "100000")  # notify every 50 ms
    dog = Watchdog(timeout_s=0.2)
    dog.tick()
    assert supervisor.recv(100) == b"READY=1\nWATCHDOG=1"
    time.sleep(0.06)
    dog.tick()
    assert supervisor.recv(100) == b"WATCHDOG=1"
    dog.beat("worker")
    time.sleep(0.25)  # the worker hangs
    dog.tick()
    supervisor.settimeout(0.1)
    with pytest.raises(TimeoutError):
        supervisor.recv(100)
    dog.close()
    supervisor.close()


def test_status_reports_health_from_the_watchdog(bus_settings: BusSettings) -> None:
    board = StatusBoard("tracker", "w1")
    dog = Watchdog(timeout_s=0.1)
    board.watch_with(dog.stalled)
    dog.beat("main")
    with open_bus(bus_settings) as bus:
        bus.serve_status(board)
        bus.declare_alive("tracker", "w1")
        time.sleep(0.3)
        row = collect(bus_settings, 2.0)["services"][0]
    assert row["alive"] and not row["healthy"] and row["stalled"] == ["main"]
