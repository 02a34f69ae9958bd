"""Headsets over TLS: a site CA (`arcas certs init`), the gateway serving TLS 1.3, clients that check it."""

from __future__ import annotations

import asyncio
import ssl
import subprocess
import sys
import time
from pathlib import Path

import pytest

from arcas.certs import fingerprint, init
from services.tcp_gateway.client import HeadsetClient
from services.tcp_gateway.server import Gateway
from services.tcp_gateway.service import tls_context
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
