from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from services.lidar_ingest.clock import ClockMode
from services.lidar_ingest.sources import parse_source
from shared.errors import ConfigError
from shared.schemas import Pose
from shared.service import ServiceSettings
from shared.topics import check_chunk


class SensorSettings(BaseModel):
    """One LiDAR: where its packets come from, what it is, and where it stands in the site frame."""

    model_config = ConfigDict(extra="forbid")

    id: str = Field(default="vlp16", description="sensor id in topic keys and frames")
    model: Literal["VLP-16", "VLP-32C", "HDL-32E", "auto"] = Field(
        default="VLP-16", description="laser table to decode with; auto = from each packet's product byte"
    )
    strict_product_id: bool = Field(
        default=False,
        description="refuse packets whose product byte disagrees with model (else decode and warn)",
    )
    source: str = Field(
        default="udp://0.0.0.0:2368",
        description="udp://HOST:PORT, pcap://PATH (pcap/pcapng) or bus:// (this sensor's recorded packet "
        "batches played back on the bus; its packets are then not published again)",
    )
    sensor_ip: str | None = Field(
        default=None,
        description="take datagrams from this address only (UDP, or a capture of several sensors; "
        "a capture otherwise gives the first data packet's sensor)",
    )
    rcvbuf_bytes: int = Field(
        default=8 * 1024 * 1024, gt=0, description="requested SO_RCVBUF of the UDP socket"
    )
    speed: float = Field(
        default=1.0, ge=0.0, description="pcap replay speed: 1 = recorded, 0 = as fast as possible"
    )
    loop: bool = Field(default=False, description="replay the capture again when it ends")
    clock: ClockMode = Field(default="auto", description="packet time: auto, device or receive (live UDP)")
    max_clock_skew_s: float = Field(
        default=1.0,
        gt=0.0,
        description="a packet whose time is further than this from its receive time is refused (clock_skew)",
    )
    clock_confirm_packets: int = Field(
        default=75,
        ge=1,
        description="packets in a row (about a revolution) that must agree before a clock jump is believed",
    )
    pose: Pose = Field(default_factory=Pose, description="sensor frame -> site frame")
    cut_azimuth_deg: float = Field(
        default=0.0, ge=0.0, lt=360.0, description="rotor azimuth where revolutions start"
    )
    min_range_m: float = Field(default=0.3, ge=0.0)
    max_range_m: float | None = Field(default=None, gt=0.0, description="default: the model's rated range")
    max_revolution_s: float = Field(
        default=0.25, gt=0.0, description="a revolution never lasts longer than this"
    )

    @field_validator("id")
    @classmethod
    def _id_is_a_key_chunk(cls, value: str) -> str:
        return check_chunk(value, "sensor id")

    @field_validator("source")
    @classmethod
    def _source_parses(cls, value: str) -> str:
        try:
            parse_source(value)
        except ConfigError as exc:
            raise ValueError(str(exc)) from None
        return value

    @model_validator(mode="after")
    def _ranges(self) -> SensorSettings:
        if self.max_range_m is not None and self.max_range_m <= self.min_range_m:
            raise ValueError("max_range_m must be greater than min_range_m")
        return self


class LidarIngestSettings(ServiceSettings):
    """lidar_ingest: Velodyne packets from UDP or a capture, decoded into one cloud per revolution."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_LIDAR_INGEST__")

    sensors: list[SensorSettings] = Field(default=[SensorSettings()], min_length=1)
    packets_per_batch: int = Field(default=32, ge=1, description="raw packets per PacketBatch message")
    publish_packets: bool = Field(default=True, description="publish raw packet batches as well as clouds")

    @model_validator(mode="after")
    def _unique_ids(self) -> LidarIngestSettings:
        ids = [s.id for s in self.sensors]
        if len(ids) != len(set(ids)):
            raise ValueError(f"sensor ids must be unique, got {ids}")
        return self
