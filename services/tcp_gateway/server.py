"""The headset TCP server: asyncio, one task per connection, nothing here blocks on the bus.

The bus side calls ``on_hazards`` (the hazards stage's ``SiteHazards``: what each wearer is warned
about, already decided) and ``on_transform`` through ``loop.call_soon_threadsafe``; the server
publishes what headsets send through ``BusOut``. It does no risk work: it predicts each item from the
stage's time to its send time, converts it to the headset's convention and writes the bytes.
Connections are asyncio Protocols: frames are parsed out of whatever arrives, with no coroutine per
frame (7,200 poses a second from 100 headsets). A hazards frame is written straight to the socket
while its buffer is under ``write_buffer_limit`` (the low-latency path); a slow reader instead keeps
exactly one pending hazards frame, the newest, and each one it replaces is counted as dropped, so
memory never grows.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import ssl
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import msgpack
import numpy as np

from services.tcp_gateway import wire
from services.tcp_gateway.tls import TlsServer, serve_tls
from shared.bus import StatusBoard
from shared.errors import ConfigError
from shared.headset_protocol import conventions
from shared.headset_protocol.protocol import (
    CLIENT_FRAMES,
    DEFAULT_MAX_FRAME,
    HEADER,
    ITEM_FIELDS,
    PROTOCOL_VERSIONS,
    Calibrate,
    Convention,
    Group,
    Hello,
    Ping,
    ProtocolError,
    check_length,
    decode_payload,
    encode_frame,
    parse_model,
    parse_pose,
)
from shared.headset_protocol.tokens import TokenFile
from shared.schemas import (
    CalibrationCommand,
    FrameTransform,
    GroupCommand,
    HeadsetPose,
    SiteHazards,
)
from shared.schemas.hazards import CUES, RISKS, HazardTarget
from shared.service.timings import Timings

log = logging.getLogger(__name__)


class BusOut(Protocol):
    def pose(self, pose: HeadsetPose) -> None: ...
    def calibrate(self, command: CalibrationCommand) -> None: ...
    def group(self, command: GroupCommand) -> None: ...


@dataclass(frozen=True)
class GatewayConfig:
    host: str = "0.0.0.0"
    port: int = 7800
    max_frame: int = DEFAULT_MAX_FRAME
    auth_timeout_s: float = 3.0
    heartbeat_every_s: float = 1.0
    silence_timeout_s: float = 3.0
    tokens: dict[str, str] = field(default_factory=dict)
    open_access: bool = False  # accept any token (a lab bench, never a street)
    # Ids that may only watch a headset (read-only): sent its hazards, calibration and poses (the web view)
    observers: frozenset[str] = frozenset()
    max_observers_per_headset: int = 4
    observer_pose_hz: float = 20.0  # the watched headset's poses, at most this often to each observer
    reuse_port: bool = False  # several gateway processes share the port; the kernel spreads headsets
    write_buffer_limit: int = 256 * 1024
    control_queue: int = 64
    pose_stale_s: float = 1.0
    # Without hazards from the bus for this long (the hazards stage is down or cut off), a headset that
    # sends poses gets stale frames with no items at idle_hazards_hz: it can say "no data".
    idle_hazards_hz: float = 20.0
    idle_after_s: float = 0.3
    # LiDAR data older than this is never predicted forward: its items are left out, the frame says stale
    max_data_age_s: float = 0.4
    max_connections: int = 1024
    max_connections_per_address: int = 64
    close_grace_s: float = 1.0  # a closed peer that stops reading is cut off after this
    tls: ssl.SSLContext | None = None  # None: plain TCP (the service allows it only when told)
    tls_engine: str = "sslsocket"  # tls.py's transport, or "asyncio": the standard library's own
    tls_handshake_timeout_s: float = 10.0
    tokens_file: Path | None = None  # hashed tokens (tokens.py), reread when the file changes
    auth_failure_delay_s: float = 0.5  # every failed hello is answered after this, whatever failed
    max_known_headsets: int = 1024  # headsets remembered from the bus before any of them connects
    # An address that failed authentication max_auth_failures times is refused for auth_backoff_s,
    # doubled at each further failure up to auth_backoff_max_s; auth_window_s of quiet forgets it. A
    # token cannot be guessed at thousands per second, nor at ten a minute for long.
    max_auth_failures: int = 10
    auth_window_s: float = 60.0
    auth_backoff_s: float = 1.0
    auth_backoff_max_s: float = 300.0
    # Up to this many items in one update are packed one by one, more in one array pass (the two give
    # the same bytes; `arcas bench gateway --broadcast-only --clients 1` and 100 time both).
    pack_one_by_one_up_to: int = 256


@dataclass(frozen=True)
class ItemFields:
    """The vector fields of every item, (items, k), predicted and in each one's headset convention."""

    p: np.ndarray
    v: np.ndarray
    size: np.ndarray
    q: np.ndarray
    eip: np.ndarray


