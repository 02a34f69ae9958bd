"""Whole services started as processes, seen on the bus, stopped with signals."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
import zenoh

from services import SERVICE_NAMES
from shared.bus import BusSettings, open_bus
from shared.topics import Topics
from tests.conftest import Processes, free_port, router_config, service_argv, wait_until


def _alive(bus_settings: BusSettings, service: str, instance: str) -> bool:
    with open_bus(bus_settings) as bus:
        return Topics(bus_settings.site).alive(service, instance) in bus.alive_keys(
            Topics(bus_settings.site).alive("*", "*"), 1.0
        )


def _status(bus_settings: BusSettings, service: str, instance: str) -> dict:
    with open_bus(bus_settings) as bus:
        replies = bus.get_json(Topics(bus_settings.site).status(service, instance), 2.0)
    return replies[0][1] if replies else {}


def _stop(proc: subprocess.Popen[str], sig: int) -> tuple[int, float]:
    started = time.monotonic()
    proc.send_signal(sig)
    code = proc.wait(10)
    return code, time.monotonic() - started


@pytest.mark.parametrize("name", SERVICE_NAMES)
def test_service_runs_is_alive_and_exits_0_on_sigterm(
    name: str, processes: Processes, router_endpoint: str
) -> None:
    settings = BusSettings(site="test", connect=[router_endpoint])
    # The gateway serves TLS unless told plain TCP is meant (here: loopback)
    extra = {
        "tcp_gateway": ["--allow-plaintext", "--host", "127.0.0.1", "--port", "0"],
        "foxglove": ["--port", "0"],
    }.get(name, [])
    proc = processes.python(*service_argv(name, router_endpoint, instance="p1"), *extra)
    assert wait_until(lambda: _alive(settings, name, "p1"), 20.0), proc.stdout.read() if proc.poll() else ""
    status = _status(settings, name, "p1")
    assert status["service"] == name and status["instance"] == "p1" and status["pid"] == proc.pid
    code, took = _stop(proc, signal.SIGTERM)
    assert code == 0, proc.stdout.read()
    assert took < 2.0
    assert wait_until(lambda: not _alive(settings, name, "p1"), 5.0)


def test_sigint_also_stops_cleanly_and_arcas_entry_point_runs_a_service(
    processes: Processes, router_endpoint: str
) -> None:
    settings = BusSettings(site="test", connect=[router_endpoint])
    arcas = [
        sys.executable,
        "-m",
        "arcas",
        "tracker",
        *service_argv("tracker", router_endpoint, instance="e1")[2:],
    ]
    proc = processes.start(arcas)
    assert wait_until(lambda: _alive(settings, "tracker", "e1"), 20.0)
    code, took = _stop(proc, signal.SIGINT)
    assert code == 0 and took < 2.0


def test_malformed_messages_are_counted_and_the_service_goes_on(
    processes: Processes, router_endpoint: str
) -> None:
    settings = BusSettings(site="test", connect=[router_endpoint])
    topics = Topics("test")
    proc = processes.python(*service_argv("tracker", router_endpoint, instance="m1"))
    assert wait_until(lambda: _alive(settings, "tracker", "m1"), 20.0)
    with open_bus(settings) as bus:
        for payload in [b"\xc1", b"not msgpack at all", b"\x92\x01\x02"]:
            bus.session.put(topics.detections("front"), payload)
    assert wait_until(lambda: sum(_status(settings, "tracker", "m1").get("rejected", {}).values()) == 3, 10.0)
    rejected = _status(settings, "tracker", "m1")["rejected"]
    assert rejected == {"not_msgpack": 2, "not_a_map": 1}
    assert proc.poll() is None
    assert _stop(proc, signal.SIGTERM)[0] == 0


def test_bad_settings_exit_2_with_the_field_named(processes: Processes) -> None:
    proc = processes.python("-m", "services.detector", "--bus.mode", "sideways")
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert "bus.mode" in out


def test_service_started_before_its_router_waits_and_survives_a_router_restart(processes: Processes) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = BusSettings(site="test", connect=[endpoint])
    proc = processes.python(*service_argv("calibration", endpoint, instance="r1"))
    time.sleep(1.5)
    assert proc.poll() is None  # still waiting for its router, not crashed

    router = zenoh.open(router_config(endpoint))
    try:
        assert wait_until(lambda: _alive(settings, "calibration", "r1"), 15.0)
    finally:
        router.close()
    time.sleep(1.0)
    assert proc.poll() is None  # the router went away; the service keeps running

    router = zenoh.open(router_config(endpoint))
    try:
        assert wait_until(lambda: _alive(settings, "calibration", "r1"), 15.0)
        assert _status(settings, "calibration", "r1")["service"] == "calibration"
    finally:
        router.close()
    assert _stop(proc, signal.SIGTERM)[0] == 0


def test_a_service_waiting_for_its_router_still_stops_on_sigterm(processes: Processes) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    proc = processes.python(*service_argv("tracker", endpoint, instance="w1"))
    time.sleep(1.5)
    assert proc.poll() is None
    code, took = _stop(proc, signal.SIGTERM)
    assert code == 0 and took < 2.0


def test_log_lines_name_the_service_and_instance_and_can_be_json(processes: Processes) -> None:
    import json

    argv = [
        "-m",
        "services.tracker",
        "--bus.connect",
        "tcp/127.0.0.1:1",
        "--instance",
        "lg1",
        "--log-level",
        "INFO",
    ]
    text = processes.python(*argv)
    as_json = processes.python(*argv, "--log-format", "json")
    time.sleep(3.0)
    for proc in (text, as_json):
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
    lines = [ln for ln in (text.stdout.read() if text.stdout else "").splitlines() if ln.strip()]
    assert lines and all(" tracker/lg1 " in ln for ln in lines)
    records = [
        json.loads(ln) for ln in (as_json.stdout.read() if as_json.stdout else "").splitlines() if ln.strip()
    ]
    assert records and all(
        r["service"] == "tracker" and r["instance"] == "lg1" and r["message"] for r in records
    )
