"""Every Zenoh key expression ARCAS uses, built from a site id.

This is the only module that spells key expressions; services ask it for keys so a rename is
one edit. Layout (``<site>`` defaults to ``demo``)::

    arcas/<site>/lidar/<sensor>/packets          raw Velodyne payloads, batched
    arcas/<site>/lidar/<sensor>/cloud            one revolution
    arcas/<site>/lidar/<sensor>/latest           the latest revolution, asked for (a queryable)
    arcas/<site>/detections/<sensor>             detections of one revolution, site frame
    arcas/<site>/tracks                          fused tracks, site frame
    arcas/<site>/paths                           the site's motion paths (learned, or given)
    arcas/<site>/headsets/<headset>/pose         headset pose in its own SLAM frame
    arcas/<site>/headsets/<headset>/transform    calibration result, site -> headset frame
    arcas/<site>/headsets/<headset>/calibrate    calibration commands from the headset
    arcas/<site>/hazards                         every headset's hazards of one track update
    arcas/<site>/headsets/<headset>/hazards      one headset's hazards (published while subscribed)
    arcas/<site>/groups/<group>/poses/<headset>       member pose in the group's shared frame
    arcas/<site>/groups/<group>/transforms/<headset>  member frame -> group frame
    arcas/<site>/groups/<group>/commands/<headset>    join / leave / anchor
    arcas/<site>/alive/<service>/<instance>      liveliness token
    arcas/<site>/status/<service>/<instance>     status queryable (JSON)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from shared.errors import ConfigError

ROOT = "arcas"
DEFAULT_SITE = "demo"
ANY = "*"

# An id (site, sensor, headset, group, SLAM session, instance) is one key-expression segment and,
# where it names a file, a file name: letters, digits, '_', '-', '.', not starting with a dot (no
# '..', no hidden file), at most 64 characters. No '/', wildcard or reserved character ('*', '$',
# '?', '#'), no NUL or newline. One pattern for settings, bus messages and headset frames alike.
_CHUNK = re.compile(r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]{0,63}")


def check_chunk(value: str, what: str) -> str:
    """Return ``value`` if it can be one key-expression segment, else raise ``ConfigError``."""
    if not isinstance(value, str) or not _CHUNK.fullmatch(value):
        raise ConfigError(
            f"{what} {value!r} cannot be used in a Zenoh key or a file name: up to 64 letters, digits, "
            "'_', '-' or '.', not starting with '.'"
        )
    return value


def _chunk_or_any(value: str, what: str) -> str:
    return value if value in (ANY, "**") else check_chunk(value, what)


@dataclass(frozen=True)
class Topics:
    """Key expressions of one site. Pass ``"*"`` for an id to get a subscription pattern."""

    site: str = DEFAULT_SITE

    def __post_init__(self) -> None:
        check_chunk(self.site, "site id")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.site}"

    def lidar_packets(self, sensor: str) -> str:
        return f"{self.prefix}/lidar/{_chunk_or_any(sensor, 'sensor id')}/packets"

    def lidar_cloud(self, sensor: str) -> str:
        return f"{self.prefix}/lidar/{_chunk_or_any(sensor, 'sensor id')}/cloud"

    def lidar_latest(self, sensor: str) -> str:
        return f"{self.prefix}/lidar/{_chunk_or_any(sensor, 'sensor id')}/latest"

    def detections(self, sensor: str) -> str:
        return f"{self.prefix}/detections/{_chunk_or_any(sensor, 'sensor id')}"

    def tracks(self) -> str:
        return f"{self.prefix}/tracks"

    def paths(self) -> str:
        return f"{self.prefix}/paths"

    def headset_pose(self, headset: str) -> str:
        return f"{self.prefix}/headsets/{_chunk_or_any(headset, 'headset id')}/pose"

    def headset_transform(self, headset: str) -> str:
        return f"{self.prefix}/headsets/{_chunk_or_any(headset, 'headset id')}/transform"

    def headset_command(self, headset: str) -> str:
        return f"{self.prefix}/headsets/{_chunk_or_any(headset, 'headset id')}/calibrate"

    def hazards(self) -> str:
        return f"{self.prefix}/hazards"

    def headset_hazards(self, headset: str) -> str:
        return f"{self.prefix}/headsets/{_chunk_or_any(headset, 'headset id')}/hazards"

    def group_command(self, group: str, headset: str) -> str:
        group = _chunk_or_any(group, "group id")
        return f"{self.prefix}/groups/{group}/commands/{_chunk_or_any(headset, 'headset id')}"

    def group_pose(self, group: str, headset: str) -> str:
        group = _chunk_or_any(group, "group id")
        return f"{self.prefix}/groups/{group}/poses/{_chunk_or_any(headset, 'headset id')}"

    def group_transform(self, group: str, headset: str) -> str:
        group = _chunk_or_any(group, "group id")
        return f"{self.prefix}/groups/{group}/transforms/{_chunk_or_any(headset, 'headset id')}"

    def alive(self, service: str, instance: str) -> str:
        service = _chunk_or_any(service, "service name")
        return f"{self.prefix}/alive/{service}/{_chunk_or_any(instance, 'instance id')}"

    def status(self, service: str, instance: str) -> str:
        service = _chunk_or_any(service, "service name")
        return f"{self.prefix}/status/{service}/{_chunk_or_any(instance, 'instance id')}"

    def all(self) -> str:
        """Everything published under this site."""
        return f"{self.prefix}/**"


def parse_alive_key(key: str) -> tuple[str, str, str]:
    """Split an ``alive`` or ``status`` key into (site, service, instance)."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[2] not in ("alive", "status"):
        raise ValueError(f"not an ARCAS alive/status key: {key!r}")
    return parts[1], parts[3], parts[4]


def id_from_key(key: str, after: str) -> str:
    """The segment that follows ``after`` in ``key`` (e.g. the sensor id after ``lidar``)."""
    parts = str(key).split("/")
    try:
        return parts[parts.index(after) + 1]
    except (ValueError, IndexError):
        raise ValueError(f"key {key!r} has no segment after {after!r}") from None