@dataclass
class HeadsetState:
    """What the gateway knows of a headset; it outlives connections, so a reconnect resumes."""

    headset_id: str
    session_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    convention: Convention = "unity"
    fov_deg: float = 106.0
    group: str | None = None
    offsets: deque[float] = field(default_factory=lambda: deque(maxlen=16))
    clock_offset_s: float | None = None
    calibration: dict[str, Any] | None = None  # the last calibration frame, sent again on reconnect
    last_pose_s: float = 0.0  # server time of its newest pose

    @property
    def calibrated(self) -> bool:
        return self.calibration is not None and self.calibration["status"] == "calibrated"


class Connection:
    """One headset's socket: frames parsed out of what arrives, writes straight to the transport."""

    def __init__(self, transport: asyncio.WriteTransport, config: GatewayConfig) -> None:
        self.transport = transport
        self.state: HeadsetState | None = None
        self.control: deque[bytes] = deque(maxlen=config.control_queue)  # held while the socket is full
        self.pending_hazards: tuple[bytes, float] | None = None
        self.last_hazards_s = 0.0  # when it was last sent a hazards frame
        self.paused = False  # the transport's buffer is over its high-water mark: a slow reader
        self.last_rx = time.monotonic()
        self.closed = False
        self.seq = 0
        self.buffer = bytearray()
        self.auth_timer: asyncio.TimerHandle | None = None
        self.abort_timer: asyncio.TimerHandle | None = None
        self.peer = str(transport.get_extra_info("peername"))
        self.address = self.peer  # the peer's host: connections are capped per address
        self.counted = False  # holds a place under the connection caps
        self.observing: str | None = None  # an observer's: the headset it watches
        self.last_pose_sent = 0.0  # an observer's: when it was last sent the watched headset's pose


class _HeadsetProtocol(asyncio.Protocol):
    """asyncio's transport callbacks for one connection; the Gateway does the work."""

    def __init__(self, gateway: Gateway) -> None:
        self.gateway = gateway
        self.conn: Connection | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.WriteTransport)
        self.conn = self.gateway._accept(transport)

    def data_received(self, data: bytes) -> None:
        assert self.conn is not None
        self.gateway._received(self.conn, data)

    def pause_writing(self) -> None:
        assert self.conn is not None
        self.conn.paused = True

    def resume_writing(self) -> None:
        assert self.conn is not None
        self.conn.paused = False
        self.gateway._flush(self.conn)

    def connection_lost(self, exc: Exception | None) -> None:
        assert self.conn is not None
        self.gateway._lost(self.conn)


