"""Prometheus /metrics: the status board as metric families, served by a service process."""

from __future__ import annotations

import signal
import urllib.request

from prometheus_client.exposition import generate_latest
from prometheus_client.parser import text_string_to_metric_families
from prometheus_client.registry import CollectorRegistry

from arcas.loopback import free_ports
from shared.bus import StatusBoard
from shared.service.metrics import BoardCollector
from shared.service.timings import Timings
from tests.conftest import Processes, wait_until


def _families(text: str) -> dict[str, list]:
    return {f.name: f.samples for f in text_string_to_metric_families(text)}


def _get(port: int) -> str | None:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=2) as reply:
            return str(reply.read().decode())
    except OSError:
        return None


def scrape(port: int) -> dict[str, list]:
    """The metric families a /metrics on loopback serves now, parsed by prometheus_client's parser."""
    text = _get(port)
    assert text is not None, f"nothing on http://127.0.0.1:{port}/metrics"
    return _families(text)


def test_counters_rejections_timings_and_state_become_metric_families() -> None:
    board = StatusBoard("tracker", "7")
    board.count("track_lists_published", 3)
    board.reject("bad_payload")
    board.reject("bad_payload")
    timing = Timings()
    for ms in (1.0, 2.0, 3.0, 4.0):
        timing.add(ms)
    board.add_state_provider(
        lambda: {"update_ms": timing.summary(), "tracks": 5, "paused": True, "name": "x"}
    )
    registry = CollectorRegistry(auto_describe=False)
    registry.register(BoardCollector(board))
    families = _families(generate_latest(registry).decode())
    who = {"service": "tracker", "instance": "7"}
    events = {s.labels["name"]: s.value for s in families["arcas_events"] if s.name == "arcas_events_total"}
    assert events["track_lists_published"] == 3
    rejected = [s for s in families["arcas_rejected"] if s.name == "arcas_rejected_total"]
    assert [(s.labels["reason"], s.value) for s in rejected] == [("bad_payload", 2.0)]
    assert all({k: s.labels[k] for k in who} == who for s in rejected)
    quantiles = {
        s.labels["quantile"]: s.value for s in families["arcas_timing_ms"] if s.labels["name"] == "update_ms"
    }
    assert quantiles == {"0.5": timing.summary()["p50"], "0.9": timing.summary()["p90"]}  # type: ignore[index]
    state = {s.labels["name"]: s.value for s in families["arcas_state"]}
    assert state["tracks"] == 5 and state["paused"] == 1.0 and "name" not in state  # text is not a number
    assert families["arcas_healthy"][0].value == 1.0


def test_a_service_serves_its_metrics_and_a_taken_port_is_a_clear_error(
    processes: Processes, router_endpoint: str
) -> None:
    port = free_ports(1)
    tracker = processes.python(
        "-m", "services.tracker", "--bus.site", "metrics", "--bus.connect", router_endpoint,
        "--instance", "m1", "--metrics.port", str(port),
    )  # fmt: skip

    assert wait_until(lambda: _get(port) is not None, 30.0, interval_s=0.2)
    families = scrape(port)
    assert families["arcas_healthy"][0].labels == {"service": "tracker", "instance": "m1"}
    assert "arcas_state" in families and "arcas_events" in families
    clash = processes.python(
        "-m", "services.tracker", "--bus.site", "metrics", "--bus.connect", router_endpoint,
        "--instance", "m2", "--metrics.port", str(port),
    )  # fmt: skip
    out, _ = clash.communicate(timeout=60)
    assert clash.returncode == 1 and f"cannot serve metrics on 127.0.0.1:{port}" in out
    tracker.send_signal(signal.SIGTERM)
    assert tracker.wait(20) == 0


def test_free_ports_are_consecutive_bindable_and_below_the_ephemeral_range() -> None:
    """Ports the kernel may hand to an outgoing connection at any moment are never chosen."""
    import socket

    from arcas.loopback import LOWEST_PORT, _ephemeral_low

    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        base = free_ports(9, kind)
        assert base >= LOWEST_PORT and base + 9 <= _ephemeral_low()
        sockets = [socket.socket(socket.AF_INET, kind) for _ in range(9)]
        try:
            for k, s in enumerate(sockets):
                s.bind(("127.0.0.1", base + k))
        finally:
            for s in sockets:
                s.close()
