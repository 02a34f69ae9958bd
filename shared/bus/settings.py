"""How a process reaches the Zenoh bus. One model, shared by every service and the CLI."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal, TypedDict

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from shared.errors import ConfigError
from shared.topics import DEFAULT_SITE, check_chunk

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"


class RetrySettings(BaseModel):
    """Reconnection backoff, so a service started before its router waits and survives a router restart."""

    model_config = ConfigDict(extra="forbid")

    period_init_ms: int = Field(default=200, gt=0)
    period_max_ms: int = Field(default=1000, gt=0)
    period_increase_factor: float = Field(default=2.0, ge=1.0)


class BusSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    site: str = Field(default=DEFAULT_SITE, description="site id, the second segment of every key")
    mode: Literal["client", "peer", "router"] = Field(default="client", description="Zenoh session mode")
    connect: list[str] = Field(default=[DEFAULT_ROUTER_ENDPOINT], description="Zenoh endpoints to connect to")
    listen: list[str] = Field(default=[], description="Zenoh endpoints to listen on")
    config_file: Path | None = Field(
        default=None, description="optional Zenoh JSON5 config; the settings above are applied on top of it"
    )
    multicast_scouting: bool = Field(default=False, description="discover peers by UDP multicast")
    connect_timeout_ms: int = Field(
        default=-1, description="how long to wait for the first connection; -1 waits forever"
    )
    exit_on_connect_failure: bool = Field(default=False)
    shared_memory: bool = Field(
        default=True,
        description="hand large payloads to processes on this host through shared memory (Zenoh's "
        "transport optimisation). A process that publishes and then exits must turn it off: what is still "
        "in flight from its shared memory when it exits is lost to the subscribers that had not read it",
    )
    retry: RetrySettings = Field(default_factory=RetrySettings)
    tls_ca: Path | None = Field(
        default=None, description="site CA (PEM): the peer's certificate must be signed by it"
    )
    tls_cert: Path | None = Field(
        default=None,
        description="this process's certificate (PEM) for mutual TLS; its common name is who it is",
    )
    tls_key: Path | None = Field(default=None, description="its private key (PEM)")

    @field_validator("site")
    @classmethod
    def _site_is_a_key_chunk(cls, site: str) -> str:
        return check_chunk(site, "site id")

    @field_validator("config_file", "tls_ca", "tls_cert", "tls_key")
    @classmethod
    def _file_exists(cls, path: Path | None) -> Path | None:
        if path is not None and not path.is_file():
            raise ValueError(f"{path} does not exist")
        return path

    @model_validator(mode="after")
    def _tls_whole(self) -> BusSettings:
        given = [p is not None for p in (self.tls_ca, self.tls_cert, self.tls_key)]
        if any(given) and not all(given):
            raise ValueError("mutual TLS needs tls_ca, tls_cert and tls_key together")
        if all(given):
            plain = [e for e in (*self.connect, *self.listen) if not e.startswith("tls/")]
            if plain:
                raise ValueError(f"with TLS every endpoint is tls/HOST:PORT, not {plain}")
        return self


class TlsFiles(TypedDict, total=False):
    tls_ca: Path
    tls_cert: Path
    tls_key: Path


def secure(directory: Path | None, who: str) -> TlsFiles:
    """The TLS settings of ``who`` from a directory made by ``arcas certs init`` (none without one)."""
    if directory is None:
        return {}
    return {
        "tls_ca": directory / "ca.pem",
        "tls_cert": directory / f"{who}.pem",
        "tls_key": directory / f"{who}.key",
    }


def zenoh_config(settings: BusSettings) -> zenoh.Config:
    """A ``zenoh.Config`` from settings: the JSON5 file first, then every setting on top."""
    try:
        conf = zenoh.Config.from_file(str(settings.config_file)) if settings.config_file else zenoh.Config()
    except zenoh.ZError as exc:
        raise ConfigError(f"Zenoh config file {settings.config_file} is not valid: {exc}") from None
    values: dict[str, object] = {
        "mode": settings.mode,
        "scouting/multicast/enabled": settings.multicast_scouting,
    }
    if not settings.shared_memory:
        values["transport/shared_memory/enabled"] = False
    if settings.connect:
        values["connect/endpoints"] = settings.connect
    if settings.listen:
        values["listen/endpoints"] = settings.listen
    if settings.tls_ca is not None and settings.tls_cert is not None and settings.tls_key is not None:
        side = "listen" if settings.mode == "router" else "connect"
        values["transport/link/tls/root_ca_certificate"] = str(settings.tls_ca)
        values[f"transport/link/tls/{side}_certificate"] = str(settings.tls_cert)
        values[f"transport/link/tls/{side}_private_key"] = str(settings.tls_key)
        values["transport/link/tls/enable_mtls"] = True
    if settings.mode != "router":
        values["connect/timeout_ms"] = settings.connect_timeout_ms
        values["connect/exit_on_failure"] = settings.exit_on_connect_failure
        values["connect/retry"] = settings.retry.model_dump()
    for key, value in values.items():
        try:
            conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ConfigError(f"Zenoh rejected {key} = {value!r}: {exc}") from None
    return conf
