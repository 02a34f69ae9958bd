"""Runs one service process: settings in, session open, alive and answering status, stopped by a signal.

A service supplies ``setup(ctx)`` that declares its publishers and subscriptions and returns the
handlers for its inbox; the runner then drives the inbox until SIGINT/SIGTERM. A handler that raises
is counted (``handler_errors`` and the status's ``last_error``) and the service goes on.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Any, Generic, TypeVar

from shared.bus import Bus, Inbox, RawSample, StatusBoard, decode_or_count, open_bus
from shared.errors import ArcasError, ConfigError
from shared.schemas import Message
from shared.service.metrics import serve_metrics
from shared.service.settings import ServiceSettings, load_settings
from shared.service.watchdog import Watchdog

log = logging.getLogger(__name__)

S = TypeVar("S", bound=ServiceSettings)

INBOX_POLL_S = 0.1  # how often the loop looks at the stop flag; bounds shutdown latency
SHUTDOWN_GRACE_S = 2.0

Handler = Callable[[RawSample], None]


@dataclass
class ServiceContext(Generic[S]):
    name: str
    settings: S
    bus: Bus
    board: StatusBoard
    inbox: Inbox
    stop: threading.Event
    watchdog: Watchdog
    tickers: list[tuple[float, Callable[[], None]]] = field(default_factory=list)
    shutdown_hooks: list[Callable[[], None]] = field(default_factory=list)

    def every(self, period_s: float, fn: Callable[[], None]) -> None:
        """Call ``fn`` on the service loop about every ``period_s`` seconds."""
        self.tickers.append((period_s, fn))

    def direct(
        self, key: str, expected: type[Message], counter: str, then: Callable[[Any, RawSample], None]
    ) -> None:
        """Decode ``expected`` on ``key`` and call ``then`` on the Zenoh thread that delivered it, not on the
        service loop: the latency path of a stage. ``then`` must be short; share state with the loop's
        handlers under a lock. Rejections and failures are counted like the loop's."""
        board = self.board

        def handle(sample: RawSample) -> None:
            try:
                message = decode_or_count(sample, expected, board)
                if message is None:
                    return
                board.count(counter)
                then(message, sample)
            except Exception as exc:  # never into Zenoh's thread
                board.count("handler_errors")
                board.error(f"{sample.key}: {type(exc).__name__}: {exc}")
                log.exception("handler for %s failed; continuing", sample.key)

        self.bus.subscribe_direct(key, handle, expected.wire_limits.max_bytes)

    def on_shutdown(self, fn: Callable[[], None]) -> None:
        """Call ``fn`` once the loop has stopped, before the session closes (join your threads here)."""
        self.shutdown_hooks.append(fn)


Setup = Callable[[ServiceContext[S]], dict[str, Handler]]


class JsonLines(logging.Formatter):
    """One JSON object per record, for log shippers (Loki, Fluent Bit, journald's JSON)."""

    def __init__(self, service: str, instance: str) -> None:
        super().__init__()
        self.service, self.instance = service, instance

    def format(self, record: logging.LogRecord) -> str:
        entry = {
            "t": record.created,
            "level": record.levelname,
            "service": self.service,
            "instance": self.instance,
            "logger": record.name,
            "message": record.getMessage(),
        }
        if record.exc_info:
            entry["exception"] = self.formatException(record.exc_info)
        return json.dumps(entry)


def configure_logging(level: str, service: str = "", instance: str = "", log_format: str = "text") -> None:
    """Every line names the service and instance it comes from (many processes share one log)."""
    handler = logging.StreamHandler(sys.stderr)
    if log_format == "json":
        handler.setFormatter(JsonLines(service, instance))
    else:
        who = f"{service}/{instance} " if service else ""
        handler.setFormatter(logging.Formatter(f"%(asctime)s %(levelname)s {who}%(name)s: %(message)s"))
    logging.basicConfig(level=level, handlers=[handler], force=True)


def _install_signal_handlers(stop: threading.Event) -> None:
    def on_signal(signum: int, frame: FrameType | None) -> None:
        if stop.is_set():  # second signal: the graceful path is stuck, leave now
            sys.stderr.write("second signal, exiting at once\n")
            import os

            os._exit(1)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)


def _run_loop(ctx: ServiceContext[Any], handlers: dict[str, Handler]) -> None:
    next_tick = [time.monotonic() + period for period, _ in ctx.tickers]
    while not ctx.stop.is_set():
        ctx.watchdog.tick()
        sample = ctx.inbox.get(INBOX_POLL_S)
        if sample is not None:
            try:
                handlers[sample.subscription](sample)
            except Exception as exc:
                ctx.board.count("handler_errors")
                ctx.board.error(f"{sample.key}: {type(exc).__name__}: {exc}")
                log.exception("handler for %s failed; continuing", sample.key)
        now = time.monotonic()
        for i, (period, fn) in enumerate(ctx.tickers):
            if now >= next_tick[i]:
                next_tick[i] = now + period
                try:
                    fn()
                except Exception as exc:
                    ctx.board.count("ticker_errors")
                    ctx.board.error(f"{type(exc).__name__}: {exc}")
                    log.exception("periodic task failed; continuing")


def serve(name: str, settings: S, setup: Setup[S], stop: threading.Event | None = None) -> None:
    """Run a service until ``stop`` is set (the signal handlers set it when run from ``main``)."""
    stop = stop or threading.Event()
    board = StatusBoard(name, settings.instance)
    inbox = Inbox()
    watchdog = Watchdog(settings.watchdog_s)
    board.watch_with(watchdog.stalled)
    if settings.nice:
        os.nice(settings.nice)  # before any thread exists (the session's among them): niceness is per thread
    with open_bus(settings.bus, stop) as bus:
        ctx = ServiceContext(name, settings, bus, board, inbox, stop, watchdog)
        metrics = serve_metrics(board, settings.metrics)  # before setup: a taken port fails first
        if metrics is not None:
            ctx.on_shutdown(metrics.shutdown)
        handlers = setup(ctx)
        board.add_state_provider(
            lambda: {"inbox_dropped": inbox.dropped(), "inbox_oversize": inbox.oversize()}
        )
        bus.serve_status(board)
        bus.declare_alive(name, settings.instance)
        log.info(
            "%s/%s up on site %s (%s, connect=%s)",
            name,
            settings.instance,
            settings.bus.site,
            settings.bus.mode,
            settings.bus.connect,
        )
        try:
            _run_loop(ctx, handlers)
        finally:
            stop.set()
            inbox.close()
            log.info("%s/%s stopping", name, settings.instance)
            for hook in reversed(ctx.shutdown_hooks):
                try:
                    hook()
                except Exception:
                    log.exception("shutdown step failed")
            watchdog.close()


def main_for(name: str, settings_cls: type[S], setup: Setup[S], argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m services.<name>`` and ``arcas <name>``: returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        settings = load_settings(settings_cls, argv, prog=f"arcas {name.replace('_', '-')}")
    except ConfigError as exc:
        sys.stderr.write(f"{exc}\n")
        return 2
    configure_logging(settings.log_level, name, settings.instance, settings.log_format)
    stop = threading.Event()
    _install_signal_handlers(stop)
    try:
        serve(name, settings, setup, stop)
    except ArcasError as exc:
        log.error("%s", exc)
        return 1
    return 0
