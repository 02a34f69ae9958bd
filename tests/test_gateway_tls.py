"""Headsets over TLS: a site CA (`arcas certs init`), the gateway serving TLS 1.3, clients that check it."""

from __future__ import annotations

import asyncio
import socket
import ssl
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from arcas.certs import fingerprint, init
from services.tcp_gateway.client import HeadsetClient
from services.tcp_gateway.server import Gateway
from services.tcp_gateway.service import tls_context
from services.tcp_gateway.tls import serve_tls
from tests import test_gateway
from tests.conftest import REPO
from tests.test_gateway import RecordingBus, hello, raw_connection, read_until, run_gateway, standing


@pytest.fixture(scope="module")
def site_certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("certs")
    init(directory, ["127.0.0.1"])
    return directory


def _tls(certs: Path) -> ssl.SSLContext:
    return tls_context(certs / "gateway.pem", certs / "gateway.key")


def test_a_headset_that_checks_the_site_ca_gets_its_welcome(site_certs: Path) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = HeadsetClient("hs1", standing, token="secret", ca_file=site_certs / "ca.pem")
        await client.connect("127.0.0.1", port)
        await asyncio.sleep(0.3)
        assert client.stats.welcome is not None and "hs1" in gateway.connections
        await client.close()

    run_gateway(test, tls=_tls(site_certs))


def test_a_pinned_certificate_is_accepted_and_another_is_refused(site_certs: Path, tmp_path: Path) -> None:
    pin = fingerprint((site_certs / "gateway.pem").read_bytes())
    other = tmp_path / "other"
    init(other, ["127.0.0.1"])

    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = HeadsetClient("hs1", standing, token="secret", pin_sha256=pin)
        await client.connect("127.0.0.1", port)
        await asyncio.sleep(0.3)
        assert client.stats.welcome is not None
        await client.close()
        wrong = HeadsetClient(
            "hs1", standing, token="secret", pin_sha256=fingerprint((other / "gateway.pem").read_bytes())
        )
        with pytest.raises(ConnectionError, match="not the pinned one"):
            await wrong.connect("127.0.0.1", port)  # refused before the token is sent

    run_gateway(test, tls=_tls(site_certs))


def test_a_certificate_from_another_ca_is_refused(site_certs: Path, tmp_path: Path) -> None:
    init(tmp_path, ["127.0.0.1"])

    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = HeadsetClient("hs1", standing, token="secret", ca_file=tmp_path / "ca.pem")
        with pytest.raises(OSError):  # ssl.SSLCertVerificationError
            await client.connect("127.0.0.1", port)
        assert not gateway.connections

    run_gateway(test, tls=_tls(site_certs))


def test_a_plain_tcp_client_on_the_tls_port_gets_no_welcome(site_certs: Path) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(hello())
        received = await asyncio.wait_for(reader.read(), 5.0)
        assert b"welcome" not in received and b"session_id" not in received
        assert not gateway.connections

    run_gateway(test, tls=_tls(site_certs))


def test_the_gateway_will_not_serve_plain_tcp_unless_told() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "services.tcp_gateway", "--bus.connect", "tcp/127.0.0.1:1"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and "headsets need TLS" in done.stderr


def test_certs_init_makes_a_ca_and_refuses_to_overwrite_it(tmp_path: Path) -> None:
    command = [sys.executable, "-m", "arcas", "certs", "init", str(tmp_path / "site"), "--host", "10.0.0.5"]
    first = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert first.returncode == 0 and "--pin" in first.stdout
    names = {p.name for p in (tmp_path / "site").iterdir()}
    assert {"ca.pem", "ca.key", "gateway.pem", "gateway.key", "detector.pem", "operator.pem"} <= names
    assert ((tmp_path / "site" / "ca.key").stat().st_mode & 0o077) == 0  # keys readable by the owner only
    again = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert again.returncode == 1


