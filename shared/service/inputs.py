"""Handlers that decode one message type from the inbox and pass it on, counting what was rejected."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from shared.bus import RawSample, decode_or_count
from shared.schemas import Message
from shared.service.runner import Handler, ServiceContext

M = TypeVar("M", bound=Message)


def typed(
    ctx: ServiceContext[Any],
    expected: type[M],
    counter: str,
    then: Callable[[M, RawSample], None] | None = None,
) -> Handler:
    """A handler that decodes ``expected``, counts it under ``counter`` and calls ``then``."""

    def handle(sample: RawSample) -> None:
        message = decode_or_count(sample, expected, ctx.board)
        if message is None:
            return
        ctx.board.count(counter)
        if then is not None:
            then(message, sample)

    return handle
