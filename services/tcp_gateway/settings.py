from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings


class TcpGatewaySettings(ServiceSettings):
    """tcp_gateway: the headset TCP protocol on one side, the bus on the other."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_TCP_GATEWAY__")
