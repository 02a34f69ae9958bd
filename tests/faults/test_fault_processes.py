"""The whole system as `arcas up` runs it, hurt as a bad day would: stopped, killed, its router killed.

A probe headset stands at the site and records every hazards frame it is sent: whether the LiDAR data
behind it is fresh (``stale``) tells whether the chain ingest -> detector -> tracker -> gateway flows.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from arcas.loopback import free_port
from services import SERVICE_NAMES
from services.tcp_gateway.client import HeadsetClient
from shared.bus import BusSettings, open_bus
from shared.topics import Topics
from tests.conftest import REPO, wait_until

pytestmark = pytest.mark.slow

SERVICES = SERVICE_NAMES


def children(parent: int) -> dict[str, int]:
    """The launcher's children by name, from /proc (no bus involved)."""
    found: dict[str, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except (OSError, IndexError, ValueError):
            continue
        if ppid != parent:
            continue
        words = [a.decode() for a in argv]
        if "-m" in words and words[words.index("-m") + 1].startswith("services."):
            found[words[words.index("-m") + 1].removeprefix("services.")] = int(entry.name)
        elif "router" in words:
            found["router"] = int(entry.name)
        elif "sim" in words:
            found["simulator"] = int(entry.name)
    return found


class Probe:
    """A standing headset, reconnecting whenever its connection drops, recording each hazards frame."""

    def __init__(self, port: int, token: str) -> None:
        self.port, self.token = port, token
        self.frames: list[tuple[float, bool]] = []  # (received, stale)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)

    def start(self) -> Probe:
        self._thread.start()
        return self

    async def _run(self) -> None:
        def standing(t: float) -> tuple[np.ndarray, float]:
            return np.array([3.0, 3.0, 1.6]), 0.0

        while not self._stop.is_set():
            client = HeadsetClient(
                "probe", standing, token=self.token, on_hazards=self._record, keep_latency=False
            )
            try:
                await client.connect("127.0.0.1", self.port)
                while not self._stop.is_set() and not client.stats.closed:
                    await asyncio.sleep(0.05)
                await client.close()
            except OSError:
                pass
            await asyncio.sleep(0.3)

    def _record(self, frame: dict) -> None:
        self.frames.append((time.time(), bool(frame.get("stale"))))

    def fresh_since(self, t: float) -> float | None:
        """When the first frame with fresh LiDAR data came after ``t``."""
        return next((at for at, stale in list(self.frames) if at > t and not stale), None)

    def stale_since(self, t: float) -> float | None:
        return next((at for at, stale in list(self.frames) if at > t and stale), None)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


class Site:
    def __init__(self, launcher: subprocess.Popen[str], endpoint: str, probe: Probe, state: Path) -> None:
        self.launcher, self.endpoint, self.probe, self.state = launcher, endpoint, probe, state

    def pids(self) -> dict[str, int]:
        return children(self.launcher.pid)

    def all_alive(self) -> bool:
        settings = BusSettings(site="demo", connect=[self.endpoint], connect_timeout_ms=1000)
        with open_bus(settings) as bus:
            alive = {k.split("/")[3] for k in bus.alive_keys(Topics("demo").alive("*", "*"), 1.0)}
        return {"router", *SERVICES} <= alive

    def wait_fresh(self, after: float, timeout_s: float) -> float | None:
        wait_until(lambda: self.probe.fresh_since(after) is not None, timeout_s)
        return self.probe.fresh_since(after)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Site]:
    state = tmp_path_factory.mktemp("site")
    listen = f"tcp/127.0.0.1:{free_port()}"
    gateway_port = free_port()
    env = {
        **os.environ,
        "PYTHONUNBUFFERED": "1",
        "ARCAS_TCP_GATEWAY__TOKENS": '{"probe": "probe-token"}',
    }
    log = (state / "launcher.log").open("w")
    launcher = subprocess.Popen(
        [
            *(sys.executable, "-m", "arcas", "up", "--view", "lines", "--no-headsets"),
            *("--state-dir", str(state), "--listen", listen),
            *("--gateway-port", str(gateway_port), "--watchdog", "2", "--foxglove-port", str(free_port())),
            *("--web-port", str(free_port())),
        ],
        cwd=REPO,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    probe = Probe(gateway_port, "probe-token").start()
    try:
        s = Site(launcher, listen, probe, state)
        assert s.wait_fresh(0.0, 60.0), (state / "launcher.log").read_text()
        assert wait_until((state / "detector" / "background_vlp16.npz").is_file, 30.0)  # saved once learned
        yield s
    finally:
        probe.stop()
        launcher.send_signal(signal.SIGTERM)
        try:
            launcher.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
        log.close()


def test_a_stopped_detector_makes_hazards_stale_then_is_restarted_with_its_background(site: Site) -> None:
    assert (site.state / "detector" / "background_vlp16.npz").is_file()  # saved as soon as learned
    detector = site.pids()["detector"]
    stopped = time.time()
    os.kill(detector, signal.SIGSTOP)
    assert wait_until(lambda: site.probe.stale_since(stopped) is not None, 3.0)
    stale_at = site.probe.stale_since(stopped)
    assert stale_at is not None and stale_at - stopped < 0.6
    # The watchdog (2 s) kills it, the launcher restarts it; it reloads its background, so fresh
    # hazards come back without three seconds of learning.
    fresh = site.wait_fresh(stale_at, 15.0)
    assert fresh is not None, (site.state / "launcher.log").read_text()[-2000:]
    assert site.pids()["detector"] != detector
    assert fresh - stopped < 8.0
    assert "detector stopped making progress" in (site.state / "launcher.log").read_text()


@pytest.mark.parametrize("name", SERVICES)
def test_a_killed_service_is_restarted_and_hazards_resume(site: Site, name: str) -> None:
    before = site.pids()[name]
    killed = time.time()
    os.kill(before, signal.SIGKILL)
    assert wait_until(lambda: site.pids().get(name) not in (None, before), 5.0)
    fresh = site.wait_fresh(killed + (1.0 if name == "tcp_gateway" else 0.5), 20.0)
    assert fresh is not None and fresh - killed < 15.0


def test_the_router_killed_ten_times_in_a_row_and_every_service_resumes_each_time(site: Site) -> None:
    log_before = len((site.state / "launcher.log").read_text())
    for round_ in range(10):
        router = site.pids()["router"]
        os.kill(router, signal.SIGKILL)
        assert wait_until(lambda r=router: site.pids().get("router") not in (None, r), 3.0), round_
        restarted = time.time()
        # Hazards frames come from the gateway over TCP: fresh ones mean the bus carries clouds,
        # detections and tracks again.
        fresh = site.wait_fresh(restarted + 0.3, 10.0)
        assert fresh is not None and fresh - restarted < 5.0, (round_, fresh and fresh - restarted)
        assert wait_until(site.all_alive, 5.0), round_
        for name in SERVICES:
            assert name in site.pids(), (round_, name)
    text = (site.state / "launcher.log").read_text()[log_before:]
    assert text.count("router exited with -9") == 10
    assert not any(f"{name} exited" in text for name in SERVICES)  # they rode it out


def test_supervision_needs_no_bus_and_signals_still_stop_the_launcher(tmp_path: Path) -> None:
    # No router anywhere: no service (and not the launcher's view) can open its session.
    launcher = subprocess.Popen(
        [
            *(sys.executable, "-m", "arcas", "up", "--no-router", "--view", "lines", "--no-headsets"),
            *("--state-dir", str(tmp_path), "--listen", f"tcp/127.0.0.1:{free_port()}"),
            *("--gateway-port", str(free_port()), "--foxglove-port", str(free_port())),
            *("--web-port", str(free_port())),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        assert wait_until(lambda: set(SERVICES) <= set(children(launcher.pid)), 20.0)
        tracker = children(launcher.pid)["tracker"]
        os.kill(tracker, signal.SIGKILL)
        assert wait_until(lambda: children(launcher.pid).get("tracker") not in (None, tracker), 5.0)
        launcher.send_signal(signal.SIGTERM)
        launcher.wait(10)
        out = launcher.stdout.read() if launcher.stdout else ""
        assert "tracker restarted" in out and "stopped" in out
        assert children(launcher.pid) == {}
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
        if launcher.stdout:
            launcher.stdout.close()


def test_status_takes_the_services_connection_options(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.json5"
    done = subprocess.run(
        [sys.executable, "-m", "arcas", "status", "--zenoh-config", str(missing), "--timeout", "0.5"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 1 and "nowhere.json5 does not exist" in done.stderr
