"""Prometheus metrics of a service (``prometheus-client``), read from the same board ``arcas status`` reads.

At each scrape the service's ``StatusBoard`` snapshot becomes metric families, all labelled with the
service and instance:

- ``arcas_events_total{name}``: its counters (messages received, published, dropped, ...);
- ``arcas_rejected_total{reason}``: inputs refused, by reason;
- ``arcas_healthy``, ``arcas_uptime_seconds``;
- ``arcas_timing_ms{name, quantile}``: every timing the status reports as ``{"p50", "p90"}`` — the
  services keep them over a sliding window of recent samples (``Timings``), so they are exposed as the
  window's quantiles (a summary's quantiles), not as a histogram's cumulative buckets;
- ``arcas_state{name}``: every other number in the status's state (queue depths, inbox drops,
  connected headsets, ...), booleans as 0 and 1.

Off unless ``metrics.port`` is set; it binds ``metrics.host`` (loopback by default).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from prometheus_client import start_http_server
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector, CollectorRegistry

from shared.bus.status import StatusBoard
from shared.errors import ConfigError
from shared.service.settings import MetricsSettings

QUANTILES = {"p50": "0.5", "p90": "0.9"}


class BoardCollector(Collector):
    """One service's status board as Prometheus metric families, built at each scrape."""

    def __init__(self, board: StatusBoard) -> None:
        self.board = board

    def collect(self) -> Iterator[Metric]:
        status = self.board.snapshot()
        who = [status.service, status.instance]
        labels = ["service", "instance"]
        events = CounterMetricFamily("arcas_events", "the service's counters", labels=[*labels, "name"])
        for name, value in sorted(status.counters.items()):
            events.add_metric([*who, name], value)
        yield events
        rejected = CounterMetricFamily(
            "arcas_rejected", "inputs refused, by reason", labels=[*labels, "reason"]
        )
        for reason, value in sorted(status.rejected.items()):
            rejected.add_metric([*who, reason], value)
        yield rejected
        yield _gauge("arcas_healthy", "1 while every loop makes progress", labels, who, float(status.healthy))
        yield _gauge(
            "arcas_uptime_seconds", "seconds since the service started", labels, who, status.uptime_s
        )
        timings = GaugeMetricFamily(
            "arcas_timing_ms", "recent quantiles of a timing, ms", labels=[*labels, "name", "quantile"]
        )
        state = GaugeMetricFamily("arcas_state", "a number of the service's state", labels=[*labels, "name"])
        for path, number in leaves(status.state):
            *head, last = path
            if last in QUANTILES and head:
                timings.add_metric([*who, ".".join(head), QUANTILES[last]], number)
            else:
                state.add_metric([*who, ".".join(path)], number)
        yield timings
        yield state


def _gauge(name: str, text: str, labels: list[str], who: list[str], value: float) -> GaugeMetricFamily:
    family = GaugeMetricFamily(name, text, labels=labels)
    family.add_metric(who, float(value))
    return family


def leaves(value: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], float]]:
    """Every number under ``value`` (nested dicts) with its path; booleans as 0/1, the rest skipped."""
    if isinstance(value, dict):
        for key, inner in value.items():
            yield from leaves(inner, (*path, str(key)))
    elif isinstance(value, bool):
        yield path, 1.0 if value else 0.0
    elif isinstance(value, int | float) and path:
        yield path, float(value)


def serve_metrics(board: StatusBoard, settings: MetricsSettings) -> Any:
    """Start /metrics for ``board`` (a daemon thread); returns the server, or None when off."""
    if settings.port is None:
        return None
    registry = CollectorRegistry(auto_describe=False)
    registry.register(BoardCollector(board))
    try:
        server, _thread = start_http_server(settings.port, settings.host, registry=registry)
    except OSError as exc:
        raise ConfigError(
            f"cannot serve metrics on {settings.host}:{settings.port}: {exc.strerror}"
        ) from None
    return server
