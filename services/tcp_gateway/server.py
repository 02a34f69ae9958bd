"""The headset TCP server: asyncio, one task per connection, nothing here blocks on the bus.

The bus side calls ``on_tracks`` / ``on_transform`` / ``on_group_transform`` / ``on_shared_pose``
through ``loop.call_soon_threadsafe``; the server publishes what headsets send through ``BusOut``.
A hazards frame is written straight to the socket when its buffer is below ``write_buffer_limit``
(the low-latency path); a slow reader instead keeps exactly one pending hazards frame, the newest,
and each one it replaces is counted as dropped, so memory never grows.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import time
import uuid
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from services.tcp_gateway import conventions
from services.tcp_gateway.hazards import CueSettings, Targets, compute
from services.tcp_gateway.protocol import (
    CLIENT_FRAMES,
    DEFAULT_MAX_FRAME,
    HEADER,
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
from shared.alignment import RigidTransform
from shared.bus import StatusBoard
from shared.schemas import (
    CalibrationCommand,
    FrameTransform,
    GroupCommand,
    HeadsetPose,
    SharedPose,
    TrackList,
)
from shared.service.timings import Timings

log = logging.getLogger(__name__)

TEAMMATE_SIZE_M = (0.5, 0.5, 1.8)


class BusOut(Protocol):
    def pose(self, pose: HeadsetPose) -> None: ...
    def calibrate(self, command: CalibrationCommand) -> None: ...
    def group(self, command: GroupCommand) -> None: ...


@dataclass(frozen=True)
class GatewayConfig:
    host: str = "0.0.0.0"
    port: int = 7400
    max_frame: int = DEFAULT_MAX_FRAME
    auth_timeout_s: float = 3.0
    heartbeat_every_s: float = 1.0
    silence_timeout_s: float = 3.0
    tokens: dict[str, str] = field(default_factory=dict)
    open_access: bool = False  # accept any token (a lab bench, never a street)
    write_buffer_limit: int = 256 * 1024
    control_queue: int = 64
    cue: CueSettings = field(default_factory=CueSettings)
    teammate_dedup_m: float = 1.0
    teammate_stale_s: float = 1.0
    pose_stale_s: float = 1.0
    idle_hazards_hz: float = 20.0  # without LiDAR tracks, teammates still come at this rate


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
    site_to_headset: RigidTransform | None = None
    ego_track_id: int | None = None
    calibration: dict[str, Any] | None = None
    group_frame: str | None = None
    member_to_group: RigidTransform | None = None
    poses: deque[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=lambda: deque(maxlen=32))


class Connection:
    def __init__(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, config: GatewayConfig
    ) -> None:
        self.reader = reader
        self.writer = writer
        self.state: HeadsetState | None = None
        self.control: deque[bytes] = deque(maxlen=config.control_queue)
        self.pending_hazards: tuple[bytes, float] | None = None
        self.wake = asyncio.Event()
        self.last_rx = time.monotonic()
        self.closed = False
        self.seq = 0
        self.peer = str(writer.get_extra_info("peername"))


class Gateway:
    def __init__(self, config: GatewayConfig, bus: BusOut, board: StatusBoard) -> None:
        self.config = config
        self.bus = bus
        self.board = board
        self.headsets: dict[str, HeadsetState] = {}
        self.connections: dict[str, Connection] = {}  # by headset id, authenticated only
        self.teammates: dict[tuple[str, str], SharedPose] = {}
        self.latency_ms = Timings()
        self.last_tracks_s = 0.0
        self.server: asyncio.AbstractServer | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    # --- lifecycle ----------------------------------------------------------------------------------

    async def start(self) -> int:
        self.server = await asyncio.start_server(
            self._handle, self.config.host, self.config.port, limit=2**20
        )
        self._spawn(self._heartbeats())
        self._spawn(self._idle_hazards())
        port = int(self.server.sockets[0].getsockname()[1])
        log.info("headset gateway listening on %s:%d", self.config.host, port)
        return port

    async def stop(self) -> None:
        if self.server is not None:
            self.server.close()
        for conn in list(self.connections.values()):
            await self._close(conn, "server_stopping", "the gateway is shutting down")
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # --- one connection -----------------------------------------------------------------------------

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        conn = Connection(reader, writer, self.config)
        self.board.count("connections_accepted")
        writer_task = asyncio.get_running_loop().create_task(self._writer(conn))
        try:
            try:
                first = await asyncio.wait_for(self._read(conn), self.config.auth_timeout_s)
            except TimeoutError:
                self.board.reject("no_hello", f"{conn.peer} sent no hello in {self.config.auth_timeout_s} s")
                return  # unauthenticated: closed, sent nothing
            self._hello(conn, first)
            while not conn.closed:
                self._dispatch(conn, await self._read(conn))
        except ProtocolError as exc:
            self.board.reject(exc.code, f"{conn.peer}: {exc.message}")
            await self._close(conn, exc.code, exc.message)
        except (asyncio.IncompleteReadError, ConnectionError):
            self.board.count("connections_lost")
        finally:
            conn.closed = True
            conn.wake.set()
            await asyncio.gather(writer_task, return_exceptions=True)
            if conn.state is not None and self.connections.get(conn.state.headset_id) is conn:
                del self.connections[conn.state.headset_id]
            writer.close()
            with contextlib.suppress(ConnectionError, OSError):
                await writer.wait_closed()

    async def _read(self, conn: Connection) -> dict[str, Any]:
        header = await conn.reader.readexactly(HEADER.size)
        (length,) = HEADER.unpack(header)
        check_length(length, self.config.max_frame)  # before a byte of the body is allocated
        payload = await conn.reader.readexactly(length)
        conn.last_rx = time.monotonic()
        return decode_payload(payload)

    def _hello(self, conn: Connection, message: dict[str, Any]) -> None:
        if message["type"] != "hello":
            raise ProtocolError("hello_expected", f"the first frame must be a hello, got {message['type']!r}")
        hello: Hello = parse_model(message, Hello)
        expected = self.config.tokens.get(hello.headset_id)
        if not self.config.open_access and (
            expected is None or not hmac.compare_digest(expected, hello.token)
        ):
            raise ProtocolError("auth_failed", f"headset {hello.headset_id!r} is not allowed with that token")
        common = set(hello.versions) & set(PROTOCOL_VERSIONS)
        if not common:
            raise ProtocolError("unsupported_version", f"server speaks {list(PROTOCOL_VERSIONS)}")
        state = self.headsets.get(hello.headset_id)
        resumed = state is not None and hello.resume_session == state.session_id
        if state is None or not resumed:
            state = self.headsets[hello.headset_id] = self._fresh_state(hello, state)
        state.convention, state.fov_deg = hello.convention, hello.fov_deg
        old = self.connections.get(hello.headset_id)
        if old is not None and old is not conn:
            self._spawn(self._close(old, "replaced", "the headset connected again"))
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
            },
        )
        if state.calibration is not None:
            self._send(conn, state.calibration)
        if hello.group is not None:
            state.group = hello.group
            self.bus.group(self._group_command(state, "join", hello.group, hello.primary))

    def _fresh_state(self, hello: Hello, previous: HeadsetState | None) -> HeadsetState:
        state = HeadsetState(hello.headset_id)
        if previous is not None:  # a new session of a known headset keeps what the bus told us about it
            state.site_to_headset, state.ego_track_id = previous.site_to_headset, previous.ego_track_id
            state.calibration, state.group = previous.calibration, previous.group
            state.group_frame, state.member_to_group = previous.group_frame, previous.member_to_group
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
        state.poses.append((stamp, np.array(p_rh), np.array(q_rh)))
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
            )
        )
        self.board.count("poses_received")

    def _send(self, conn: Connection, message: dict[str, Any]) -> None:
        if len(conn.control) == conn.control.maxlen:
            self.board.count("control_frames_dropped")
        conn.control.append(encode_frame(message))
        conn.wake.set()

    async def _writer(self, conn: Connection) -> None:
        try:
            while True:
                await conn.wake.wait()
                conn.wake.clear()
                while conn.control:
                    conn.writer.write(conn.control.popleft())
                if conn.pending_hazards is not None:
                    frame, arrived = conn.pending_hazards
                    conn.pending_hazards = None
                    conn.writer.write(frame)
                    self.latency_ms.add((time.time() - arrived) * 1e3)
                if conn.closed:
                    await conn.writer.drain()
                    return
                await conn.writer.drain()
        except (ConnectionError, OSError):
            conn.closed = True

    async def _close(self, conn: Connection, code: str, message: str) -> None:
        if conn.closed:
            return
        conn.control.append(encode_frame({"type": "error", "code": code, "message": message}))
        conn.closed = True
        conn.wake.set()
        conn.reader.feed_eof()  # ends the connection's read loop, wherever it waits
        self.board.count("connections_closed")

    async def _heartbeats(self) -> None:
        while True:
            await asyncio.sleep(self.config.heartbeat_every_s)
            now = time.monotonic()
            for conn in list(self.connections.values()):
                if now - conn.last_rx > self.config.silence_timeout_s:
                    self.board.reject(
                        "heartbeat_timeout", f"{conn.peer} silent for {now - conn.last_rx:.1f} s"
                    )
                    await self._close(conn, "heartbeat_timeout", "nothing received for too long")
                    continue
                self._send(conn, {"type": "heartbeat", "t": time.time()})

    async def _idle_hazards(self) -> None:
        period = 1.0 / self.config.idle_hazards_hz
        empty = TrackList(stamp_s=0.0, frame_id="site", tracks=[])
        while True:
            await asyncio.sleep(period)
            if time.time() - self.last_tracks_s > 2 * period and self.teammates:
                self.broadcast(empty.model_copy(update={"stamp_s": time.time()}), time.time())

    # --- from the bus -------------------------------------------------------------------------------

    def on_transform(self, transform: FrameTransform) -> None:
        state = self.headsets.get(transform.headset_id)
        if state is None:
            state = self.headsets[transform.headset_id] = HeadsetState(transform.headset_id)
        if transform.status in ("calibrated", "drifting"):
            state.site_to_headset = RigidTransform.from_quaternion(
                transform.rotation_xyzw, transform.translation_m
            )
        elif transform.status in ("uncalibrated", "collecting"):
            state.site_to_headset = None
        quality = transform.quality
        state.ego_track_id = quality.ego_track_id if quality is not None else None
        frame = {
            "type": "calibration",
            "status": transform.status,
            "progress": transform.progress,
            "rmse_m": quality.rmse_m if quality else None,
            "mode": quality.mode if quality else None,
            "ego_track_id": state.ego_track_id,
            "failure_reason": transform.failure_reason,
        }
        changed = state.calibration is None or {
            k: v for k, v in state.calibration.items() if k != "progress"
        } != {k: v for k, v in frame.items() if k != "progress"}
        progressed = state.calibration is not None and state.calibration.get("progress") != frame["progress"]
        state.calibration = frame
        conn = self.connections.get(transform.headset_id)
        if conn is not None and (changed or progressed):
            self._send(conn, frame)

    def on_group_transform(self, transform: FrameTransform) -> None:
        state = self.headsets.get(transform.headset_id)
        if state is None:
            return
        if transform.status in ("calibrated", "collecting"):
            state.group_frame = transform.frame_id
            state.member_to_group = RigidTransform.from_quaternion(
                transform.rotation_xyzw, transform.translation_m
            )
        else:
            state.member_to_group = None

    def on_shared_pose(self, pose: SharedPose) -> None:
        if pose.needs_reanchor:
            self.teammates.pop((pose.group_id, pose.headset_id), None)
            return
        self.teammates[(pose.group_id, pose.headset_id)] = pose

    def on_tracks(self, tracks: TrackList, arrived_s: float) -> None:
        self.last_tracks_s = time.time()
        self.broadcast(tracks, arrived_s)

    # --- hazards ------------------------------------------------------------------------------------

    def broadcast(self, tracks: TrackList, arrived_s: float) -> None:
        send_t = time.time()
        n = len(tracks.tracks)
        site_p = np.array([tr.position_m for tr in tracks.tracks], dtype=np.float64).reshape(n, 3)
        site_v = np.array([tr.velocity_mps for tr in tracks.tracks], dtype=np.float64).reshape(n, 3)
        site_p = site_p + site_v * (send_t - tracks.stamp_s)  # predicted to the send time
        sizes = np.array([tr.box.size_m for tr in tracks.tracks], dtype=np.float64).reshape(n, 3)
        yaws = np.array([tr.box.yaw_rad for tr in tracks.tracks], dtype=np.float64)
        ids = [tr.track_id for tr in tracks.tracks]
        classes = [tr.object_class for tr in tracks.tracks]
        for conn in list(self.connections.values()):
            if conn.closed:
                continue
            state = conn.state
            assert state is not None
            frame = self._hazards_for(
                state, conn, send_t, tracks.stamp_s, ids, classes, site_p, site_v, sizes, yaws
            )
            if frame is None:
                continue
            self._deliver(conn, frame, arrived_s)

    def _wearer(self, state: HeadsetState, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        if not state.poses or t - state.poses[-1][0] > self.config.pose_stale_s:
            return None
        t_last, p_last, q_last = state.poses[-1]
        window = [(tt, pp) for tt, pp, _ in state.poses if tt >= t_last - 0.3]
        velocity = np.zeros(3)
        if len(window) >= 2 and window[-1][0] > window[0][0]:
            times = np.array([tt for tt, _ in window])
            points = np.array([pp for _, pp in window])
            centred = times - times.mean()
            velocity = (centred[:, None] * (points - points.mean(axis=0))).sum(axis=0) / (centred**2).sum()
        forward = Rotation.from_quat(q_last).apply([1.0, 0.0, 0.0])
        return p_last + velocity * (t - t_last), velocity, forward

    def _hazards_for(
        self,
        state: HeadsetState,
        conn: Connection,
        send_t: float,
        track_stamp: float,
        ids: list[int],
        classes: Sequence[str],
        site_p: np.ndarray,
        site_v: np.ndarray,
        sizes: np.ndarray,
        yaws: np.ndarray,
    ) -> bytes | None:
        wearer = self._wearer(state, send_t)
        if wearer is None:
            return None
        wearer_p, wearer_v, forward = wearer
        sources: list[str] = []
        item_ids: list[int | str] = []
        item_classes: list[str] = []
        parts_p, parts_v, parts_size, parts_yaw = [], [], [], []
        if state.site_to_headset is not None and len(ids):
            transform = state.site_to_headset
            keep = np.array([tid != state.ego_track_id for tid in ids])
            p_h = transform.apply(site_p[keep])
            # The wearer's own track is left out by id, and by place when its id is not known yet.
            far = np.hypot(p_h[:, 0] - wearer_p[0], p_h[:, 1] - wearer_p[1]) > 0.5
            p_h = p_h[far]
            kept = np.flatnonzero(keep)[far]
            yaw_of_frame = float(np.arctan2(transform.rotation[1, 0], transform.rotation[0, 0]))
            parts_p.append(p_h)
            parts_v.append(transform.rotate(site_v[kept]))
            parts_size.append(sizes[kept])
            parts_yaw.append(yaws[kept] + yaw_of_frame)
            sources += ["lidar"] * len(kept)
            item_ids += [ids[i] for i in kept]
            item_classes += [classes[i] for i in kept]
        teammates = self._teammates_for(state, send_t)
        if teammates:
            lidar_p = parts_p[0] if parts_p else np.zeros((0, 3))
            for hid, p, v in teammates:
                if (
                    len(lidar_p)
                    and np.min(np.hypot(*(lidar_p[:, :2] - p[:2]).T)) < self.config.teammate_dedup_m
                ):
                    continue  # already a LiDAR target: one item per person
                parts_p.append(p[None])
                parts_v.append(v[None])
                parts_size.append(np.array([TEAMMATE_SIZE_M]))
                parts_yaw.append(np.array([float(np.arctan2(v[1], v[0]))]))
                sources.append("teammate")
                item_ids.append(hid)
                item_classes.append("pedestrian")
        conn.seq += 1
        header = {"type": "hazards", "seq": conn.seq, "t": send_t, "track_stamp": track_stamp}
        if not sources:
            return encode_frame({**header, "items": []})
        p_all = np.vstack(parts_p)
        v_all = np.vstack(parts_v)
        cols = compute(
            wearer_p, wearer_v, forward, Targets(p_all, v_all), conventions_cue(state, self.config)
        )
        conv = state.convention
        p_out = conventions.points_from_rh(conv, p_all)
        v_out = conventions.points_from_rh(conv, v_all)
        eip_out = conventions.points_from_rh(conv, cols.eip)
        q_out = conventions.yaw_quats_from_rh(conv, np.concatenate(parts_yaw))
        size_all = np.vstack(parts_size)
        items = []
        for i in range(len(sources)):
            ttc = cols.ttc_s[i]
            ttc_other = cols.ttc_other_s[i]
            items.append(
                {
                    "id": item_ids[i],
                    "source": sources[i],
                    "class": item_classes[i],
                    "p": p_out[i].tolist(),
                    "v": v_out[i].tolist(),
                    "size": size_all[i].tolist(),
                    "q": q_out[i].tolist(),
                    "distance_m": float(cols.distance_m[i]),
                    "bearing_deg": float(cols.bearing_deg[i]),
                    "ttc_s": None if ttc != ttc else float(ttc),
                    "ttc_other_s": None if ttc_other != ttc_other else float(ttc_other),
                    "eip": None if ttc_other != ttc_other else eip_out[i].tolist(),
                    "closest_dist_m": float(cols.closest_dist_m[i]),
                    "closest_t_s": float(cols.closest_t_s[i]),
                    "risk": cols.risk[i],
                    "cue": {
                        "kind": cols.cue[i],
                        "side": cols.side[i],
                        "vertical": cols.vertical[i],
                        "angle_deg": float(cols.bearing_deg[i]),
                    },
                }
            )
        return encode_frame({**header, "items": items})

    def _teammates_for(self, state: HeadsetState, t: float) -> list[tuple[str, np.ndarray, np.ndarray]]:
        if state.group is None or state.member_to_group is None:
            return []
        to_me = state.member_to_group.inverse()
        out = []
        for (group, hid), pose in self.teammates.items():
            if group != state.group or hid == state.headset_id or pose.frame_id != state.group_frame:
                continue
            if t - pose.stamp_s > self.config.teammate_stale_s:
                continue
            v = np.array(pose.velocity_mps)
            p = np.array(pose.position_m) + v * (t - pose.stamp_s)
            out.append((hid, to_me.apply(p), to_me.rotate(v)))
        return out

    def _deliver(self, conn: Connection, frame: bytes, arrived_s: float) -> None:
        transport = conn.writer.transport
        if (
            not conn.control
            and conn.pending_hazards is None
            and transport.get_write_buffer_size() < self.config.write_buffer_limit
        ):
            conn.writer.write(frame)  # the fast path: straight to the socket
            self.latency_ms.add((time.time() - arrived_s) * 1e3)
            self.board.count("hazard_frames_sent")
            return
        if conn.pending_hazards is not None:
            self.board.count("hazard_frames_dropped")  # a slow reader gets only the newest
        conn.pending_hazards = (frame, arrived_s)
        conn.wake.set()


def conventions_cue(state: HeadsetState, config: GatewayConfig) -> CueSettings:
    if state.fov_deg == config.cue.fov_deg:
        return config.cue
    return CueSettings(fov_deg=state.fov_deg, close_m=config.cue.close_m, arrow_ttc_s=config.cue.arrow_ttc_s)
