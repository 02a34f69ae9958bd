"""docs/protocol.md's example sessions are what a real gateway sends and accepts, byte for byte."""

from __future__ import annotations

import asyncio
import re
import time
from typing import Any

import msgpack

from services.tcp_gateway.server import Gateway
from shared.alignment import RigidTransform
from shared.headset_protocol.protocol import HEADER, ITEM_FIELDS
from tests.conftest import REPO
from tests.test_gateway import RecordingBus, calibrated, raw_connection, run_gateway, tracks_at

BLOCK = re.compile(r"```text\n(C→S|S→C) (\w+)\n([0-9a-f \n]+?)\n```")


def examples() -> list[tuple[str, str, bytes]]:
    text = (REPO / "docs" / "protocol.md").read_text()
    return [(way, kind, bytes.fromhex(body.replace("\n", " "))) for way, kind, body in BLOCK.findall(text)]


def body(frame: bytes) -> dict[str, Any]:
    (length,) = HEADER.unpack(frame[:4])
    assert length == len(frame) - 4
    return msgpack.unpackb(frame[4:])


def shape(value: Any) -> Any:
    """Keys in order and the type of every value, down through lists: what must not change."""
    if isinstance(value, dict):
        return [(k, shape(v)) for k, v in value.items()]
    if isinstance(value, list):
        return [shape(v) for v in value]
    return type(value).__name__


async def read(reader: asyncio.StreamReader) -> bytes:
    header = await asyncio.wait_for(reader.readexactly(4), 5.0)
    return header + await asyncio.wait_for(reader.readexactly(HEADER.unpack(header)[0]), 5.0)


def test_the_documented_frames_decode_and_say_what_they_are() -> None:
    frames = examples()
    assert [(w, k) for w, k, _ in frames] == [
        ("C→S", "hello"), ("S→C", "welcome"), ("C→S", "pose"), ("S→C", "hazards"),
        ("C→S", "hello"), ("S→C", "error"),
    ]  # fmt: skip
    for _, kind, frame in frames:
        assert body(frame)["type"] == kind
    hazards = body(frames[3][2])
    assert len(hazards["items"][0]) == len(ITEM_FIELDS) == len(body(frames[1][2])["hazard_fields"])


def test_a_real_gateway_accepts_the_documented_client_frames_and_answers_as_documented() -> None:
    (_, _, hello), (_, _, welcome), (_, _, pose), (_, _, hazards), (_, _, bad), (_, _, error) = examples()
    got: dict[str, Any] = {}

    async def session(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(hello)
        got["welcome"] = await read(reader)
        writer.write(pose)
        await asyncio.sleep(0.1)
        got["pose"] = bus.poses[-1]
        # the documented scene: one cyclist 5 m away, a standing wearer (its pose is stamped on arrival)
        bus.on_transform(calibrated("hs1", RigidTransform.identity()))
        bus.on_tracks(tracks_at(time.time(), [(7, (4.0, 3.0, 0.9), (-1.0, 0.0, 0.0))]), time.time())
        while True:
            frame = await read(reader)
            if body(frame)["type"] == "hazards" and body(frame)["items"]:
                got["hazards"] = frame
                break
        refused_reader, refused_writer = await raw_connection(port)
        refused_writer.write(bad)
        got["error"] = await read(refused_reader)

    run_gateway(session, idle_after_s=10.0)
    live_welcome = body(got["welcome"])
    assert shape(live_welcome) == shape(body(welcome))
    for key in ("version", "resumed", "hazard_fields"):
        assert live_welcome[key] == body(welcome)[key]
    assert got["pose"].headset_id == "hs1" and got["pose"].position_m == (0.0, 0.0, 1.6)  # z-up, as sent
    live, documented = body(got["hazards"]), body(hazards)
    assert shape(live) == shape(documented)
    assert live["items"][0][:3] == documented["items"][0][:3] == [7, "lidar", "cyclist"]
    assert live["items"][0][14:] == documented["items"][0][14:]  # risk, cue, side, vertical
    assert got["error"] == error  # the refusal, identical byte for byte
