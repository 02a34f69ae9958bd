from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings


class TcpGatewaySettings(ServiceSettings):
    """tcp_gateway: the headset TCP protocol on one side, the bus on the other."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_TCP_GATEWAY__")

    host: str = Field(default="0.0.0.0", description="address the headset server listens on")
    port: int = Field(default=7800, ge=0, le=65535, description="headset TCP port (0: any free port)")
    tls_cert: Path | None = Field(default=None, description="TLS certificate (PEM) headsets are served with")
    tls_key: Path | None = Field(default=None, description="its private key (PEM)")
    tls_engine: Literal["sslsocket", "asyncio"] = Field(
        default="sslsocket",
        description="TLS record work in OpenSSL on the socket (sslsocket) or asyncio's own TLS transport",
    )
    tls_handshake_timeout_s: float = Field(
        default=10.0, gt=0, description="a TLS handshake unfinished by then is cut"
    )
    allow_plaintext: bool = Field(
        default=False,
        description="serve plain TCP without TLS: tokens cross the network in clear (loopback or a lab only)",
    )
    tokens: dict[str, str] = Field(
        default_factory=dict,
        description="headset id -> its auth token, in clear (the demo; else tokens_file)",
    )
    tokens_file: Path | None = Field(
        default=None,
        description="headset tokens as salted hashes (arcas token new ID --file F), reread when it changes",
    )
    open_access: bool = Field(default=False, description="accept any token (a lab bench only)")
    observers: list[str] = Field(
        default_factory=list,
        description="ids (with tokens like a headset's) that may only watch a headset, read-only: "
        "they are sent what it is sent (the web view's wearer view); such an id cannot be a headset",
    )
    max_observers_per_headset: int = Field(
        default=4, ge=0, description="observer connections watching one headset at a time"
    )
    reuse_port: bool = Field(
        default=False,
        description="several gateway processes listen on one port (SO_REUSEPORT); headsets spread over them",
    )
    max_frame_bytes: int = Field(default=64 * 1024, ge=256, description="largest frame a headset may send")
    silence_timeout_s: float = Field(default=3.0, gt=0, description="a headset silent this long is closed")
    auth_timeout_s: float = Field(default=3.0, gt=0, description="a connection without hello is closed after")
    max_data_age_s: float = Field(
        default=0.4,
        gt=0,
        description="LiDAR items older than this at the send time are left out: hazards frames say stale",
    )
    max_auth_failures: int = Field(
        default=10, ge=1, description="failed hellos from one address within a minute before it is refused"
    )
    auth_backoff_s: float = Field(
        default=1.0,
        gt=0,
        description="an address over max_auth_failures is refused this long, doubled per failure",
    )
    auth_backoff_max_s: float = Field(default=300.0, gt=0, description="the longest an address is refused")
    max_connections: int = Field(default=1024, ge=1, description="open headset connections, in total")
    max_connections_per_address: int = Field(
        default=64, ge=1, description="open headset connections from one IP address (raise it behind a NAT)"
    )

    @model_validator(mode="after")
    def _tls_or_plaintext_on_purpose(self) -> TcpGatewaySettings:
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key go together")
        if self.tls_cert is None and not self.allow_plaintext:
            raise ValueError(
                "headsets need TLS: set tls_cert and tls_key (arcas certs init DIR makes them), "
                "or allow_plaintext: true on loopback or a lab bench"
            )
        for path in (self.tls_cert, self.tls_key):
            if path is not None and not path.is_file():
                raise ValueError(f"{path} does not exist")
        return self
