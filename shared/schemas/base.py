"""Base class of every bus message and the registry the generic decoder uses."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from shared.errors import ArcasError
from shared.topics import check_chunk

# Header keys on the wire; no message field may use them.
TYPE_KEY = "msg_type"
VERSION_KEY = "schema_version"

REGISTRY: dict[tuple[str, int], type[Message]] = {}


def _id_chunk(value: str) -> str:
    try:
        return check_chunk(value, "id")
    except ArcasError as exc:  # to pydantic, a ValueError: the message is refused as invalid_fields
        raise ValueError(str(exc)) from None


# A sensor, headset, group or SLAM session id: one key-expression chunk (letters, digits, '_', '-',
# '.'), so it is safe in a key and in a file name wherever it is used ('*', '/', '..' paths never are).
Id = Annotated[str, AfterValidator(_id_chunk)]


@dataclass(frozen=True)
class WireLimits:
    """What one payload of a message type may hold, checked before and while it is decoded.

    Bytes alone do not bound memory: a megabyte of empty msgpack arrays is a million Python lists
    (about 64 bytes each). So the maps and arrays of a payload are counted too, at every depth, and
    every array, map and string is capped in length.
    """

    max_bytes: int = 64 * 1024
    max_containers: int = 256  # maps and arrays, all levels together
    max_len: int = 4096  # elements of one array or map, characters of one string


class Message(BaseModel):
    """A message on the bus. Subclasses set ``msg_type`` and ``schema_version`` once.

    Every message names its frame and time: ``stamp_s`` is UNIX-epoch seconds, ``frame_id`` a sensor
    id, ``"site"``, or a headset id.
    """

    model_config = ConfigDict(arbitrary_types_allowed=True, extra="forbid", frozen=False)

    msg_type: ClassVar[str] = ""
    schema_version: ClassVar[int] = 1
    wire_limits: ClassVar[WireLimits] = WireLimits()

    stamp_s: float = Field(description="time the message describes, UNIX epoch seconds")
    frame_id: str = Field(description="coordinate frame: a sensor id, 'site', or a headset id")

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # pydantic builds intermediate generic classes; only concrete ones name a type.
        name = cls.__dict__.get("msg_type")
        if name:
            key = (name, cls.schema_version)
            if key in REGISTRY and REGISTRY[key] is not cls:
                raise ArcasError(f"message type {name} v{cls.schema_version} is defined twice")
            REGISTRY[key] = cls


M = TypeVar("M", bound=BaseModel)


def construct_all(cls: type[M], values: dict[str, Any]) -> M:
    """``cls.model_construct(**values)`` where ``values`` sets every field, already of its declared type.

    ``model_construct`` walks the fields one by one for defaults and aliases (3.8 µs for a ``Track``);
    with every field given there is nothing to walk, so the instance is filled directly (1.3 µs) — the
    tracker builds 100 such objects per update. Checked against ``model_construct`` in the tests."""
    obj = cls.__new__(cls)
    object.__setattr__(obj, "__dict__", values)
    object.__setattr__(obj, "__pydantic_fields_set__", set(values))
    object.__setattr__(obj, "__pydantic_extra__", None)
    object.__setattr__(obj, "__pydantic_private__", None)
    return obj
