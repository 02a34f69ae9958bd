from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from services.foxglove.core import SceneSettings
from shared.service import ServiceSettings
from shared.service.settings import is_loopback


class FoxgloveSettings(ServiceSettings):
    """foxglove: clouds, tracks, headsets and hazards for the Foxglove app, on its WebSocket protocol."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_FOXGLOVE__")

    host: str = Field(default="127.0.0.1", description="address the WebSocket server listens on")
    port: int = Field(default=8765, ge=0, le=65535, description="its port (0: any free port)")
    tls_cert: Path | None = Field(default=None, description="serve wss:// with this certificate (PEM)")
    tls_key: Path | None = Field(default=None, description="its private key (PEM, PKCS#8)")
    allow_plaintext: bool = Field(
        default=False,
        description="listen on a non-loopback address without TLS: anyone on the network sees the site",
    )
    max_points: int = Field(
        default=30_000, ge=100, description="points per cloud message at most (decimated)"
    )
    cloud_hz: float = Field(default=10.0, gt=0, le=20, description="clouds per second per sensor at most")
    defer_s: float = Field(
        default=0.015,
        ge=0,
        le=0.5,
        description="each message is handled this long after it arrived: once the pipeline's stages have "
        "sent that revolution's hazards (a view's work while they run slows them on a small box)",
    )
    cloud_delay_s: float = Field(
        default=0.005,
        ge=0,
        le=0.5,
        description="a cloud is fetched this long after its track list was handled (itself defer_s late)",
    )
    message_backlog: int = Field(
        default=32,
        ge=4,
        description="messages queued per viewer; beyond it the oldest is dropped (a slow viewer loses "
        "frames, the bus never waits)",
    )
    pose_interval_s: float = Field(
        default=0.05, ge=0, description="a headset's poses closer together than this are skipped"
    )
    idle_scene_s: float = Field(
        default=0.5, gt=0, description="no track list for this long: the scene is sent without tracks"
    )
    status_interval_s: float = Field(
        default=1.0, gt=0, description="how often every service's status is asked for (status channels)"
    )
    cone_range_m: float = Field(default=6.0, gt=0, description="length of a headset's drawn view cone")
    max_channels: int = Field(default=1024, ge=16, description="JSON channels (one per key) at most")
    nice: int = Field(
        default=10,
        ge=0,
        le=19,
        description="CPU niceness added at start: on a busy edge box the pipeline's stages run first",
    )

    @model_validator(mode="after")
    def _tls_off_loopback(self) -> FoxgloveSettings:
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key go together")
        if self.tls_cert is None and not is_loopback(self.host) and not self.allow_plaintext:
            raise ValueError(
                f"host {self.host} is not loopback: set tls_cert and tls_key (wss://), or allow_plaintext: "
                "true where everyone on that network may see the site"
            )
        for path in (self.tls_cert, self.tls_key):
            if path is not None and not path.is_file():
                raise ValueError(f"{path} does not exist")
        return self

    def scene(self) -> SceneSettings:
        return SceneSettings(max_points=self.max_points, cone_range_m=self.cone_range_m)
