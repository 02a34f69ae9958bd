"""Codec plugin for the ``zenoh`` command of the ``zenoh-cli`` package.

Registered under the entry points ``zenoh_cli.codecs.decoders`` / ``...encoders`` as ``arcas``:

    zenoh --connect tcp/127.0.0.1:7447 subscribe -k 'arcas/**' --decoder arcas

prints every message as one JSON line with arrays summarised by dtype and shape. Status replies
and other JSON payloads are passed through; anything else is shown with the reason it is not an
ARCAS message rather than dropped.
"""

from __future__ import annotations

import json
from typing import Any

from shared.errors import SchemaError
from shared.schemas.base import TYPE_KEY, VERSION_KEY, Message
from shared.schemas.codec import decode, encode, message_class


def decode_to_json_line(key: str, value: bytes) -> str:
    try:
        message: Message = decode(value)
    except SchemaError as exc:
        try:  # status queryables answer in JSON
            return json.dumps({"key": str(key), "json": json.loads(value)}, separators=(",", ":"))
        except (ValueError, UnicodeDecodeError):
            return json.dumps(
                {"key": str(key), "error": exc.reason, "detail": exc.detail, "bytes": len(value)}
            )
    body: dict[str, Any] = {
        "key": str(key),
        TYPE_KEY: message.msg_type,
        VERSION_KEY: message.schema_version,
        **message.model_dump(mode="json"),
    }
    return json.dumps(body, separators=(",", ":"), allow_nan=True)


def encode_from_json(key: str, value: str) -> bytes:
    """``zenoh put --encoder arcas -v '{"msg_type": ..., "schema_version": 1, ...}'`` (no array fields)."""
    fields = json.loads(value)
    if not isinstance(fields, dict):
        raise SchemaError("not_a_map", "the value must be a JSON object")
    cls = message_class(fields)
    fields = {k: v for k, v in fields.items() if k not in (TYPE_KEY, VERSION_KEY)}
    return encode(cls.model_validate(fields))
