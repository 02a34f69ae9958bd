"""The site file: one YAML that says what a site is — its sensors and their poses, where the site frame
sits on the Earth, its zones and the gateway's settings — read by ``arcas up --site-file`` and written
into by ``arcas survey`` and ``arcas register``, which change only what they computed (ruamel.yaml
round trip: the rest of the file, its comments and its order stay as they were).

```yaml
site: corner                  # the bus's site id
origin:                       # the site frame on the Earth (for georeferenced output)
  latitude_deg: 48.1372
  longitude_deg: 11.5756
  altitude_m: 519.0
  bearing_deg: 90.0           # bearing of the site x axis, clockwise from north
sensors:
  - id: north
    model: VLP-16
    source: udp://0.0.0.0:2368
    pose: {x_m: 0.0, y_m: 0.0, z_m: 4.1, roll_deg: 0.3, pitch_deg: -1.2, yaw_deg: 0.0}
  - id: south
    model: VLP-16
    source: udp://0.0.0.0:2369
    pose: {x_m: 18.2, y_m: -9.7, z_m: 3.9, roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 141.0}
zones:
  - {name: crossing, polygon_m: [[2, -3], [14, -3], [14, 3], [2, 3]]}
gateway: {port: 7800}          # tcp_gateway settings, as its settings file would give them
lanes:                         # paths given by hand (the paths service learns the rest from the tracks)
  - {group: vehicle, centre_m: [[-40, -1.75], [40, -1.75]], width_m: 0.8, speed_mps: 11}
```
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from scipy.spatial.transform import Rotation

from services.paths.core import SiteLane
from shared.errors import ConfigError
from shared.schemas import Pose
from shared.topics import check_chunk


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SensorPose(_Model):
    """sensor frame -> site frame: translated by (x, y, z), rotated Rz(yaw) Ry(pitch) Rx(roll)."""

    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    roll_deg: float = Field(default=0.0, ge=-90, le=90)
    pitch_deg: float = Field(default=0.0, ge=-90, le=90)
    yaw_deg: float = Field(default=0.0, ge=-360, le=360)

    def as_pose(self) -> Pose:
        x, y, z, w = Rotation.from_euler(
            "ZYX", [self.yaw_deg, self.pitch_deg, self.roll_deg], degrees=True
        ).as_quat()
        return Pose(
            position_m=(self.x_m, self.y_m, self.z_m),
            orientation_xyzw=(float(x), float(y), float(z), float(w)),
        )

    @staticmethod
    def from_matrix(rotation: Any, translation: Any) -> SensorPose:
        yaw, pitch, roll = Rotation.from_matrix(rotation).as_euler("ZYX", degrees=True)
        x, y, z = (float(c) for c in translation)
        return SensorPose(
            x_m=x, y_m=y, z_m=z, roll_deg=float(roll), pitch_deg=float(pitch), yaw_deg=float(yaw)
        )


class SiteSensor(_Model):
    id: str
    model: Literal["VLP-16", "VLP-32C", "HDL-32E", "auto"] = "VLP-16"
    source: str = Field(
        description="udp://HOST:PORT, pcap://FILE, or sim://SCENE (that sensor of a simulated scene)"
    )
    pose: SensorPose = Field(default_factory=SensorPose)
    cut_azimuth_deg: float = Field(default=0.0, ge=0.0, lt=360.0)

    @field_validator("id")
    @classmethod
    def _id(cls, value: str) -> str:
        return check_chunk(value, "sensor id")


class Origin(_Model):
    latitude_deg: float = Field(ge=-90, le=90)
    longitude_deg: float = Field(ge=-180, le=180)
    altitude_m: float = 0.0
    bearing_deg: float = Field(default=0.0, ge=0, lt=360, description="bearing of the site x axis from north")


class Zone(_Model):
    name: str
    polygon_m: list[tuple[float, float]] = Field(min_length=3)


class SiteFile(_Model):
    site: str = "demo"
    origin: Origin | None = None
    sensors: list[SiteSensor] = Field(min_length=1)
    zones: list[Zone] = Field(default_factory=list)
    gateway: dict[str, Any] = Field(default_factory=dict, description="tcp_gateway settings")
    lanes: list[SiteLane] = Field(
        default_factory=list,
        description="paths given by hand, published by the paths service beside the learned",
    )

    @field_validator("sensors")
    @classmethod
    def _unique(cls, sensors: list[SiteSensor]) -> list[SiteSensor]:
        ids = [s.id for s in sensors]
        if len(set(ids)) != len(ids):
            raise ValueError(f"sensor ids must be unique, got {ids}")
        return sensors

    @field_validator("gateway")
    @classmethod
    def _gateway_settings(cls, gateway: dict[str, Any]) -> dict[str, Any]:
        from services.tcp_gateway.settings import TcpGatewaySettings

        unknown = sorted(set(gateway) - set(TcpGatewaySettings.model_fields))
        if unknown:
            raise ValueError(f"gateway: {unknown} are not tcp_gateway settings")
        return gateway

    def sensor(self, sensor_id: str) -> SiteSensor:
        for sensor in self.sensors:
            if sensor.id == sensor_id:
                return sensor
        raise ConfigError(
            f"the site file has no sensor {sensor_id!r} (it has {[s.id for s in self.sensors]})"
        )

    def ingest_sensors(self) -> list[dict[str, Any]]:
        """lidar_ingest's ``sensors`` setting (sim:// sources are the simulator's UDP, set by the caller)."""
        return [
            {
                "id": s.id,
                "model": s.model,
                "source": s.source,
                "pose": json.loads(s.pose.as_pose().model_dump_json()),
                "cut_azimuth_deg": s.cut_azimuth_deg,
            }
            for s in self.sensors
        ]

    def gateway_env(self) -> dict[str, str]:
        return {
            f"ARCAS_TCP_GATEWAY__{key.upper()}": value if isinstance(value, str) else json.dumps(value)
            for key, value in self.gateway.items()
        }


def _yaml() -> Any:
    from ruamel.yaml import YAML

    yaml = YAML()
    yaml.preserve_quotes = True
    yaml.width = 110
    return yaml


def load(path: Path) -> SiteFile:
    try:
        data = _yaml().load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"site file {path}: {exc.strerror}") from None
    except Exception as exc:  # ruamel's parser errors
        raise ConfigError(f"site file {path}: not YAML: {exc}") from None
    try:
        return SiteFile.model_validate(json.loads(json.dumps(data)))
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ConfigError(f"site file {path}: {where}: {first['msg']}") from None


def update_pose(path: Path, sensor_id: str, fields: dict[str, float], model: str | None = None) -> None:
    """Set these pose fields of one sensor (creating the file, or the sensor, when missing) and leave
    everything else as it is."""
    yaml = _yaml()
    data = yaml.load(path.read_text()) if path.exists() else None
    if data is None:
        from ruamel.yaml.comments import CommentedMap

        data = CommentedMap()
    sensors = data.setdefault("sensors", [])
    entry = next((s for s in sensors if s.get("id") == sensor_id), None)
    if entry is None:
        port = 2368 + len(sensors)  # Velodyne's data port, then one each: sensors never share a socket
        entry = {"id": sensor_id, "model": model or "VLP-16", "source": f"udp://0.0.0.0:{port}", "pose": {}}
        sensors.append(entry)
    pose = entry.setdefault("pose", {})
    for key, value in fields.items():
        pose[key] = round(float(value), 5) if math.isfinite(value) else value
    out = io.StringIO()
    yaml.dump(data, out)
    SiteFile.model_validate(json.loads(json.dumps(yaml.load(out.getvalue()))))  # never write a broken file
    path.write_text(out.getvalue())
