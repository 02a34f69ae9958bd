"""A reference headset: speaks protocol v1 like a Quest app would, for tests, benchmarks and the demo.

It has its own random SLAM frame (gravity aligned, Unity convention on the wire), sends poses at
72 Hz along a trajectory given in the site frame, pings for clock sync, answers heartbeats, and keeps
what it would show: the world-locked boxes in view and the arrows, with timestamps.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from shared.alignment import RigidTransform
from shared.headset_protocol import conventions
from shared.headset_protocol.protocol import HEADER, ITEM_FIELDS, Convention, encode_frame
from shared.headset_protocol.tls import check_pin, client_tls

log = logging.getLogger(__name__)

# Site-frame eye position and heading (yaw, radians) of the wearer at a time.
Trajectory = Callable[[float], tuple[np.ndarray, float]]


@dataclass
class ClientStats:
    welcome: dict[str, Any] | None = None
    calibration: dict[str, Any] | None = None
    calibration_log: list[tuple[float, str, float, str | None]] = field(default_factory=list)
    hazard_frames: int = 0
    last_hazards: dict[str, Any] | None = None
    first_hazard_s: dict[Any, float] = field(default_factory=dict)  # target id -> wall time first shown
    receive_latency_ms: list[float] = field(default_factory=list)
    error: dict[str, Any] | None = None
    rtt_s: float | None = None
    closed: bool = False


class HeadsetClient:
    def __init__(
        self,
        headset_id: str,
        trajectory: Trajectory,
        token: str = "",
        seed: int = 0,
        convention: Convention = "unity",
        fov_deg: float = 106.0,
        group: str | None = None,
        primary: bool = False,
        pose_hz: float = 72.0,
        clock_offset_s: float = 0.0,
        slam_session: str = "s1",
        on_hazards: Callable[[dict[str, Any]], None] | None = None,
        keep_latency: bool = True,
        decode_items: bool = True,
        slam_frame: RigidTransform | None = None,
        ca_file: Path | None = None,
        pin_sha256: str | None = None,
    ) -> None:
        """``ca_file``: connect over TLS and check the gateway against that CA (and its name);
        ``pin_sha256``: over TLS, accept exactly the certificate with that SHA-256 (hex)."""
        self.tls = client_tls(ca_file, pin_sha256)
        self.pin_sha256 = pin_sha256
        rng = np.random.default_rng(seed)
        self.headset_id = headset_id
        self.trajectory = trajectory
        self.token = token
        self.convention: Convention = convention
        self.fov_deg = fov_deg
        self.group = group
        self.primary = primary
        self.pose_hz = pose_hz
        self.clock_offset_s = clock_offset_s  # the headset's clock runs this far from the server's
        self.slam_session = slam_session
        self.on_hazards = on_hazards
        self.keep_latency = keep_latency
        self.decode_items = decode_items  # items as dicts keyed by the welcome's hazard_fields
        self.slam_frame = slam_frame or RigidTransform.from_yaw(
            rng.uniform(-np.pi, np.pi), [*rng.uniform(-10, 10, 2), 0.0]
        )
        self.stats = ClientStats()
        self.session_id: str | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._tasks: list[asyncio.Task[None]] = []

    @property
    def _slam_yaw(self) -> float:
        return float(np.arctan2(self.slam_frame.rotation[1, 0], self.slam_frame.rotation[0, 0]))

    @property
    def connected(self) -> bool:
        return bool(self._tasks) and not self.stats.closed

    def device_time(self) -> float:
        return time.time() + self.clock_offset_s

    def send(self, message: dict[str, Any]) -> None:
        if self._writer is not None and not self._writer.is_closing():
            self._writer.write(encode_frame(message))

    def pose_frame(self, t_server: float) -> dict[str, Any]:
        eye, yaw = self.trajectory(t_server)
        x, y, z = (float(c) for c in self.slam_frame.rotation @ eye + self.slam_frame.translation)
        half = (yaw + self._slam_yaw) / 2.0  # a gravity-aligned headset: yaw only, in closed form
        q_rh = (0.0, 0.0, math.sin(half), math.cos(half))
        if self.convention == "unity":
            p = [-y, z, x]  # conventions.RH_TO_UNITY, written out: this runs 72 times a second
            q = list(conventions.quat_from_rh("unity", q_rh))
        else:
            p, q = [x, y, z], list(q_rh)
        return {
            "type": "pose",
            "t": t_server + self.clock_offset_s,
            "p": p,
            "q": q,
            "slam_session": self.slam_session,
        }

    async def connect(self, host: str, port: int, resume: bool = False) -> None:
        reader, writer = await asyncio.open_connection(
            host, port, ssl=self.tls, server_hostname=host if self.tls is not None else None
        )
        check_pin(writer, self.pin_sha256, f"{host}:{port}")
        self._writer = writer
        self.stats.closed = False
        hello = {
            "type": "hello",
            "headset_id": self.headset_id,
            "token": self.token,
            "versions": [1],
            "device": "arcas-reference-client",
            "convention": self.convention,
            "fov_deg": self.fov_deg,
            "group": self.group,
            "primary": self.primary,
            "resume_session": self.session_id if resume else None,
        }
        self.send(hello)
        loop = asyncio.get_running_loop()
        self._tasks = [loop.create_task(self._receive(reader)), loop.create_task(self._send_loop())]

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(ConnectionError, OSError):
                await self._writer.wait_closed()
        self.stats.closed = True

    async def wait_closed(self) -> None:
        await asyncio.gather(*self._tasks[:1], return_exceptions=True)

    async def _send_loop(self) -> None:
        period = 1.0 / self.pose_hz
        next_t = time.monotonic()
        last_ping = 0.0
        try:
            while True:
                now = time.time()
                self.send(self.pose_frame(now))
                if now - last_ping >= 1.0:
                    self.send({"type": "ping", "t0": self.device_time(), "rtt_s": self.stats.rtt_s})
                    self.send({"type": "heartbeat"})
                    last_ping = now
                next_t += period
                await asyncio.sleep(max(0.0, next_t - time.monotonic()))
        except (ConnectionError, OSError):
            return
        except Exception:
            log.exception("%s: the pose loop failed", self.headset_id)
            raise

    async def _receive(self, reader: asyncio.StreamReader) -> None:
        try:
            while True:
                (length,) = HEADER.unpack(await reader.readexactly(HEADER.size))
                message = msgpack.unpackb(await reader.readexactly(length), raw=False)
                self._handle(message)
        except (asyncio.IncompleteReadError, ConnectionError, OSError):
            self.stats.closed = True

    def _handle(self, message: dict[str, Any]) -> None:
        kind = message.get("type")
        now = time.time()
        if kind == "welcome":
            self.stats.welcome = message
            self.session_id = message["session_id"]
        elif kind == "pong":
            self.stats.rtt_s = self.device_time() - message["t0"] - (message["t2"] - message["t1"])
        elif kind == "calibration":
            self.stats.calibration = message
            self.stats.calibration_log.append(
                (now, message["status"], message["progress"], message["failure_reason"])
            )
        elif kind == "hazards":
            self.stats.hazard_frames += 1
            if self.keep_latency:
                self.stats.receive_latency_ms.append((now - message["t"]) * 1e3)
            if not self.decode_items:  # the items stay arrays, in welcome.hazard_fields order
                if self.on_hazards is not None:
                    self.on_hazards(message)
                return
            fields = (self.stats.welcome or {}).get("hazard_fields", ITEM_FIELDS)
            message["items"] = [dict(zip(fields, item, strict=True)) for item in message["items"]]
            self.stats.last_hazards = message
            for item in message["items"]:
                if item["cue"] != "none":
                    self.stats.first_hazard_s.setdefault(item["id"], now)
            if self.on_hazards is not None:
                self.on_hazards(message)
        elif kind == "error":
            self.stats.error = message
            log.warning(
                "%s: gateway error %s: %s", self.headset_id, message.get("code"), message.get("message")
            )


def describe(message: dict[str, Any]) -> str:
    """One line of what the wearer would see: boxes in view, arrows, the nearest TTC — or that the LiDAR
    data is missing (a stale frame), which a wearer must be told rather than shown an empty street."""
    if message.get("stale"):
        age = message.get("data_age_s")
        return "no LiDAR data" + (f" (newest is {age:.1f} s old)" if age is not None else "")
    boxes = [i for i in message["items"] if i["cue"] == "box"]
    arrows = [i for i in message["items"] if i["cue"] == "arrow"]
    ttcs = [i["ttc_s"] for i in message["items"] if i["ttc_s"] is not None]
    parts = [f"{len(boxes)} box(es)"]
    parts += [f"arrow {a['side']}/{a['vertical']} {a['class']} {a['distance_m']:.1f} m" for a in arrows]
    if ttcs:
        parts.append(f"TTC {min(ttcs):.1f} s")
    return ", ".join(parts)
