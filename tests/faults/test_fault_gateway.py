"""The gateway under bad days: old or mis-stamped tracks, LiDAR gone, hostile headset frames, floods."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest

from services.tcp_gateway.client import HeadsetClient
from services.tcp_gateway.server import Gateway
from shared.alignment import RigidTransform
from shared.headset_protocol.protocol import encode_frame
from tests.test_gateway import (
    RecordingBus,
    calibrated,
    hello,
    raw_connection,
    read_frame,
    read_until,
    run_gateway,
    standing,
    tracks_at,
)

CAR = [(5, (10.0, 0.0, 0.9), (-4.0, 0.0, 0.0))]


async def _calibrated_client(bus: RecordingBus, port: int) -> HeadsetClient:
    client = HeadsetClient(
        "hs1", standing, token="secret", convention="rh_zup", slam_frame=RigidTransform.identity()
    )
    await client.connect("127.0.0.1", port)
    await asyncio.sleep(0.3)
    bus.on_transform(calibrated("hs1", RigidTransform.identity()))
    return client


@pytest.mark.parametrize("age_s", [1750.0, -1800.0, 0.6])
def test_a_track_list_stamped_long_ago_or_ahead_is_never_predicted_forward(age_s: float) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = await _calibrated_client(bus, port)
        bus.on_tracks(tracks_at(time.time() - age_s, CAR), time.time())
        await asyncio.sleep(0.1)
        frame = client.stats.last_hazards
        assert frame is not None and frame["stale"] is True
        assert frame["items"] == []  # no car at 4 km, nor one 7 km behind
        assert frame["data_age_s"] == pytest.approx(age_s, abs=0.2)
        await client.close()

    board = run_gateway(test, idle_after_s=10.0)
    assert board.counter("stale_track_lists") == 1


def test_when_track_lists_stop_the_frames_turn_stale_within_half_a_second() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = await _calibrated_client(bus, port)
        for _ in range(5):  # the LiDAR chain at 10 Hz, each list about 0.11 s old on arrival
            bus.on_tracks(tracks_at(time.time() - 0.11, CAR), time.time())
            await asyncio.sleep(0.1)
        cut = time.time()
        assert client.stats.last_hazards is not None and client.stats.last_hazards["items"]
        stale_at = None
        while time.time() - cut < 1.5:
            frame = client.stats.last_hazards
            if frame is not None and frame["stale"]:
                stale_at = time.time()
                break
            await asyncio.sleep(0.01)
        assert stale_at is not None and stale_at - cut < 0.5
        assert client.stats.last_hazards["items"] == []
        frames_at_stale = client.stats.hazard_frames
        await asyncio.sleep(0.3)
        assert client.stats.hazard_frames > frames_at_stale  # still told, at the idle rate
        # The LiDAR comes back: items again at once.
        bus.on_tracks(tracks_at(time.time() - 0.11, CAR), time.time())
        await asyncio.sleep(0.05)
        assert not client.stats.last_hazards["stale"] and client.stats.last_hazards["items"]
        await client.close()

    run_gateway(test)


@pytest.mark.parametrize("t0", [float("nan"), float("inf"), float("-inf")])
def test_a_ping_with_a_non_finite_time_is_refused(t0: float) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(hello())
        await read_until(reader, "welcome")
        writer.write(encode_frame({"type": "ping", "t0": t0, "rtt_s": 0.001}))
        error = await read_until(reader, "error")
        assert error["code"] == "bad_field"
        assert gateway.headsets["hs1"].clock_offset_s is None

    board = run_gateway(test)
    assert board.rejected("bad_field") == 1


def test_connections_are_capped_per_address_and_in_total() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        held = [await raw_connection(port) for _ in range(3)]
        reader, _ = await raw_connection(port)  # the fourth from 127.0.0.1
        assert await asyncio.wait_for(reader.read(), 2.0) == b""  # cut at once, sent nothing
        assert gateway.open_connections == 3
        for _, writer in held:
            writer.close()
        await asyncio.sleep(0.2)
        assert gateway.open_connections == 0 and gateway.per_address == {}
        _, writer = await raw_connection(port)  # room again
        writer.write(hello())
        await asyncio.sleep(0.1)
        assert "hs1" in gateway.connections

    board = run_gateway(test, max_connections_per_address=3)
    assert board.rejected("too_many_from_address") == 1

    async def total(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        _ = [await raw_connection(port) for _ in range(2)]
        reader, _ = await raw_connection(port)
        assert await asyncio.wait_for(reader.read(), 2.0) == b""

    assert run_gateway(total, max_connections=2).rejected("too_many_connections") == 1


def test_a_peer_that_stops_reading_is_released_after_it_is_closed() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", port))
        sock.setblocking(False)
        reader, writer = await asyncio.open_connection(sock=sock)
        writer.write(hello())
        await read_frame(reader)  # welcome; from now on it reads nothing
        writer.write(encode_frame({"type": "pose", "t": time.time(), "p": [0, 0, 1.6], "q": [0, 0, 0, 1]}))
        await asyncio.sleep(0.1)
        bus.on_transform(calibrated("hs1", RigidTransform.identity()))
        many = [(k, (10.0 + k, float(k), 0.9), (-1.0, 0.0, 0.0)) for k in range(60)]
        for _ in range(400):  # megabytes of hazards into a socket nobody reads
            bus.on_tracks(tracks_at(time.time() - 0.1, many), time.time())
        conn = gateway.connections["hs1"]
        assert conn.paused
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not conn.transport.is_closing():
            await asyncio.sleep(0.05)
        assert "hs1" not in gateway.connections  # closed for silence: not checked again each second
        while time.monotonic() < deadline and gateway.open_connections:
            await asyncio.sleep(0.05)
        assert gateway.open_connections == 0  # and the socket with its queued megabytes released
        writer.close()

    board = run_gateway(test, silence_timeout_s=0.6, heartbeat_every_s=0.2, close_grace_s=0.5)
    assert board.rejected("heartbeat_timeout") == 1
    assert board.counter("connections_aborted") == 1


def test_transforms_for_a_flood_of_unknown_headsets_are_not_all_kept() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        for k in range(20):
            bus.on_transform(calibrated(f"fake{k}", RigidTransform.identity()))
        assert len(gateway.headsets) == 5

    assert run_gateway(test, max_known_headsets=5).rejected("too_many_headsets") == 15


def test_a_track_list_sent_again_by_the_idle_timer_leaves_the_turn_rates_alone() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = await _calibrated_client(bus, port)
        now = time.time()
        old = tracks_at(now - 0.2, [(5, (10.0, 0.0, 0.9), (-4.0, 0.0, 0.0))])
        new = tracks_at(now - 0.1, [(5, (9.6, 0.0, 0.9), (-4.0, -0.4, 0.0))])  # turning
        bus.on_tracks(old, time.time())
        bus.on_tracks(new, time.time())
        before = dict(bus.stage.turn_rates._last)
        assert before[5][2] != 0.0
        await asyncio.sleep(0.3)  # the idle timer sends the last list again, twice or more
        assert client.stats.hazard_frames >= 4
        assert bus.stage.turn_rates._last == before
        await client.close()

    run_gateway(test)


@pytest.mark.parametrize(("headset", "token"), [("hs1", "sécret"), ("hs1", "wrong"), ("nobody", "secret")])
def test_a_bad_token_gets_the_same_answer_whatever_the_id_and_is_counted(headset: str, token: str) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(hello(headset, token))
        error = await read_until(reader, "error")
        assert error == {
            "type": "error",
            "code": "auth_failed",
            "message": "that headset id and token are not allowed",
        }

    assert run_gateway(test).rejected("auth_failed") == 1


def test_token_guessing_from_one_address_is_throttled() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        for k in range(4):
            reader, writer = await raw_connection(port)
            writer.write(hello("hs1", f"guess{k}"))
            assert (await read_until(reader, "error"))["code"] == "auth_failed"
        reader, writer = await raw_connection(port)  # the fifth try: cut before it can guess
        writer.write(hello("hs1", "secret"))
        assert await asyncio.wait_for(reader.read(), 2.0) == b""
        assert "hs1" not in gateway.connections

    board = run_gateway(test, max_auth_failures=4)
    assert board.rejected("auth_failed") == 4 and board.rejected("auth_throttled") == 1


def test_a_hello_whose_version_is_a_boolean_is_refused() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(
            encode_frame({"type": "hello", "headset_id": "hs1", "token": "secret", "versions": [True]})
        )
        assert (await read_until(reader, "error"))["code"] == "bad_field"

    assert run_gateway(test).rejected("bad_field") == 1


def test_failed_hellos_back_off_exponentially_per_address_and_other_addresses_are_unaffected() -> None:
    """20 wrong tokens in a row from one address: after the third it is refused for 0.2 s, then 0.4,
    0.8...; meanwhile another address gets in at once with the right token."""

    async def attempt(port: int, token: str, source: str = "127.0.0.1") -> str:
        reader, writer = await asyncio.open_connection("127.0.0.1", port, local_addr=(source, 0))
        writer.write(hello("hs1", token))
        try:
            frame = await read_frame(reader, timeout=2.0)
        except (asyncio.IncompleteReadError, ConnectionError):
            return "refused"  # cut before it could guess: sent nothing
        finally:
            writer.close()
        return frame.get("code", frame["type"])

    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        answers = [await attempt(port, f"guess{k}") for k in range(20)]
        assert answers[:3] == ["auth_failed"] * 3 and set(answers[3:]) == {"refused"}  # no waiting: refused
        assert await attempt(port, "secret", source="127.0.0.2") == "welcome"
        await asyncio.sleep(0.25)  # the first back-off (0.2 s) is over: one more guess is heard...
        assert await attempt(port, "guess") == "auth_failed"
        await asyncio.sleep(0.25)  # ...and the next back-off is twice as long
        assert await attempt(port, "secret") == "refused"
        await asyncio.sleep(0.25)
        assert await attempt(port, "secret") == "welcome"

    board = run_gateway(test, max_auth_failures=3, auth_backoff_s=0.2, auth_failure_delay_s=0.0)
    assert board.rejected("auth_failed") == 4 and board.rejected("auth_throttled") == 18
