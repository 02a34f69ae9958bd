"""Base class of every bus message and the registry the generic decoder uses."""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field

from shared.errors import ArcasError

# Header keys on the wire; no message field may use them.
TYPE_KEY = "msg_type"
VERSION_KEY = "schema_version"

REGISTRY: dict[tuple[str, int], type[Message]] = {}


class Message(BaseModel):
    """A message on the bus. Subclasses set ``msg_type`` and ``schema_version`` once.

    Every message names its frame and time: ``stamp_s`` is UNIX-epoch seconds, ``frame_id`` a sensor
    id, ``"site"``, or a headset id.
    """

    model_config = ConfigDict(arbitrary_types_allowed=True, extra="forbid", frozen=False)

    msg_type: ClassVar[str] = ""
    schema_version: ClassVar[int] = 1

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
