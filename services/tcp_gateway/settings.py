from __future__ import annotations

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings


class TcpGatewaySettings(ServiceSettings):
    """tcp_gateway: the headset TCP protocol on one side, the bus on the other."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_TCP_GATEWAY__")

    host: str = Field(default="0.0.0.0", description="address the headset server listens on")
    port: int = Field(default=7800, ge=0, le=65535, description="headset TCP port (0: any free port)")
    tokens: dict[str, str] = Field(default_factory=dict, description="headset id -> its auth token")
    open_access: bool = Field(default=False, description="accept any token (a lab bench only)")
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
        description="LiDAR data older than this is not predicted forward: hazards frames say stale instead",
    )
    max_auth_failures: int = Field(
        default=10, ge=1, description="failed hellos from one address within a minute before it is refused"
    )
    max_connections: int = Field(default=1024, ge=1, description="open headset connections, in total")
    max_connections_per_address: int = Field(
        default=32, ge=1, description="open headset connections from one IP address"
    )
    arrow_ttc_s: float | None = Field(
        default=4.0,
        description="also point at out-of-view hazards beyond 3 m with a TTC under this (null: off)",
    )
