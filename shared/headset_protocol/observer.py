"""A read-only observer of one headset: protocol v1's ``hello.observe`` (docs/protocol.md, Observers).

The gateway sends an observer exactly what the watched headset is sent — the same ``hazards`` frames,
same ``seq`` and bytes, and its ``calibration`` frames — plus the headset's ``pose`` frames as the
headset sent them, so an observer can draw the wearer's view without recomputing anything. An
observer sends only ``heartbeat`` and ``ping``. The connection is kept: lost, it is made again after
a back-off (0.5 s doubling to 5 s); the newest of everything stays readable through it all.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
import time
from dataclasses import dataclass, field
from typing import Any

import msgpack

from shared.headset_protocol.protocol import HEADER, ITEM_FIELDS, encode_frame
from shared.headset_protocol.tls import check_pin

log = logging.getLogger(__name__)

# Refusals that the same hello would get again: retried slowly, and said in `error`.
FINAL_CODES = {"auth_failed", "not_an_observer", "observer_only", "unsupported_version", "bad_field"}


@dataclass
class Watched:
    """The newest of what the watched headset is sent and sends, as plain data."""

    welcome: dict[str, Any] | None = None
    calibration: dict[str, Any] | None = None
    pose: dict[str, Any] | None = None  # t, p, q, tracking, convention, fov_deg
    hazards: dict[str, Any] | None = None  # items as dicts keyed by the welcome's hazard_fields
    hazard_frames: int = 0
    error: dict[str, Any] | None = None
    connected: bool = False
    connects: int = 0
    updated_s: float = 0.0  # wall time of the last frame of any kind
    seqs: list[int] = field(default_factory=list)  # the last few hazards seqs, for checks


class Observer:
    def __init__(
        self,
        observer_id: str,
        token: str,
        headset_id: str,
        host: str,
        port: int,
        tls: ssl.SSLContext | None = None,
        pin_sha256: str | None = None,
        retry_max_s: float = 5.0,
    ) -> None:
        self.observer_id, self.token, self.headset_id = observer_id, token, headset_id
        self.host, self.port = host, port
        self.tls, self.pin_sha256 = tls, pin_sha256
        self.retry_max_s = retry_max_s
        self.watched = Watched()
        self._task: asyncio.Task[None] | None = None
        self._writer: asyncio.StreamWriter | None = None

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        await self._drop()

    async def _drop(self) -> None:
        writer, self._writer = self._writer, None
        self.watched.connected = False
        if writer is not None:
            writer.close()
            with contextlib.suppress(ConnectionError, OSError):
                await writer.wait_closed()

    async def _run(self) -> None:
        wait = 0.5
        while True:
            try:
                await self._session()
                wait = 0.5  # it was up: start the back-off again
            except (ConnectionError, OSError, asyncio.IncompleteReadError, ssl.SSLError) as exc:
                log.debug("observer of %s: %r", self.headset_id, exc)
            await self._drop()
            error = self.watched.error
            final = error is not None and error.get("code") in FINAL_CODES
            await asyncio.sleep(self.retry_max_s if final else wait)
            wait = min(self.retry_max_s, wait * 2)

    async def _session(self) -> None:
        reader, writer = await asyncio.wait_for(
            asyncio.open_connection(
                self.host,
                self.port,
                ssl=self.tls,
                server_hostname=self.host if self.tls is not None else None,
            ),
            5.0,
        )
        self._writer = writer
        check_pin(writer, self.pin_sha256, f"{self.host}:{self.port}")
        writer.write(
            encode_frame(
                {
                    "type": "hello",
                    "headset_id": self.observer_id,
                    "token": self.token,
                    "versions": [1],
                    "device": "arcas-observer",
                    "observe": self.headset_id,
                }
            )
        )
        beat = asyncio.get_running_loop().create_task(self._heartbeats(writer))
        try:
            while True:
                (length,) = HEADER.unpack(await reader.readexactly(HEADER.size))
                self._handle(msgpack.unpackb(await reader.readexactly(length), raw=False))
        finally:
            beat.cancel()

    async def _heartbeats(self, writer: asyncio.StreamWriter) -> None:
        with contextlib.suppress(ConnectionError, OSError):
            while not writer.is_closing():
                writer.write(encode_frame({"type": "heartbeat"}))
                await asyncio.sleep(1.0)

    def _handle(self, message: dict[str, Any]) -> None:
        watched = self.watched
        kind = message.get("type")
        watched.updated_s = time.time()
        if kind == "welcome":
            watched.welcome, watched.error, watched.connected = message, None, True
            watched.connects += 1
        elif kind == "calibration":
            watched.calibration = message
        elif kind == "pose":
            watched.pose = message
        elif kind == "hazards":
            fields = (watched.welcome or {}).get("hazard_fields", ITEM_FIELDS)
            message["items"] = [dict(zip(fields, item, strict=True)) for item in message["items"]]
            watched.hazards = message
            watched.hazard_frames += 1
            watched.seqs = [*watched.seqs[-15:], int(message["seq"])]
        elif kind == "error":
            watched.error = message
            log.warning(
                "observer of %s: gateway error %s: %s",
                self.headset_id,
                message.get("code"),
                message.get("message"),
            )
