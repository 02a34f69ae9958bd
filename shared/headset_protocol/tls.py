"""TLS for a client of the gateway: the site CA checks the server, or its certificate's SHA-256 is pinned."""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import ssl
from pathlib import Path


def client_tls(ca_file: Path | None, pin_sha256: str | None) -> ssl.SSLContext | None:
    """The TLS context of a headset: checked against a CA, or pinned (checked after the handshake)."""
    if ca_file is None and pin_sha256 is None:
        return None
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.minimum_version = ssl.TLSVersion.TLSv1_3
    if ca_file is not None:
        context.load_verify_locations(ca_file)
    else:  # a pin stands for the CA: the one certificate is compared whole
        context.check_hostname = False
        context.verify_mode = ssl.CERT_NONE
    return context


def check_pin(writer: asyncio.StreamWriter, pin_sha256: str | None, where: str) -> None:
    """With a pin, the server's certificate must be exactly the pinned one (before any token is sent)."""
    if pin_sha256 is None:
        return
    der = writer.get_extra_info("ssl_object").getpeercert(binary_form=True)
    if der is None or not hmac.compare_digest(hashlib.sha256(der).hexdigest(), pin_sha256.lower()):
        writer.close()
        raise ConnectionError(f"{where}: the gateway's certificate is not the pinned one")
