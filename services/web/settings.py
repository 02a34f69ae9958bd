from __future__ import annotations

from pathlib import Path

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings
from shared.service.settings import is_loopback


def _split(address: str) -> tuple[str, int]:
    """HOST:PORT (HOST may be [v6]) as (host, port); the validator has checked the form."""
    host, _, port = address.rpartition(":")
    return host.strip("[]"), int(port)


class WebSettings(ServiceSettings):
    """web: a page with the site from above and each wearer's view (read-only), over HTTP + WebSocket."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_WEB__")

    listen: str = Field(default="127.0.0.1:8080", description="HOST:PORT the page is served on (port 0: any)")
    tokens: dict[str, SecretStr] = Field(
        default_factory=dict, description="viewer id -> its token, in clear (else tokens_file)"
    )
    tokens_file: Path | None = Field(
        default=None,
        description="viewer tokens as salted hashes (arcas token new ID --file F), reread when it changes",
    )
    tls_cert: Path | None = Field(default=None, description="serve https:// with this certificate (PEM)")
    tls_key: Path | None = Field(default=None, description="its private key (PEM)")
    allow_plaintext: bool = Field(
        default=False,
        description="serve plain HTTP on a non-loopback address: tokens and the site cross it in clear",
    )
    rate_hz: float = Field(default=10.0, gt=0, le=10, description="updates per second to each page at most")
    cloud_hz: float = Field(
        default=2.0, ge=0, le=10, description="point clouds per second while a page is open"
    )
    max_points: int = Field(default=6000, ge=100, description="points per cloud sent to a page (decimated)")
    status_interval_s: float = Field(
        default=1.0, gt=0, description="how often every service's status is asked"
    )
    defer_s: float = Field(
        default=0.015,
        ge=0,
        le=0.5,
        description="bus messages are handled this long after they arrived: after the pipeline's stages",
    )
    gateway: str = Field(
        default="127.0.0.1:7800",
        description="HOST:PORT of tcp_gateway, watched as an observer for the wearer view",
    )
    gateway_id: str = Field(default="web", description="this service's observer id at the gateway")
    gateway_token: SecretStr = Field(default=SecretStr(""), description="its token there")
    gateway_ca: Path | None = Field(
        default=None, description="the gateway speaks TLS: check it against this CA"
    )
    gateway_pin: str | None = Field(default=None, description="or pin its certificate's SHA-256 (hex)")
    max_wearers: int = Field(
        default=8, ge=1, description="headsets watched at once (one observer connection each)"
    )
    wearer_idle_s: float = Field(
        default=10.0, gt=0, description="a headset no page has looked at for this long is no longer watched"
    )
    max_pages: int = Field(default=16, ge=1, description="pages connected at once")
    nice: int = Field(
        default=10, ge=0, le=19, description="CPU niceness: on a busy edge box the pipeline runs first"
    )

    @property
    def host(self) -> str:
        return _split(self.listen)[0]

    @property
    def port(self) -> int:
        return _split(self.listen)[1]

    @property
    def gateway_host(self) -> str:
        return _split(self.gateway)[0]

    @property
    def gateway_port(self) -> int:
        return _split(self.gateway)[1]

    @model_validator(mode="after")
    def _checked(self) -> WebSettings:
        for name, value in (("listen", self.listen), ("gateway", self.gateway)):
            host, sep, port = value.rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
                raise ValueError(f"{name} must be HOST:PORT, got {value!r}")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key go together")
        for path in (self.tls_cert, self.tls_key, self.tokens_file, self.gateway_ca):
            if path is not None and not path.is_file():
                raise ValueError(f"{path} does not exist")
        if not is_loopback(self.host):
            if not self.tokens and self.tokens_file is None:
                raise ValueError(
                    f"listen {self.listen} is not loopback: give viewers tokens (tokens or tokens_file); "
                    "anyone on that network could otherwise watch the site"
                )
            if self.tls_cert is None and not self.allow_plaintext:
                raise ValueError(
                    f"listen {self.listen} is not loopback: set tls_cert and tls_key (https://), or "
                    "allow_plaintext: true where the network may see the tokens"
                )
        return self

    @property
    def needs_token(self) -> bool:
        return bool(self.tokens) or self.tokens_file is not None
