"""Fixtures shared by the three test levels: pure cores, real Zenoh sessions, whole processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest
import zenoh

from arcas.loopback import free_port, zenoh_config
from shared.bus import BusSettings

REPO = Path(__file__).resolve().parents[1]
SHARED_TESTDATA = REPO.parent / "shared" / "testdata"


def router_config(endpoint: str) -> zenoh.Config:
    return zenoh_config("router", endpoint)


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    """A real Zenoh router in this process on a free loopback port."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(router_config(endpoint))
    try:
        yield endpoint
    finally:
        session.close()


@pytest.fixture
def bus_settings(router_endpoint: str) -> BusSettings:
    return BusSettings(site="test", connect=[router_endpoint])


def wait_until(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()


class Processes:
    """Starts child processes for a test and makes sure none outlives it."""

    def __init__(self) -> None:
        self.started: list[subprocess.Popen[str]] = []

    def start(self, argv: Sequence[str], **kwargs: object) -> subprocess.Popen[str]:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **kwargs.pop("env", {})}  # type: ignore[dict-item]
        proc = subprocess.Popen(
            list(argv),
            cwd=REPO,
            env=env,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            **kwargs,  # type: ignore[call-overload]
        )
        self.started.append(proc)
        return proc

    def python(self, *args: str, **kwargs: object) -> subprocess.Popen[str]:
        return self.start([sys.executable, *args], **kwargs)

    def cleanup(self) -> None:
        for proc in self.started:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()


@pytest.fixture
def processes() -> Iterator[Processes]:
    procs = Processes()
    try:
        yield procs
    finally:
        procs.cleanup()


def service_argv(name: str, endpoint: str, site: str = "test", instance: str = "t0") -> list[str]:
    return [
        "-m",
        f"services.{name}",
        "--bus.site",
        site,
        "--bus.connect",
        endpoint,
        "--instance",
        instance,
        "--log-level",
        "WARNING",
    ]
