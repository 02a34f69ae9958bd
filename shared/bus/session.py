"""The thin layer between ARCAS code and a Zenoh session.

``Bus`` owns one session and everything declared on it; closing the bus undeclares them and closes
the session (a process that exits with a live session hangs, see docs/architecture.md).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import zenoh

from shared.bus.inbox import Inbox, RawSample
from shared.bus.settings import BusSettings, zenoh_config
from shared.bus.status import StatusBoard
from shared.errors import BusError, SchemaError
from shared.schemas import Message, decode, encode, encode_fields, zenoh_encoding_string
from shared.topics import Topics

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)

Congestion = Literal["drop", "block"]
PriorityName = Literal[
    "real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low", "background"
]

_PRIORITIES: dict[str, zenoh.Priority] = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive_low": zenoh.Priority.INTERACTIVE_LOW,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
    "background": zenoh.Priority.BACKGROUND,
}
_CONGESTION = {"drop": zenoh.CongestionControl.DROP, "block": zenoh.CongestionControl.BLOCK}


@dataclass
class TypedPublisher:
    """Publishes one message type on one key."""

    key: str
    message_cls: type[Message]
    _publisher: zenoh.Publisher

    def put(self, message: Message) -> int:
        if not isinstance(message, self.message_cls):
            raise TypeError(f"{self.key} carries {self.message_cls.__name__}, got {type(message).__name__}")
        payload = encode(message)
        self._publisher.put(payload)
        return len(payload)

    def has_subscribers(self) -> bool:
        """Whether any subscriber matches the key now (Zenoh's matching status): a message built only
        for someone who listens can be skipped."""
        status: Any = self._publisher.matching_status  # a MatchingStatus (the 1.x stub says bool)
        return bool(getattr(status, "matching", status))

    def put_encoded(self, message: Message) -> bytes:
        """``put``, returning the payload (kept by a producer that also answers for its latest)."""
        if not isinstance(message, self.message_cls):
            raise TypeError(f"{self.key} carries {self.message_cls.__name__}, got {type(message).__name__}")
        payload = encode(message)
        self._publisher.put(payload)
        return payload

    def put_fields(self, fields: dict[str, Any]) -> int:
        """Publish a message given as its ``model_dump(mode="python")``, built by the producer without
        the objects (the tracker's track list, from its arrays)."""
        payload = encode_fields(self.message_cls, fields)
        self._publisher.put(payload)
        return len(payload)


class PublisherFamily:
    """Typed publishers keyed by ids; each is declared once, when its key is first used."""

    def __init__(self, declare: Callable[..., TypedPublisher]) -> None:
        self._declare = declare
        self._publishers: dict[tuple[str, ...], TypedPublisher] = {}

    def put(self, ids: tuple[str, ...], message: Message) -> int:
        return self.get(ids).put(message)

    def get(self, ids: tuple[str, ...]) -> TypedPublisher:
        publisher = self._publishers.get(ids)
        if publisher is None:
            publisher = self._publishers[ids] = self._declare(*ids)
        return publisher

    def __len__(self) -> int:
        return len(self._publishers)

    def __contains__(self, ids: object) -> bool:
        return (ids if isinstance(ids, tuple) else (ids,)) in self._publishers


class Bus:
    """One Zenoh session and what is declared on it. Use ``open_bus`` to get one."""

    def __init__(self, session: zenoh.Session, settings: BusSettings, stack: ExitStack) -> None:
        self.session = session
        self.settings = settings
        self.topics = Topics(settings.site)
        self._stack = stack

    def publisher(
        self,
        key: str,
        message_cls: type[Message],
        *,
        congestion: Congestion = "drop",
        priority: PriorityName = "data",
        express: bool = False,
    ) -> TypedPublisher:
        """Declare a publisher. ``block`` for data that must not be lost (packets), ``drop`` for data
        where only the newest matters (hazards); ``express`` sends without batching (lowest latency)."""
        pub = self.session.declare_publisher(
            key,
            encoding=zenoh.Encoding(zenoh_encoding_string(message_cls)),
            congestion_control=_CONGESTION[congestion],
            priority=_PRIORITIES[priority],
            express=express,
        )
        self._stack.callback(pub.undeclare)
        return TypedPublisher(key, message_cls, pub)

    def publishers(
        self,
        key_for: Callable[..., str],
        message_cls: type[Message],
        *,
        congestion: Congestion = "drop",
        priority: PriorityName = "data",
        express: bool = False,
    ) -> PublisherFamily:
        """Publishers on keys made by ``key_for(*ids)`` (one per headset, group...), declared on first use."""
        return PublisherFamily(
            lambda *ids: self.publisher(
                key_for(*ids), message_cls, congestion=congestion, priority=priority, express=express
            )
        )

    def subscribe(
        self,
        key: str,
        inbox: Inbox,
        *,
        name: str | None = None,
        depth: int = 16,
        accepts: type[Message] | None = None,
        min_interval_s: float | None = None,
    ) -> str:
        """Route samples on ``key`` into ``inbox`` under ``name`` (default: the key). Returns the name.

        With ``accepts`` (the message type the key carries) a sample over that type's byte limit is
        refused before it is copied, and the queue holds at most ``depth`` such samples' bytes. With
        ``min_interval_s`` a sample that comes sooner than that after the last one taken on the same key
        is skipped before it is copied or decoded (a consumer that needs 40 of a headset's 72 poses a
        second)."""
        name = name or key
        max_sample = accepts.wire_limits.max_bytes if accepts is not None else None
        inbox.add_queue(name, depth, None if max_sample is None else depth * max_sample, max_sample)
        taken: dict[str, float] = {}  # key -> when its last sample was taken

        def on_sample(sample: zenoh.Sample) -> None:
            # Runs on a Zenoh thread: copy out and hand off, nothing else.
            payload = sample.payload
            if not inbox.accepts(name, len(payload)):
                return
            if min_interval_s is not None:
                at, where = time.monotonic(), str(sample.key_expr)
                if at - taken.get(where, -1e9) < min_interval_s:
                    return
                if len(taken) >= 4096 and where not in taken:
                    taken.pop(next(iter(taken)))  # bounded: the first key seen goes
                taken[where] = at
            inbox.push(RawSample(name, str(sample.key_expr), payload.to_bytes(), time.time()))

        sub = self.session.declare_subscriber(key, on_sample)
        self._stack.callback(sub.undeclare)
        return name

    def subscribe_direct(self, key: str, handler: Callable[[RawSample], None], max_bytes: int) -> None:
        """Call ``handler`` on the Zenoh thread that delivers each sample on ``key``, with no queue and no
        thread hop in between (each hop costs a wake-up: about 0.4 ms on a busy 2-core box). For the one
        input on a stage's latency path, whose handler is short, never blocks and never raises;
        samples over ``max_bytes`` are dropped before they are copied."""

        def on_sample(sample: zenoh.Sample) -> None:
            payload = sample.payload
            if len(payload) > max_bytes:
                return
            handler(RawSample(key, str(sample.key_expr), payload.to_bytes(), time.time()))

        sub = self.session.declare_subscriber(key, on_sample)
        self._stack.callback(sub.undeclare)

    def declare_alive(self, service: str, instance: str) -> None:
        token = self.session.liveliness().declare_token(self.topics.alive(service, instance))
        self._stack.callback(token.undeclare)

    def serve_latest(self, key: str, latest: Callable[[], bytes | None], message_cls: type[Message]) -> None:
        """Answer queries on ``key`` with ``latest()`` (nothing while it is None): a consumer that wants
        only some of a stream (a view showing one cloud in ten) pulls when it suits it instead of taking
        every sample when it is published."""
        encoding = zenoh.Encoding(zenoh_encoding_string(message_cls))

        def reply(query: zenoh.Query) -> None:
            try:
                payload = latest()
                if payload is not None:
                    query.reply(key, payload, encoding=encoding)
            except Exception as exc:  # never into Zenoh's thread
                log.warning("reply on %s failed: %r", key, exc)

        queryable = self.session.declare_queryable(key, reply)
        self._stack.callback(queryable.undeclare)

    def serve_status(self, board: StatusBoard) -> None:
        """Answer ``status/<service>/<instance>`` queries with the board's snapshot as JSON."""
        key = self.topics.status(board.service, board.instance)
        queryable = self.session.declare_queryable(key)

        def serve() -> None:
            for query in queryable:  # ends when the queryable is undeclared
                try:
                    body = board.snapshot().model_dump_json().encode()
                    query.reply(key, body, encoding=zenoh.Encoding.APPLICATION_JSON)
                except Exception as exc:  # a failed reply must not end the status thread
                    log.warning("status reply failed: %r", exc)
                finally:
                    # The final reply is sent when the query is dropped; holding it makes the caller wait
                    # for its whole timeout.
                    query.drop()

        thread = threading.Thread(target=serve, name=f"status-{board.service}", daemon=True)
        thread.start()
        self._stack.callback(thread.join, 2.0)
        self._stack.callback(queryable.undeclare)

    def get_bytes(self, selector: str, timeout_s: float = 2.0) -> list[tuple[str, bytes]]:
        """Query ``selector`` and return (key, payload) of each good reply."""
        return [
            (str(reply.ok.key_expr), reply.ok.payload.to_bytes())
            for reply in self.session.get(selector, timeout=timeout_s)
            if reply.ok is not None
        ]

    def get_json(self, selector: str, timeout_s: float = 2.0) -> list[tuple[str, Any]]:
        """Query ``selector`` and return (key, parsed JSON) of each good reply."""
        import json

        out: list[tuple[str, Any]] = []
        for key, payload in self.get_bytes(selector, timeout_s):
            try:
                out.append((key, json.loads(payload)))
            except ValueError:
                log.warning("non-JSON reply on %s", key)
        return out

    def alive_keys(self, selector: str, timeout_s: float = 2.0) -> list[str]:
        return [
            str(r.ok.key_expr) for r in self.session.liveliness().get(selector, timeout=timeout_s) if r.ok
        ]


STOP_POLL_S = 0.1


def _open_session(conf: zenoh.Config, settings: BusSettings, stop: threading.Event | None) -> zenoh.Session:
    """``zenoh.open`` that a stop request can interrupt.

    A client waiting for its router blocks inside ``zenoh.open`` (native code, where Python cannot run a
    signal handler), so the session is opened on a helper thread while this one watches ``stop``. Asked
    to stop before the session exists, the process leaves at once: there is nothing to close yet.
    """
    if stop is None:
        return zenoh.open(conf)
    result: dict[str, object] = {}

    def target() -> None:
        try:
            result["session"] = zenoh.open(conf)
        except Exception as exc:  # handed to the caller below
            result["error"] = exc

    opener = threading.Thread(target=target, name="zenoh-open", daemon=True)
    opener.start()
    while opener.is_alive():
        opener.join(STOP_POLL_S)
        if stop.is_set() and opener.is_alive():
            log.info("stopped while waiting for the router at %s", settings.connect)
            os._exit(0)
    if "error" in result:
        raise result["error"]  # type: ignore[misc]
    session = result["session"]
    assert isinstance(session, zenoh.Session)
    return session


@contextmanager
def open_bus(settings: BusSettings, stop: threading.Event | None = None) -> Iterator[Bus]:
    """Open a session from settings; everything declared through the bus is undeclared on exit.

    With ``stop`` (the service's stop flag) a wait for an absent router ends when the flag is set.
    """
    try:
        session = _open_session(zenoh_config(settings), settings, stop)
    except zenoh.ZError as exc:
        raise BusError(
            f"cannot open a Zenoh session ({settings.mode}, connect={settings.connect}, "
            f"listen={settings.listen}): {exc}"
        ) from None
    with ExitStack() as stack:
        stack.callback(session.close)  # runs last
        yield Bus(session, settings, stack)


def decode_or_count(sample: RawSample, expected: type[M], board: StatusBoard) -> M | None:
    """The message in ``sample``, or None after counting why it was rejected."""
    try:
        return decode(sample.payload, expected)
    except SchemaError as exc:
        board.reject(exc.reason, f"{sample.key}: {exc.detail}")
        return None