class Gateway:
    def __init__(self, config: GatewayConfig, bus: BusOut, board: StatusBoard) -> None:
        self.config = config
        self.bus = bus
        self.board = board
        self.headsets: dict[str, HeadsetState] = {}
        self.connections: dict[str, Connection] = {}  # by headset id, authenticated only
        self.observers: dict[str, list[Connection]] = {}  # by the headset id they watch
        self.latency_ms = Timings(window=200_000)  # a whole benchmark run of frames
        self.queue_ms = Timings()  # hazards on the bus -> their broadcast starts
        self.broadcast_ms = Timings()  # one broadcast to every headset
        self._packer = msgpack.Packer(use_bin_type=True)  # reused: packb builds one per call
        labels = [
            self._packer.pack(RISKS[r])
            + self._packer.pack(CUES[c])
            + self._packer.pack(("right" if sr else "left") if c == 2 else None)
            + self._packer.pack(("up" if up else "down") if c == 2 else None)
            for r in range(3)
            for c in range(3)
            for sr in (0, 1)
            for up in (0, 1)
        ]
        self._label_table, self._label_lengths = wire.byte_table(labels)
        self.last_hazards: SiteHazards | None = None
        self.per_address: dict[str, int] = {}
        # by address: (failures, last failure, refused until), bounded (see _auth_failed)
        self.auth_failures: dict[str, tuple[int, float, float]] = {}
        self.token_file = TokenFile(config.tokens_file) if config.tokens_file is not None else None
        self.open_connections = 0
        self.server: asyncio.AbstractServer | TlsServer | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    # --- lifecycle ----------------------------------------------------------------------------------

    async def start(self) -> int:
        loop = asyncio.get_running_loop()
        if self.config.tls is not None and self.config.tls_engine == "sslsocket":
            self.server = await serve_tls(
                lambda: _HeadsetProtocol(self),
                self.config.host,
                self.config.port,
                self.config.tls,
                reuse_port=self.config.reuse_port,
                handshake_timeout_s=self.config.tls_handshake_timeout_s,
                on_handshake_failed=self._handshake_failed,
            )
        else:
            self.server = await loop.create_server(
                lambda: _HeadsetProtocol(self),
                self.config.host,
                self.config.port,
                reuse_port=self.config.reuse_port or None,
                ssl=self.config.tls,
                ssl_handshake_timeout=self.config.tls_handshake_timeout_s if self.config.tls else None,
            )
        self._spawn(self._heartbeats())
        self._spawn(self._idle_hazards())
        port = int(self.server.sockets[0].getsockname()[1])
        log.info(
            "headset gateway listening on %s:%d (%s)",
            self.config.host,
            port,
            "TLS" if self.config.tls is not None else "plain TCP",
        )
        return port

    async def stop(self) -> None:
        if self.server is not None:
            self.server.close()
        for conn in self._authenticated():
            self._close(conn, "server_stopping", "the gateway is shutting down")
        await asyncio.sleep(0)  # let the transports write their last frames
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # --- one connection -----------------------------------------------------------------------------

    def _accept(self, transport: asyncio.WriteTransport) -> Connection:
        conn = Connection(transport, self.config)
        transport.set_write_buffer_limits(high=self.config.write_buffer_limit)
        peer = transport.get_extra_info("peername")
        conn.address = str(peer[0]) if isinstance(peer, tuple) and peer else conn.peer
        held = self.per_address.get(conn.address, 0)
        if self._throttled(conn.address):
            return self._refuse(conn, "auth_throttled", f"{conn.address}: too many failed hellos")
        if self.open_connections >= self.config.max_connections:
            return self._refuse(conn, "too_many_connections", f"{self.config.max_connections} open")
        if held >= self.config.max_connections_per_address:
            return self._refuse(
                conn, "too_many_from_address", f"{conn.address} holds {held} connections already"
            )
        self.per_address[conn.address] = held + 1
        self.open_connections += 1
        conn.counted = True
        self.board.count("connections_accepted")
        conn.auth_timer = asyncio.get_running_loop().call_later(
            self.config.auth_timeout_s, self._auth_timeout, conn
        )
        return conn

    def _handshake_failed(self, address: str, reason: str) -> None:
        """Not TLS, or not a TLS this server speaks: closed having been sent nothing."""
        self.board.reject("tls_handshake_failed", f"{address}: {reason}")

    def _throttled(self, address: str) -> bool:
        entry = self.auth_failures.get(address)
        if entry is None:
            return False
        _, last, until = entry
        now = time.monotonic()
        if now - max(last, until) > self.config.auth_window_s:
            del self.auth_failures[address]  # quiet long enough: forgotten
            return False
        return now < until

    def _auth_failed(self, address: str) -> None:
        if address not in self.auth_failures and len(self.auth_failures) >= 4096:
            self.auth_failures.pop(next(iter(self.auth_failures)))  # the oldest address: memory stays bounded
        now = time.monotonic()
        failures, last, until = self.auth_failures.get(address, (0, now, 0.0))
        if now - max(last, until) > self.config.auth_window_s:
            failures = 0
        failures += 1
        over = failures - self.config.max_auth_failures
        if over >= 0:  # refused from now, for a time that doubles with each further failure
            wait = min(self.config.auth_backoff_max_s, self.config.auth_backoff_s * 2.0**over)
            until = now + wait
        self.auth_failures[address] = (failures, now, until)
        self.board.set_state(auth_addresses_refused=sum(u > now for _, _, u in self.auth_failures.values()))

    def _refuse(self, conn: Connection, reason: str, detail: str) -> Connection:
        """Over a connection cap: counted, and cut at once (sent nothing, nothing kept)."""
        self.board.reject(reason, detail)
        conn.closed = True
        conn.transport.abort()
        return conn

    def _auth_timeout(self, conn: Connection) -> None:
        if conn.state is None and not conn.closed:
            self.board.reject("no_hello", f"{conn.peer} sent no hello in {self.config.auth_timeout_s} s")
            conn.closed = True
            conn.transport.close()  # unauthenticated: closed, sent nothing

    def _received(self, conn: Connection, data: bytes) -> None:
        """Every complete frame in what arrived; the length is checked before the body is awaited."""
        if conn.closed:
            return
        conn.last_rx = time.monotonic()
        buffer = conn.buffer
        buffer += data
        try:
            while len(buffer) >= HEADER.size:
                (length,) = HEADER.unpack_from(buffer)
                check_length(length, self.config.max_frame)
                end = HEADER.size + length
                if len(buffer) < end:
                    break
                message = decode_payload(bytes(buffer[HEADER.size : end]))
                del buffer[:end]
                if conn.state is None:
                    if conn.auth_timer is not None:
                        conn.auth_timer.cancel()
                    self._hello(conn, message)
                else:
                    self._dispatch(conn, message)
                if conn.closed:
                    return
        except ProtocolError as exc:
            self.board.reject(exc.code, f"{conn.peer}: {exc.message}")
            self._close(conn, exc.code, exc.message)

    def _lost(self, conn: Connection) -> None:
        if not conn.closed:
            self.board.count("connections_lost")
        conn.closed = True
        if conn.auth_timer is not None:
            conn.auth_timer.cancel()
        if conn.abort_timer is not None:
            conn.abort_timer.cancel()
        if conn.counted:
            conn.counted = False
            self.open_connections -= 1
            left = self.per_address.get(conn.address, 1) - 1
            if left > 0:
                self.per_address[conn.address] = left
            else:
                self.per_address.pop(conn.address, None)
        self._forget(conn)

    def _forget(self, conn: Connection) -> None:
        if conn.observing is not None:
            watching = self.observers.get(conn.observing, [])
            if conn in watching:
                watching.remove(conn)
            if not watching:
                self.observers.pop(conn.observing, None)
        elif conn.state is not None and self.connections.get(conn.state.headset_id) is conn:
            del self.connections[conn.state.headset_id]

    def _authenticated(self) -> list[Connection]:
        """Every connection past its hello: headsets, then observers."""
        return [*self.connections.values(), *(c for watching in self.observers.values() for c in watching)]

    def _hello(self, conn: Connection, message: dict[str, Any]) -> None:
        if message["type"] != "hello":
            raise ProtocolError("hello_expected", f"the first frame must be a hello, got {message['type']!r}")
        hello: Hello = parse_model(message, Hello)
        if not self.config.open_access and not self._token_ok(hello.headset_id, hello.token):
            self._auth_failed(conn.address)
            self.board.reject("auth_failed", f"{conn.peer}: headset {hello.headset_id!r}")
            conn.closed = True  # nothing more is read; the same answer comes after the same delay
            asyncio.get_running_loop().call_later(self.config.auth_failure_delay_s, self._refuse_hello, conn)
            return
        common = set(hello.versions) & set(PROTOCOL_VERSIONS)
        if not common:
            raise ProtocolError("unsupported_version", f"server speaks {list(PROTOCOL_VERSIONS)}")
        if hello.observe is not None or hello.headset_id in self.config.observers:
            self._observer_hello(conn, hello, max(common))
            return
        state = self.headsets.get(hello.headset_id)
        resumed = state is not None and hello.resume_session == state.session_id
        if state is None or not resumed:
            state = self.headsets[hello.headset_id] = self._fresh_state(hello, state)
        state.convention, state.fov_deg = hello.convention, hello.fov_deg
        old = self.connections.get(hello.headset_id)
        if old is not None and old is not conn:
            self._close(old, "replaced", "the headset connected again")
        conn.state = state
        self.connections[hello.headset_id] = conn
        self.board.count("sessions_resumed" if resumed else "sessions_started")
        self._send(
            conn,
            {
                "type": "welcome",
                "session_id": state.session_id,
                "server_time": time.time(),
                "version": max(common),
                "resumed": resumed,
                "hazard_fields": list(ITEM_FIELDS),
            },
        )
        if state.calibration is not None:
            self._send(conn, state.calibration)
        if hello.group is not None:
            state.group = hello.group
            self.bus.group(self._group_command(state, "join", hello.group, hello.primary))

    def _observer_hello(self, conn: Connection, hello: Hello, version: int) -> None:
        """A read-only connection watching ``hello.observe``: never a headset, never publishes anything."""
        if hello.observe is None:
            raise ProtocolError(
                "observer_only", f"{hello.headset_id!r} may only observe a headset (hello.observe)"
            )
        if hello.headset_id not in self.config.observers and not self.config.open_access:
            raise ProtocolError(
                "not_an_observer", f"{hello.headset_id!r} is not one of the gateway's observers"
            )
        watching = self.observers.get(hello.observe, [])
        if len(watching) >= self.config.max_observers_per_headset:
            raise ProtocolError(
                "too_many_observers", f"{hello.observe!r} is watched by {len(watching)} observers already"
            )
        conn.state = HeadsetState(hello.headset_id)  # its own: pings and clock offset only
        conn.observing = hello.observe
        self.observers[hello.observe] = [*watching, conn]
        self.board.count("observers_started")
        self._send(
            conn,
            {
                "type": "welcome",
                "session_id": conn.state.session_id,
                "server_time": time.time(),
                "version": version,
                "resumed": False,
                "hazard_fields": list(ITEM_FIELDS),
                "observing": hello.observe,
            },
        )
        target = self.headsets.get(hello.observe)
        if target is not None and target.calibration is not None:
            self._send(conn, target.calibration)

    def _refuse_hello(self, conn: Connection) -> None:
        if conn.transport.is_closing():  # the peer left while it waited
            return
        conn.closed = False  # to let _close send the error frame
        self._close(conn, "auth_failed", "that headset id and token are not allowed")

    def _token_ok(self, headset_id: str, token: str) -> bool:
        """Constant time, and the same answer and work for an unknown id as for a wrong token (an
        attacker learns nothing of which ids exist). Bytes, not str: compare_digest refuses non-ASCII str."""
        if self.token_file is not None and self.token_file.check(headset_id, token):
            return True
        expected = self.config.tokens.get(headset_id)
        given = token.encode("utf-8", "surrogatepass")
        match = hmac.compare_digest((expected if expected is not None else "\0" * 32).encode(), given)
        return expected is not None and match

    def _fresh_state(self, hello: Hello, previous: HeadsetState | None) -> HeadsetState:
        state = HeadsetState(hello.headset_id)
        if previous is not None:  # a new session of a known headset keeps what the bus told us about it
            state.calibration, state.group = previous.calibration, previous.group
        return state

    def _group_command(self, state: HeadsetState, action: str, group: str, primary: bool) -> GroupCommand:
        return GroupCommand(
            stamp_s=time.time(),
            frame_id=group,
            group_id=group,
            headset_id=state.headset_id,
            action=action,  # type: ignore[arg-type]
            primary=primary,
        )

    def _dispatch(self, conn: Connection, message: dict[str, Any]) -> None:
        state = conn.state
        assert state is not None
        kind = message["type"]
        if conn.observing is not None and kind not in ("heartbeat", "ping"):
            raise ProtocolError("read_only", f"an observer sends only heartbeat and ping, not {kind!r}")
        if kind == "pose":
            self._pose(state, message)
        elif kind == "heartbeat":
            pass
        elif kind == "ping":
            received = time.time()
            ping: Ping = parse_model(message, Ping)
            if ping.rtt_s is not None:
                state.offsets.append(received - ping.t0 - ping.rtt_s / 2)
                state.clock_offset_s = float(np.median(state.offsets))
            self._send(conn, {"type": "pong", "t0": ping.t0, "t1": received, "t2": time.time()})
        elif kind == "calibrate":
            calibrate: Calibrate = parse_model(message, Calibrate)
            self.bus.calibrate(
                CalibrationCommand(
                    stamp_s=time.time(),
                    frame_id=state.headset_id,
                    headset_id=state.headset_id,
                    action=calibrate.action,
                )
            )
        elif kind == "group":
            group: Group = parse_model(message, Group)
            group_id = group.group or state.group
            if group_id is None:
                raise ProtocolError("bad_field", "group: no group given and none joined")
            state.group = group_id if group.action != "leave" else None
            self.bus.group(self._group_command(state, group.action, group_id, group.primary))
        elif kind == "hello":
            raise ProtocolError("duplicate_hello", "hello was already sent on this connection")
        elif kind not in CLIENT_FRAMES:
            raise ProtocolError("unknown_type", f"unknown frame type {kind!r}")

    def _pose(self, state: HeadsetState, message: dict[str, Any]) -> None:
        t, p, q, tracking, slam = parse_pose(message)
        now = time.time()
        stamp = t + state.clock_offset_s if state.clock_offset_s is not None else now
        if abs(stamp - now) > 2.0:  # a clock that jumped: trust the arrival time
            self.board.count("pose_clock_unsynced")
            stamp = now
        p_rh = conventions.point_to_rh(state.convention, p)
        q_rh = conventions.quat_to_rh(state.convention, q)
        state.last_pose_s = stamp
        self.bus.pose(
            HeadsetPose.model_construct(  # validated by hand above, on the 72 Hz path
                stamp_s=stamp,
                frame_id=state.headset_id,
                headset_id=state.headset_id,
                position_m=p_rh,
                orientation_xyzw=q_rh,
                tracking_state=tracking,
                slam_session_id=slam,
                device_stamp_s=t,
                fov_deg=state.fov_deg,
            )
        )
        self.board.count("poses_received")
        watching = self.observers.get(state.headset_id) if self.observers else None
        if watching:
            self._pose_to_observers(state, watching, stamp, p, q, tracking)

    def _pose_to_observers(
        self,
        state: HeadsetState,
        watching: list[Connection],
        stamp: float,
        p: tuple[float, ...],
        q: tuple[float, ...],
        tracking: str,
    ) -> None:
        """The watched headset's pose as it sent it (its convention), so an observer can draw its view."""
        now = time.monotonic()
        frame: dict[str, Any] | None = None
        for conn in watching:
            if now - conn.last_pose_sent < 1.0 / self.config.observer_pose_hz:
                continue
            conn.last_pose_sent = now
            if frame is None:
                frame = {
                    "type": "pose",
                    "t": stamp,
                    "p": list(p),
                    "q": list(q),
                    "tracking": tracking,
                    "convention": state.convention,
                    "fov_deg": state.fov_deg,
                }
            self._send(conn, frame)

    def _send(self, conn: Connection, message: dict[str, Any]) -> None:
        frame = encode_frame(message)
        if not conn.paused and not conn.control:
            conn.transport.write(frame)
            return
        if len(conn.control) == conn.control.maxlen:
            self.board.count("control_frames_dropped")
        conn.control.append(frame)

    def _flush(self, conn: Connection) -> None:
        """The socket drained: what waited goes out, control frames first, then the newest hazards."""
        while conn.control and not conn.paused:
            conn.transport.write(conn.control.popleft())
        if conn.pending_hazards is not None and not conn.paused:
            frame, arrived = conn.pending_hazards
            conn.pending_hazards = None
            conn.transport.write(frame)
            if conn.observing is None:
                self.latency_ms.add((time.time() - arrived) * 1e3)
            self.board.count("hazard_frames_sent" if conn.observing is None else "observer_frames_sent")

    def _close(self, conn: Connection, code: str, message: str) -> None:
        if conn.closed:
            return
        conn.closed = True
        self._forget(conn)  # no more frames for it, and not counted again by the heartbeat check
        conn.transport.write(encode_frame({"type": "error", "code": code, "message": message}))
        conn.transport.close()  # after what is buffered, the error frame included
        if conn.transport.get_write_buffer_size():  # a peer that stopped reading never drains it
            conn.abort_timer = asyncio.get_running_loop().call_later(
                self.config.close_grace_s, self._abort, conn
            )
        self.board.count("connections_closed")

    def _reread_tokens(self) -> None:
        """A token added or revoked in the file counts from now; connected headsets whose token was
        revoked are closed."""
        if self.token_file is None:
            return
        try:
            changed = self.token_file.refresh()
        except ConfigError as exc:  # a broken file keeps the tokens read before
            self.board.error(str(exc))
            return
        if changed:
            self.board.count("token_file_reloads")
            for conn in self._authenticated():
                own_id = conn.state.headset_id if conn.state is not None else ""
                if own_id not in self.token_file.hashes and own_id not in self.config.tokens:
                    self._close(conn, "auth_failed", "the headset's token was revoked")

    def _abort(self, conn: Connection) -> None:
        if not conn.transport.is_closing() or conn.transport.get_write_buffer_size():
            self.board.count("connections_aborted")
        conn.transport.abort()

    async def _heartbeats(self) -> None:
        while True:
            await asyncio.sleep(self.config.heartbeat_every_s)
            self._reread_tokens()
            now = time.monotonic()
            for conn in self._authenticated():
                if now - conn.last_rx > self.config.silence_timeout_s:
                    self.board.reject(
                        "heartbeat_timeout", f"{conn.peer} silent for {now - conn.last_rx:.1f} s"
                    )
                    self._close(conn, "heartbeat_timeout", "nothing received for too long")
                    continue
                self._send(conn, {"type": "heartbeat", "t": time.time()})

    async def _idle_hazards(self) -> None:
        """While the bus brings no hazards (the hazards stage is down or cut off; it sends its own idle
        frames otherwise): a stale frame with no items to each headset that sends poses, so it can tell
        "no data" from "no hazard"."""
        period = 1.0 / self.config.idle_hazards_hz
        while True:
            await asyncio.sleep(period)
            now = time.time()
            quiet = [
                conn
                for conn in self.connections.values()
                if not conn.closed
                and conn.state is not None
                and now - conn.last_hazards_s > self.config.idle_after_s
                and now - conn.state.last_pose_s <= self.config.pose_stale_s
            ]
            if quiet:
                self.board.count("idle_frames_without_hazards", len(quiet))
                track_stamp = self.last_hazards.track_stamp_s if self.last_hazards is not None else 0.0
                self._send_items(
                    quiet, now, track_stamp, True, [0] * len(quiet), [b""] * len(quiet), now, True
                )

    # --- from the bus -------------------------------------------------------------------------------

    def on_transform(self, transform: FrameTransform) -> None:
        state = self.headsets.get(transform.headset_id)
        if state is None:
            if len(self.headsets) >= self.config.max_known_headsets:
                self.board.reject("too_many_headsets", f"transform for unknown {transform.headset_id}")
                return
            state = self.headsets[transform.headset_id] = HeadsetState(transform.headset_id)
        quality = transform.quality
        frame = {
            "type": "calibration",
            "status": transform.status,
            "progress": transform.progress,
            "rmse_m": quality.rmse_m if quality else None,
            "uncertainty_m": quality.uncertainty_m if quality else None,
            "mode": quality.mode if quality else None,
            "ego_track_id": quality.ego_track_id if quality else None,
            "failure_reason": transform.failure_reason,
        }
        changed = state.calibration is None or {
            k: v for k, v in state.calibration.items() if k != "progress"
        } != {k: v for k, v in frame.items() if k != "progress"}
        progressed = state.calibration is not None and state.calibration.get("progress") != frame["progress"]
        state.calibration = frame
        if changed or progressed:
            conn = self.connections.get(transform.headset_id)
            if conn is not None:
                self._send(conn, frame)
            for observer in self.observers.get(transform.headset_id, []):
                self._send(observer, frame)

    def on_hazards(self, hazards: SiteHazards, arrived_s: float) -> None:
        self.last_hazards = hazards
        self.broadcast(hazards, arrived_s, idle=hazards.idle)

    # --- hazards ------------------------------------------------------------------------------------

    def broadcast(self, hazards: SiteHazards, arrived_s: float, idle: bool = False) -> None:
        """One hazards frame per connected headset with rows in ``hazards``, all of them in one array pass.

        The items are the stage's: here each is predicted from ``hazards.stamp_s`` to the send time
        (constant velocity), converted to the headset's convention and packed. ``idle``: not for a new
        track list (no latency is recorded)."""
        send_t = time.time()
        if not idle:
            self.queue_ms.add((send_t - arrived_s) * 1e3)
        rows = [
            (conn, h)
            for h, headset_id in enumerate(hazards.headset_ids)
            if (conn := self.connections.get(headset_id)) is not None and not conn.closed
        ]
        if not rows:
            return
        counts_all = hazards.counts.astype(np.int64)
        row_of_all = np.repeat(np.arange(len(counts_all)), counts_all)
        if len(rows) == len(hazards.headset_ids):  # one gateway: every row is ours
            items, row_of = hazards.items, row_of_all
        else:  # several gateways share the headsets: only the rows of ours, in the same order
            mine = np.full(len(counts_all), -1, dtype=np.int64)
            mine[[h for _, h in rows]] = np.arange(len(rows))
            pick = mine[row_of_all] >= 0
            items, row_of = hazards.items[pick], mine[row_of_all[pick]]
        h_count = len(rows)
        targets = hazards.targets
        valid = np.ones(len(items), dtype=bool)
        # LiDAR data too old at the send time (a late message, a stalled stage) is never predicted on.
        track_stamp = hazards.track_stamp_s
        data_age_s = send_t - track_stamp if track_stamp > 0 else None
        limit = self.config.max_data_age_s
        stale = hazards.stale or data_age_s is None or not -limit <= data_age_s <= limit
        if stale and not hazards.stale:
            self.board.count("stale_on_arrival")
        if stale and len(targets):
            lidar = np.array([t.source == "lidar" for t in targets], dtype=bool)
            valid &= ~lidar[items["target"]]

        ahead = send_t - hazards.stamp_s  # predicted from the stage's time to the send time
        v = np.stack([items["vx"], items["vy"], items["vz"]], axis=1)
        p = np.stack([items["x"], items["y"], items["z"]], axis=1) + v * ahead
        eip = np.stack([items["eip_x"], items["eip_y"], items["eip_z"]], axis=1)
        yaw = items["yaw"]
        unity = np.array([conn.state is not None and conn.state.convention == "unity" for conn, _ in rows])[
            row_of
        ][:, None]
        m = conventions.UNITY_TO_RH
        half_s, half_c = np.sin(yaw / 2), np.cos(yaw / 2)
        zeros = np.zeros_like(yaw)
        q = np.where(
            unity,
            np.stack([zeros, -half_s, zeros, half_c], axis=1),
            np.stack([zeros, zeros, half_s, half_c], axis=1),
        )
        fields = ItemFields(
            np.where(unity, p @ m, p),
            np.where(unity, v @ m, v),
            np.stack([items["length"], items["width"], items["height"]], axis=1),
            q,
            np.where(unity, eip @ m, eip),
        )
        pack = (
            self._items_one_by_one if len(items) <= self.config.pack_one_by_one_up_to else self._items_at_once
        )
        blobs = pack(items, fields, valid, row_of, h_count, targets)
        counts = np.bincount(row_of[valid], minlength=h_count).tolist()
        conns = [conn for conn, _ in rows]
        self._send_items(conns, send_t, track_stamp, stale, counts, blobs, arrived_s, idle)
        self.broadcast_ms.add((time.time() - send_t) * 1e3)

    def _items_at_once(
        self,
        items: np.ndarray,
        fields: ItemFields,
        valid: np.ndarray,
        row_of: np.ndarray,
        rows: int,
        targets: list[HazardTarget],
    ) -> list[bytes]:
        """Every field of every item as msgpack bytes at once, in protocol.ITEM_FIELDS order (wire.py)."""
        seg = wire.Segments((len(items),))
        seg.fixed(wire.item_header())
        # id, source and class: packed once per target of the update
        table, lengths = wire.byte_table([self._pack_target(t.id, t.source, t.object_class) for t in targets])
        which = items["target"]
        seg.variable(table[which], lengths[which])
        seg.fixed(wire.float_block(fields.p, fixarray=True))
        seg.fixed(wire.float_block(fields.v, fixarray=True))
        seg.fixed(wire.float_block(fields.size, fixarray=True))
        seg.fixed(wire.float_block(fields.q, fixarray=True))
        seg.fixed(
            wire.float_block(np.stack([items["distance_m"], items["bearing_deg"]], axis=1), fixarray=False)
        )
        ttc, ttc_other = items["ttc_s"], items["ttc_other_s"]
        seg.nullable(wire.float_block(ttc[:, None], fixarray=False), np.isnan(ttc))
        no_other = np.isnan(ttc_other)
        seg.nullable(wire.float_block(ttc_other[:, None], fixarray=False), no_other)
        seg.nullable(wire.float_block(fields.eip, fixarray=True), no_other)
        closest = np.stack([items["closest_dist_m"], items["closest_t_s"]], axis=1)
        seg.fixed(wire.float_block(closest, fixarray=False))
        # risk (0-2), cue (0-2), arrow side and vertical, as one code into a table of their bytes
        codes = (
            items["risk"].astype(np.int64) * 12
            + items["cue"].astype(np.int64) * 4
            + items["side_right"].astype(np.int64) * 2
            + items["vertical_up"].astype(np.int64)
        )
        seg.variable(self._label_table[codes], self._label_lengths[codes])
        return seg.row_bytes(valid, row_of, rows)

    def _items_one_by_one(
        self,
        items: np.ndarray,
        fields: ItemFields,
        valid: np.ndarray,
        row_of: np.ndarray,
        rows: int,
        targets: list[HazardTarget],
    ) -> list[bytes]:
        """The same bytes item by item: for a few items the array pass's fixed cost is most of it."""
        pack = self._packer.pack
        out: list[list[bytes]] = [[] for _ in range(rows)]
        p, v, size, q, eip = (a.tolist() for a in (fields.p, fields.v, fields.size, fields.q, fields.eip))
        for k, (r, keep, row) in enumerate(zip(items.tolist(), valid.tolist(), row_of.tolist(), strict=True)):
            if not keep:
                continue
            target = targets[r[0]]
            ttc, ttc_other, risk, cue, right, up = r[13], r[14], r[20], r[21], r[22], r[23]
            arrow = cue == 2
            item = [
                target.id, target.source, target.object_class, p[k], v[k], size[k], q[k], r[11], r[12],
                None if ttc != ttc else ttc, None if ttc_other != ttc_other else ttc_other,
                None if ttc_other != ttc_other else eip[k], r[18], r[19], RISKS[risk], CUES[cue],
                ("right" if right else "left") if arrow else None,
                ("up" if up else "down") if arrow else None,
            ]  # fmt: skip
            out[row].append(pack(item))
        return [b"".join(blobs) for blobs in out]

    def _send_items(
        self,
        conns: list[Connection],
        send_t: float,
        track_stamp: float,
        stale: bool,
        counts: list[int],
        blobs: list[bytes],
        arrived_s: float,
        idle: bool,
    ) -> None:
        data_age_s = send_t - track_stamp if track_stamp > 0 else None
        for conn in conns:
            conn.seq += 1
            conn.last_hazards_s = send_t
        seqs = [conn.seq for conn in conns]
        for conn, frame in zip(
            conns, wire.frames(seqs, send_t, track_stamp, data_age_s, stale, counts, blobs), strict=True
        ):
            self._deliver(conn, frame, arrived_s, idle)
            if self.observers and conn.state is not None:  # the same bytes, same seq, to its observers
                for observer in self.observers.get(conn.state.headset_id, ()):
                    self._deliver(observer, frame, arrived_s, True)

    def _pack_target(self, target_id: int | str, source: str, object_class: str) -> bytes:
        pack = self._packer.pack
        return pack(target_id) + pack(source) + pack(object_class)

    def _deliver(self, conn: Connection, frame: bytes, arrived_s: float, idle: bool = False) -> None:
        headset = conn.observing is None
        if not conn.paused and not conn.control and conn.pending_hazards is None:
            conn.transport.write(frame)  # the fast path: straight to the socket
            if not idle and headset:
                self.latency_ms.add((time.time() - arrived_s) * 1e3)
            self.board.count("hazard_frames_sent" if headset else "observer_frames_sent")
            return
        if conn.pending_hazards is not None:  # a slow reader gets only the newest
            self.board.count("hazard_frames_dropped" if headset else "observer_frames_dropped")
        conn.pending_hazards = (frame, arrived_s)