def _token(command: str, headset: str, file: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "arcas", "token", command, headset, "--file", str(file)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_hashed_tokens_are_added_and_revoked_without_a_restart(tmp_path: Path) -> None:
    file = tmp_path / "tokens.json"
    made = _token("new", "hs9", file)
    token = made.stdout.strip()
    assert made.returncode == 0 and len(token) >= 40 and token not in file.read_text()
    assert (file.stat().st_mode & 0o077) == 0

    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = HeadsetClient("hs9", standing, token=token)
        await client.connect("127.0.0.1", port)
        await asyncio.sleep(0.3)
        assert client.stats.welcome is not None
        assert _token("revoke", "hs9", file).returncode == 0
        await asyncio.sleep(1.5)  # the gateway rereads the file at its next heartbeat
        assert client.stats.error is not None and client.stats.error["code"] == "auth_failed"
        again = HeadsetClient("hs9", standing, token=token)
        await again.connect("127.0.0.1", port)
        await asyncio.sleep(1.0)
        assert again.stats.welcome is None and again.stats.error["code"] == "auth_failed"

    board = run_gateway(test, tokens_file=file, heartbeat_every_s=0.5)
    assert board.counter("token_file_reloads") >= 1


@pytest.mark.parametrize(("headset", "token"), [("hs1", "wrong"), ("nobody", "secret")])
def test_every_failed_hello_is_answered_after_the_same_delay(headset: str, token: str) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        sent = time.monotonic()
        writer.write(hello(headset, token))
        error = await read_until(reader, "error")
        assert error["code"] == "auth_failed" and time.monotonic() - sent >= 0.45

    run_gateway(test, auth_failure_delay_s=0.5)


# The socket behaviours of test_gateway.py, again over TLS (tls.py's transport and asyncio's).
_OVER_TLS = {
    "malformed_frame": lambda: test_gateway.test_malformed_frames_close_that_connection_only_with_a_reason(
        struct.pack(">I", 10_000_000), "frame_too_large"
    ),
    "bad_frames_after_hello": test_gateway.test_bad_frames_after_hello_close_the_connection_and_are_counted,
    "wrong_token_and_silence": (
        test_gateway.test_a_wrong_token_is_refused_and_a_silent_connection_gets_nothing
    ),
    "silent_headset": test_gateway.test_a_headset_that_goes_silent_is_closed,
    "poses": test_gateway.test_poses_reach_the_bus_in_server_time_and_right_handed_z_up,
    "hazards": lambda: (
        test_gateway.test_hazards_arrive_in_the_headset_frame_and_convention_without_the_wearer("unity")
    ),
    "slow_reader": test_gateway.test_a_slow_reader_gets_the_newest_hazards_and_memory_stays_bounded,
    "reconnect": test_gateway.test_a_reconnecting_headset_resumes_its_session_and_calibration,
    "commands": test_gateway.test_calibrate_and_group_frames_become_bus_commands,
    "two_gateways_one_port": test_gateway.test_two_gateways_share_one_port_and_every_headset_is_served,
}


@pytest.fixture(params=["sslsocket", "asyncio"])
def over_tls(request: pytest.FixtureRequest, site_certs: Path) -> Iterator[str]:
    client = ssl.create_default_context(cafile=str(site_certs / "ca.pem"))
    server = _tls(site_certs)
    engine = request.param
    saved = dict(test_gateway.LINK)
    test_gateway.LINK.update(server=server, client=client, ca_file=site_certs / "ca.pem", engine=engine)
    try:
        yield engine
    finally:
        test_gateway.LINK.clear()
        test_gateway.LINK.update(saved)


@pytest.mark.parametrize("case", sorted(_OVER_TLS))
def test_the_socket_behaviours_hold_over_tls(case: str, over_tls: str) -> None:
    _OVER_TLS[case]()


def test_a_large_write_to_a_slow_reader_arrives_whole_and_in_order(site_certs: Path) -> None:
    """Writes the socket cannot take at once wait in the transport (OpenSSL's retry rule) and pause it."""
    chunks = [bytes([k]) * (300_000 + k) for k in range(8)]  # ~2.4 MB: far over the socket buffers
    paused: list[bool] = []
    got = bytearray()

    class Sender(asyncio.Protocol):
        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            assert isinstance(transport, asyncio.WriteTransport)
            transport.set_write_buffer_limits(high=64 * 1024)
            transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8192)
            for chunk in chunks:
                transport.write(chunk)
            transport.close()  # after the buffer

        def pause_writing(self) -> None:
            paused.append(True)

        def resume_writing(self) -> None:
            paused.append(False)

    async def main() -> None:
        server = await serve_tls(Sender, "127.0.0.1", 0, _tls(site_certs))
        port = server.sockets[0].getsockname()[1]
        client = ssl.create_default_context(cafile=str(site_certs / "ca.pem"))
        small = socket.socket()
        small.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8192)
        small.connect(("127.0.0.1", port))
        reader, writer = await asyncio.open_connection(sock=small, ssl=client, server_hostname="127.0.0.1")
        await asyncio.sleep(0.3)  # the sender fills every buffer while nobody reads
        while True:
            data = await asyncio.wait_for(reader.read(65536), 10)
            if not data:
                break
            got.extend(data)
            await asyncio.sleep(0.001)
        writer.close()
        server.close()

    asyncio.run(main())
    assert bytes(got) == b"".join(chunks)
    assert paused[:2] == [True, False]


def test_a_connection_that_never_finishes_its_handshake_is_cut_and_counted(site_certs: Path) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, _ = await raw_connection(port)  # plain TCP: says nothing, never starts TLS
        assert await asyncio.wait_for(reader.read(), 5.0) == b""
        assert gateway.board.rejected("tls_handshake_failed") == 1

    run_gateway(test, tls=_tls(site_certs), tls_handshake_timeout_s=0.3)
