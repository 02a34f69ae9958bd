"""Headset protocol v1: length-prefixed msgpack frames (see docs/protocol.md for the full text).

A frame is a 4-byte big-endian unsigned length N, then N bytes of one msgpack map with a ``type`` key.
The size is checked before anything is allocated; every malformed frame becomes a ``ProtocolError``
with a stable code, which closes that connection only.
"""

from __future__ import annotations

import math
import struct
from typing import Any, Literal

import msgpack
from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError, field_validator

from shared.topics import check_chunk

PROTOCOL_VERSIONS = (1,)
HEADER = struct.Struct(">I")
DEFAULT_MAX_FRAME = 64 * 1024

Convention = Literal["unity", "rh_zup"]

# One hazard item is a msgpack array in this order (docs/protocol.md; also sent in ``welcome``).
ITEM_FIELDS = (
    "id",
    "source",
    "class",
    "p",
    "v",
    "size",
    "q",
    "distance_m",
    "bearing_deg",
    "ttc_s",
    "ttc_other_s",
    "eip",
    "closest_dist_m",
    "closest_t_s",
    "risk",
    "cue",
    "side",
    "vertical",
)


class ProtocolError(Exception):
    """A frame or a session step the server refuses; ``code`` goes into the ``error`` frame."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


def encode_frame(message: dict[str, Any]) -> bytes:
    payload: bytes = msgpack.packb(message, use_bin_type=True)
    return HEADER.pack(len(payload)) + payload


def check_length(length: int, max_frame: int) -> None:
    if length > max_frame:
        raise ProtocolError("frame_too_large", f"frame of {length} bytes, the limit is {max_frame}")
    if length == 0:
        raise ProtocolError("empty_frame", "a frame of 0 bytes")


def decode_payload(payload: bytes) -> dict[str, Any]:
    try:
        message = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for bad input
        raise ProtocolError("bad_msgpack", f"{type(exc).__name__}: {exc}") from None
    if not isinstance(message, dict):
        raise ProtocolError("not_a_map", f"a frame must be a msgpack map, got {type(message).__name__}")
    kind = message.get("type")
    if not isinstance(kind, str):
        raise ProtocolError("no_type", "a frame must have a string 'type'")
    return message


class _Frame(BaseModel):
    # Unknown keys: newer clients may add some. NaN and infinity are never a valid number here (a NaN
    # ping time would put NaN stamps on the bus).
    model_config = ConfigDict(extra="ignore", strict=False, allow_inf_nan=False)


class Hello(_Frame):
    type: Literal["hello"]
    headset_id: str
    token: str = ""
    versions: list[StrictInt] = Field(min_length=1)  # true is no version 1
    device: str = "unknown"
    convention: Convention = "unity"
    fov_deg: float = Field(default=106.0, gt=0.0, le=360.0)
    group: str | None = None
    primary: bool = False
    resume_session: str | None = None
    # An observer (its own id in headset_id, allowed by the gateway's `observers`) watches this headset:
    # it is sent the same hazards frames, calibration frames and the headset's poses, and sends nothing.
    observe: str | None = None

    @field_validator("headset_id", "group", "observe")
    @classmethod
    def _chunk(cls, value: str | None) -> str | None:
        if value is None:
            return None
        try:
            return check_chunk(value, "id")
        except Exception as exc:  # a ConfigError: to pydantic, a ValueError
            raise ValueError(str(exc)) from None


class Calibrate(_Frame):
    type: Literal["calibrate"]
    action: Literal["start", "cancel", "reset"]


class Group(_Frame):
    type: Literal["group"]
    action: Literal["join", "leave", "anchor"]
    group: str | None = None
    primary: bool = False


class Ping(_Frame):
    type: Literal["ping"]
    t0: float
    rtt_s: float | None = Field(default=None, ge=0.0)


CLIENT_FRAMES: dict[str, type[_Frame]] = {
    "hello": Hello,
    "calibrate": Calibrate,
    "group": Group,
    "ping": Ping,
}
TRACKING_STATES = ("tracking", "limited", "lost")


def parse_model(message: dict[str, Any], cls: type[_Frame]) -> Any:
    try:
        return cls.model_validate(message)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ProtocolError("bad_field", f"{message.get('type')}.{where}: {first['msg']}") from None


def _floats(value: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise ProtocolError("bad_field", f"pose.{what} must be a list of {n} numbers")
    out = []
    for v in value:
        if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
            raise ProtocolError("bad_field", f"pose.{what} must hold finite numbers")
        out.append(float(v))
    return tuple(out)


def parse_pose(message: dict[str, Any]) -> tuple[float, tuple[float, ...], tuple[float, ...], str, str]:
    """The hot path (72 Hz per headset) is checked by hand, not through pydantic: (t, p, q, state, slam)."""
    t = message.get("t")
    if not isinstance(t, int | float) or isinstance(t, bool) or not math.isfinite(t):
        raise ProtocolError("bad_field", "pose.t must be a finite number (headset clock, seconds)")
    p = _floats(message.get("p"), 3, "p")
    q = _floats(message.get("q"), 4, "q")
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > 1e-2:
        raise ProtocolError("bad_field", f"pose.q must be a unit quaternion, its norm is {norm:.4g}")
    state = message.get("tracking", "tracking")
    if state not in TRACKING_STATES:
        raise ProtocolError("bad_field", f"pose.tracking must be one of {TRACKING_STATES}")
    slam = message.get("slam_session", "0")
    if not isinstance(slam, str):
        raise ProtocolError("bad_field", "pose.slam_session must be a string")
    try:
        check_chunk(slam, "SLAM session id")
    except Exception:
        raise ProtocolError("bad_field", "pose.slam_session: letters, digits, '_', '-', '.' only") from None
    return float(t), p, tuple(c / norm for c in q), state, slam
