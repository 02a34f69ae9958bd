"""Hazard frames for every headset at once: msgpack bytes assembled with numpy, not item by item.

A broadcast to 100 headsets × 10 targets is 1000 hazard items of 18 fields; building them as Python
lists and packing those took most of the gateway's time per track list. Every field of an item has
a fixed msgpack width (a float64 is 0xcb and 8 big-endian bytes, a fixarray one byte more) except a
few: the target's id, source and class (packed once per target), the nullable TTCs and EIP (nil is
one byte) and the cue labels (looked up by code). So each field is an (items, width) byte block
with a per-item length, the items of every headset one after the other; a mask picks the bytes of
the items that are sent, in order, and each headset's share is cut out by its item count — the same
bytes ``msgpack.packb`` gives for the list form (``tests/test_gateway.py`` checks that on random
broadcasts).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import msgpack
import numpy as np

_BE_F8 = np.dtype(">f8")
_ITEM_HEADER = bytes([0xDC, 0x00, 18])  # array16 of the 18 protocol.ITEM_FIELDS


def float_block(values: np.ndarray, fixarray: bool) -> np.ndarray:
    """``(..., k)`` floats as msgpack float64s, ``(..., 9k)`` bytes (with a fixarray header: 1 + 9k)."""
    lead, k = values.shape[:-1], values.shape[-1]
    out = np.empty((*lead, k, 9), np.uint8)
    out[..., 0] = 0xCB
    out[..., 1:] = np.ascontiguousarray(values, dtype=_BE_F8).view(np.uint8).reshape(*lead, k, 8)
    flat = out.reshape(*lead, 9 * k)
    if not fixarray:
        return flat
    return np.concatenate([np.full((*lead, 1), 0x90 | k, np.uint8), flat], axis=-1)


def byte_table(packed: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Byte strings as rows of a ``(len, widest)`` table, and their lengths."""
    width = max((len(p) for p in packed), default=1) or 1
    table = np.zeros((len(packed), width), np.uint8)
    for row, p in zip(table, packed, strict=True):
        row[: len(p)] = np.frombuffer(p, np.uint8)
    return table, np.array([len(p) for p in packed], dtype=np.int64)


def array_header(count: int) -> bytes:
    if count < 16:
        return bytes([0x90 | count])
    return bytes([0xDC]) + count.to_bytes(2, "big")


class Segments:
    """The fields of every item, in order, as byte blocks with per-item lengths."""

    def __init__(self, shape: tuple[int]) -> None:
        self.shape = shape
        self.blocks: list[np.ndarray] = []
        self.lengths: list[np.ndarray | int] = []

    def fixed(self, block: np.ndarray) -> None:
        self.blocks.append(np.broadcast_to(block, (*self.shape, block.shape[-1])))
        self.lengths.append(block.shape[-1])

    def variable(self, block: np.ndarray, lengths: np.ndarray) -> None:
        self.blocks.append(np.broadcast_to(block, (*self.shape, block.shape[-1])))
        self.lengths.append(np.broadcast_to(lengths, self.shape))

    def nullable(self, block: np.ndarray, null: np.ndarray) -> None:
        """``block`` where a value is present, nil (0xc0, one byte) where ``null``."""
        block = np.array(np.broadcast_to(block, (*self.shape, block.shape[-1])))
        block[null, 0] = 0xC0
        self.variable(block, np.where(null, 1, block.shape[-1]))

    def row_bytes(self, valid: np.ndarray, row_of: np.ndarray, rows: int) -> list[bytes]:
        """Per row (headset), the bytes of its valid items concatenated in order; ``row_of`` (items,) is
        each item's row, non-decreasing."""
        data = np.concatenate(self.blocks, axis=-1)
        keep = np.ones(data.shape, bool)
        start = 0
        for block, length in zip(self.blocks, self.lengths, strict=True):
            width = block.shape[-1]
            if not isinstance(length, int):  # only the variable fields leave bytes out
                keep[..., start : start + width] = np.arange(width) < length[..., None]
            start += width
        keep[~valid] = False
        flat = data[keep].tobytes()  # every headset's bytes, one after the other
        per_row = np.bincount(row_of, weights=keep.sum(axis=1), minlength=rows).astype(np.int64)
        ends = np.cumsum(per_row).tolist()
        return [flat[start:end] for start, end in zip([0, *ends[:-1]], ends, strict=True)]


def item_header() -> np.ndarray:
    return np.frombuffer(_ITEM_HEADER, np.uint8)


_FRAME_PREFIX = bytes([0x87]) + b"".join(msgpack.packb(v) for v in ("type", "hazards", "seq"))
_LENGTH = struct.Struct(">I")


def frames(
    seqs: Sequence[int],
    send_t: float,
    stamp_s: float,
    data_age_s: float | None,
    stale: bool,
    counts: Sequence[int],
    items: Sequence[bytes],
) -> list[bytes]:
    """Length-prefixed ``hazards`` frames (a msgpack map: type, seq, t, track_stamp, data_age_s, stale,
    items) around each headset's items' bytes; what differs between headsets is the sequence number and
    the items."""
    age = None if data_age_s is None else float(data_age_s)
    tail = b"".join(
        msgpack.packb(v)
        for v in (
            "t",
            float(send_t),
            "track_stamp",
            float(stamp_s),
            "data_age_s",
            age,
            "stale",
            stale,
            "items",
        )
    )
    out = []
    for seq, count, blob in zip(seqs, counts, items, strict=True):
        body = b"".join((_FRAME_PREFIX, msgpack.packb(seq), tail, array_header(count), blob))
        out.append(_LENGTH.pack(len(body)) + body)
    return out
