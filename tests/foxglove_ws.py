"""A client of Foxglove's WebSocket protocol, as the Foxglove app speaks it, for the tests.

It connects with the protocol's subprotocol, reads ``serverInfo`` and ``advertise``, subscribes to
channels and decodes what arrives with each channel's own schema: JSON as JSON, Foxglove's protobuf
schemas through the FileDescriptorSet the server sends (google.protobuf builds the message classes), so
nothing here knows ARCAS' conversions.
"""

from __future__ import annotations

import base64
import json
import socket
import struct
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


def decoder_of(channel: dict[str, Any]) -> Any:
    """A function bytes -> dict for one advertised channel."""
    if channel["encoding"] == "json":
        return lambda data: json.loads(data)
    if channel["encoding"] == "protobuf":
        files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for proto in files.file:
            pool.Add(proto)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
        return lambda data: json_format.MessageToDict(cls.FromString(data), preserving_proto_field_name=True)
    raise ValueError(f"no decoder for encoding {channel['encoding']!r}")


@dataclass
class FoxgloveClient:
    url: str
    ws: ClientConnection | None = None
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)  # channel id -> advertisement
    subscriptions: dict[int, int] = field(default_factory=dict)  # subscription id -> channel id
    received: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)  # topic -> (log_time, message)

    rcvbuf: int | None = None  # a small socket buffer and no read-ahead: a viewer that really is slow
    stack: ExitStack = field(default_factory=ExitStack)

    def __enter__(self) -> FoxgloveClient:
        options: dict[str, Any] = {}
        if self.rcvbuf is not None:
            host, _, port = self.url.removeprefix("ws://").partition(":")
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf)
            sock.connect((host, int(port)))
            options = {"sock": sock, "max_queue": 1}
        self.ws = self.stack.enter_context(
            connect(self.url, subprotocols=[SUBPROTOCOL], open_timeout=10, max_size=None, **options)
        )
        return self

    def __exit__(self, *exc: object) -> None:
        self.stack.close()

    def topics(self) -> dict[str, dict[str, Any]]:
        return {c["topic"]: c for c in self.channels.values()}

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            body = json.loads(frame)
            if body["op"] == "serverInfo":
                self.server_info = body
            elif body["op"] == "advertise":
                for channel in body["channels"]:
                    channel["decode"] = decoder_of(channel)
                    self.channels[channel["id"]] = channel
            elif body["op"] == "unadvertise":
                for channel_id in body["channelIds"]:
                    self.channels.pop(channel_id, None)
            return
        if frame[0] != MESSAGE_DATA:
            return
        subscription, log_time = struct.unpack_from("<IQ", frame, 1)
        channel = self.channels.get(self.subscriptions.get(subscription, -1))
        if channel is not None:
            message = channel["decode"](frame[13:])
            self.received.setdefault(channel["topic"], []).append((log_time, message))

    def pump(self, seconds: float) -> None:
        """Read frames for ``seconds``."""
        assert self.ws is not None
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                self._handle(self.ws.recv(timeout=left))
            except TimeoutError:
                return

    def wait_for(self, predicate: Any, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(self):
                return True
            self.pump(0.1)
        return bool(predicate(self))

    def subscribe(self, topics: list[str]) -> None:
        assert self.ws is not None
        by_topic = self.topics()
        new = []
        for topic in topics:
            channel_id = by_topic[topic]["id"]
            subscription = len(self.subscriptions) + 1
            self.subscriptions[subscription] = channel_id
            new.append({"id": subscription, "channelId": channel_id})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))

    def unsubscribe_all(self) -> None:
        assert self.ws is not None
        self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(self.subscriptions)}))
        self.subscriptions.clear()
