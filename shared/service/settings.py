"""Service settings: defaults, then a YAML file, then ``ARCAS_<SERVICE>__...`` variables, then flags.

Each service defines a ``ServiceSettings`` subclass with its own ``env_prefix``; nested fields use
``__`` in variables (``ARCAS_TRACKER__BUS__CONNECT='["tcp/10.0.0.2:7447"]'``) and ``.`` on the
command line (``--bus.connect tcp/10.0.0.2:7447``). ``--config FILE.yaml`` names the YAML file.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import socket
import sys
from collections.abc import Sequence
from contextvars import ContextVar
from pathlib import Path
from typing import Literal, TypeVar

from pydantic import BaseModel, Field, ValidationError, field_validator
from pydantic_settings import (
    BaseSettings,
    CliSettingsSource,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    YamlConfigSettingsSource,
)

from shared.bus.settings import BusSettings
from shared.errors import ConfigError
from shared.topics import check_chunk

S = TypeVar("S", bound="ServiceSettings")


def is_loopback(host: str) -> bool:
    """Whether a listening address is this machine only (a server on anything else needs credentials)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


_yaml_file: ContextVar[Path | None] = ContextVar("arcas_settings_yaml", default=None)


def default_instance() -> str:
    """Unique per process by default, so scaled-out instances never share a key."""
    host = socket.gethostname().split(".")[0] or "host"
    return check_chunk(f"{host[:48]}-{os.getpid()}", "instance id")


class MetricsSettings(BaseModel):
    """Prometheus /metrics of the service (``shared.service.metrics``)."""

    port: int | None = Field(
        default=None, ge=1, le=65535, description="serve /metrics on this port (none: off)"
    )
    host: str = Field(default="127.0.0.1", description="address /metrics listens on")


class ServiceSettings(BaseSettings):
    """Settings every service has."""

    model_config = SettingsConfigDict(
        env_nested_delimiter="__",
        extra="forbid",
        nested_model_default_partial_update=True,
    )

    bus: BusSettings = Field(default_factory=BusSettings)
    instance: str = Field(default_factory=default_instance, description="instance id in alive/status keys")
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    log_format: Literal["text", "json"] = Field(default="text", description="json: one JSON object a line")
    metrics: MetricsSettings = Field(default_factory=MetricsSettings)
    nice: int = Field(
        default=0,
        ge=0,
        le=19,
        description="CPU niceness added at start, to every thread (a best-effort view yields to the rest)",
    )

    @field_validator("instance")
    @classmethod
    def _instance_is_an_id(cls, value: str) -> str:
        try:
            return check_chunk(value, "instance id")
        except ConfigError as exc:
            raise ValueError(str(exc)) from None

    watchdog_s: float = Field(
        default=3.0, gt=0, description="a loop of the service silent this long makes it unhealthy"
    )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # Earlier wins; the command line is put before all of these by pydantic-settings.
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        yaml_file = _yaml_file.get()
        if yaml_file is not None:
            sources.append(YamlConfigSettingsSource(settings_cls, yaml_file=yaml_file))
        return tuple(sources)


def kebab_flags(argv: Sequence[str], prog: str) -> list[str]:
    """``argv`` with the old snake_case flag spellings (``--tls_cert``, ``--bus.config_file``) in the
    kebab case every command takes now, each old one named once on stderr: they are accepted for one
    release. Values are left alone (only what follows ``--`` up to ``=`` is a flag's name)."""
    out: list[str] = []
    for arg in argv:
        if arg.startswith("--") and "_" in arg.partition("=")[0]:
            name, eq, value = arg.partition("=")
            new = name.replace("_", "-")
            sys.stderr.write(
                f"{prog}: {name} is deprecated, use {new} (the old spelling goes in the next release)\n"
            )
            arg = new + eq + value
        out.append(arg)
    return out


def load_settings(cls: type[S], argv: Sequence[str] | None, prog: str) -> S:
    """Build settings from YAML, environment and ``argv``; raise ``ConfigError`` with every problem named."""
    argv = kebab_flags(argv or [], prog)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", type=Path)
    known, _ = pre.parse_known_args(argv)
    if known.config is not None and not known.config.is_file():
        raise ConfigError(f"settings file {known.config} does not exist")

    root = argparse.ArgumentParser(prog=prog, description=(cls.__doc__ or "").strip())
    root.add_argument(
        "--config",
        metavar="FILE.yaml",
        type=Path,
        help="YAML settings file; environment variables and flags override it",
    )
    cli: CliSettingsSource[S] = CliSettingsSource(
        cls,
        root_parser=root,
        cli_implicit_flags=True,
        cli_kebab_case=True,
        cli_avoid_json=True,
        cli_ignore_unknown_args=False,
        cli_exit_on_error=True,
    )
    token = _yaml_file.set(known.config)
    try:
        return cls(_cli_settings_source=cli(args=argv))  # type: ignore[call-arg]
    except ValidationError as exc:
        lines = [f"  {'.'.join(str(p) for p in e['loc']) or '<root>'}: {e['msg']}" for e in exc.errors()]
        raise ConfigError(f"invalid {prog} settings:\n" + "\n".join(lines)) from None
    finally:
        _yaml_file.reset(token)
