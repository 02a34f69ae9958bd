"""msgpack encoding of messages, and one decoder for any ARCAS payload.

A payload is a msgpack map of the message's fields plus two header keys, ``msg_type`` and
``schema_version``, so any topic can be decoded without knowing its type in advance. Every failure
raises ``SchemaError`` with a stable ``reason`` that services use as a rejection counter.
"""

from __future__ import annotations

from typing import Any, TypeVar

import msgpack
from pydantic import ValidationError

from shared.errors import SchemaError, UnknownMessageType
from shared.schemas.base import REGISTRY, TYPE_KEY, VERSION_KEY, Message, WireLimits

M = TypeVar("M", bound=Message)

# Far above any real message (a dual-return VLP-32C revolution is ~1.4 MB) and far below memory.
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024
# A payload of a type not known in advance (the CLI, recordings): the loosest of every type's limits.
ANY_LIMITS = WireLimits(max_bytes=MAX_PAYLOAD_BYTES, max_containers=65_536, max_len=65_536)


def encode(message: Message) -> bytes:
    return encode_fields(type(message), message.model_dump(mode="python"))


def encode_fields(message_cls: type[Message], fields: dict[str, Any]) -> bytes:
    """The payload of a ``message_cls`` whose ``model_dump(mode="python")`` is ``fields`` (built by the
    producer from its own arrays, unvalidated: the producer's tests check it equals ``encode``'s)."""
    fields = {**fields, TYPE_KEY: message_cls.msg_type, VERSION_KEY: message_cls.schema_version}
    packed: bytes = msgpack.packb(fields, use_bin_type=True)
    return packed


def zenoh_encoding_string(message_cls: type[Message]) -> str:
    """The Zenoh ``Encoding`` string published with a message type (the payload header is authoritative)."""
    return f"application/msgpack;{message_cls.msg_type}/v{message_cls.schema_version}"


class _Containers:
    """Counts the maps and arrays msgpack builds and stops it past a limit (its hooks see each one)."""

    def __init__(self, limit: int) -> None:
        self.left = limit

    def __call__(self, container: Any) -> Any:
        self.left -= 1
        if self.left < 0:
            raise _TooManyContainers
        return container


class _TooManyContainers(Exception):
    pass


def unpack(payload: bytes | bytearray | memoryview, limits: WireLimits = ANY_LIMITS) -> dict[str, Any]:
    """msgpack map of a payload, header included, within ``limits``. Raises ``SchemaError``."""
    if len(payload) > limits.max_bytes:
        raise SchemaError("too_large", f"payload of {len(payload)} bytes exceeds {limits.max_bytes}")
    count = _Containers(limits.max_containers)
    try:
        fields = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            list_hook=count,
            object_hook=count,
            max_array_len=limits.max_len,
            max_map_len=limits.max_len,
            max_str_len=limits.max_len,
            max_bin_len=limits.max_bytes,
            max_ext_len=0,
        )
    except _TooManyContainers:
        raise SchemaError(
            "too_many_objects", f"payload holds more than {limits.max_containers} maps and arrays"
        ) from None
    except (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, ValueError, TypeError) as exc:
        if "exceeds max_" in str(exc):  # msgpack's own length caps (an array, map or string too long)
            raise SchemaError("too_large", f"payload has a value too long ({exc})") from None
        raise SchemaError("not_msgpack", f"payload is not one msgpack value ({exc})") from None
    except Exception as exc:  # msgpack raises a few more exotic errors on hostile input
        raise SchemaError(
            "not_msgpack", f"payload is not one msgpack value ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(fields, dict):
        raise SchemaError("not_a_map", f"payload is a msgpack {type(fields).__name__}, expected a map")
    return fields


def message_class(fields: dict[str, Any]) -> type[Message]:
    name, version = fields.get(TYPE_KEY), fields.get(VERSION_KEY)
    if not isinstance(name, str) or type(version) is not int:  # True is an int to isinstance
        raise SchemaError("no_header", f"payload has no {TYPE_KEY!r}/{VERSION_KEY!r} header")
    try:
        return REGISTRY[(name, version)]
    except KeyError:
        known = sorted(f"{n} v{v}" for n, v in REGISTRY)
        raise UnknownMessageType(
            "unknown_type",
            f"message type {name} v{version} is not known to this build (known: {', '.join(known)})",
        ) from None


def decode(payload: bytes | bytearray | memoryview, expected: type[M] | None = None) -> M:
    """Decode any ARCAS payload; with ``expected`` the type must match. Raises ``SchemaError``."""
    fields = unpack(payload, expected.wire_limits if expected is not None else ANY_LIMITS)
    cls = message_class(fields)
    if expected is not None and cls is not expected:
        raise SchemaError("wrong_type", f"expected {expected.msg_type}, payload is {cls.msg_type}")
    del fields[TYPE_KEY], fields[VERSION_KEY]
    try:
        return cls.model_validate(fields)  # type: ignore[return-value]
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "<message>"
        raise SchemaError(
            "invalid_fields",
            f"{cls.msg_type}: {exc.error_count()} invalid field(s), first {where}: {first['msg']}",
        ) from None
