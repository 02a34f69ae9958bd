"""numpy arrays as pydantic fields that travel as raw little-endian bytes.

On the wire an array is a msgpack map ``{"dtype": ..., "shape": [...], "data": <bin>}``. ``dtype`` is
a numpy type string (``"<f4"``) or, for structured arrays, a list of ``[name, type]`` pairs. Arrays
never travel as lists: a 28,800-point cloud costs ~40 µs as bytes and ~20 ms as lists.

``Array(dtype=..., shape=(None, 3))`` builds the annotated field type; ``None`` in ``shape`` means
any length on that axis. Validation accepts an ``ndarray`` (converted to the declared dtype and
little-endian) or the wire map (checked: dtype, shape, byte count).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Annotated, Any

import numpy as np
from pydantic import PlainSerializer, PlainValidator, SerializationInfo

WireDtype = str | list[list[str]]


def dtype_to_wire(dtype: np.dtype[Any]) -> WireDtype:
    """A JSON/msgpack-friendly description of a little-endian dtype."""
    if dtype.names is None:
        return str(dtype.newbyteorder("<").str)
    return [[name, str(dtype.fields[name][0].newbyteorder("<").str)] for name in dtype.names]  # type: ignore[index]


# Only plain numeric kinds cross the wire (never objects, strings or void blobs from an untrusted peer).
_WIRE_KINDS = frozenset("biuf")


def dtype_from_wire(value: Any) -> np.dtype[Any]:
    if isinstance(value, str):
        return _dtype_of(value)
    if isinstance(value, list | tuple) and value:
        try:
            key = tuple((name, fmt) for name, fmt in value)
            if all(type(name) is str and type(fmt) is str for name, fmt in key):
                return _dtype_of(key)
        except (TypeError, ValueError):  # not pairs
            pass
    raise ValueError(f"dtype {value!r} is not valid: not a type string or a list of [name, type] pairs")


# Every message carries its arrays' dtypes: the few that exist are built once (a track list of 12
# tracks decoded in 0.21 ms, 0.1 ms of it building the same dtype again). Bounded: the keys come
# from peers.
@functools.lru_cache(maxsize=256)
def _dtype_of(key: str | tuple[tuple[str, str], ...]) -> np.dtype[Any]:
    try:
        dtype = np.dtype(key) if isinstance(key, str) else np.dtype(list(key))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"dtype {key!r} is not valid: {exc}") from None
    fields = [dtype] if dtype.names is None else [dtype.fields[n][0] for n in dtype.names]  # type: ignore[index]
    if any(f.kind not in _WIRE_KINDS for f in fields):
        raise ValueError(f"dtype {key!r} is not a numeric type")
    return dtype


@functools.lru_cache(maxsize=256)
def _wire_form(dtype: np.dtype[Any]) -> tuple[np.dtype[Any], str | tuple[tuple[str, str], ...]]:
    """The little-endian dtype an array travels as and its wire description, as tuples (shared by every
    message: immutable; msgpack packs them as the lists they are read back as). Cached: a structured
    hazard item's 25 fields took 20 µs to describe again for every message."""
    le = dtype_from_wire(dtype_to_wire(dtype))
    wire = dtype_to_wire(le)
    return le, wire if isinstance(wire, str) else tuple((name, fmt) for name, fmt in wire)


def array_to_wire(array: np.ndarray) -> dict[str, Any]:
    le, wire = _wire_form(array.dtype)
    data = np.ascontiguousarray(array, dtype=le)
    # A view, not tobytes(): msgpack copies it once into the payload (a 660 KB cloud: 0.07 ms, not 1.8 ms).
    flat = memoryview(data.reshape(-1)).cast("B") if data.size else b""  # type: ignore[arg-type]
    return {"dtype": wire, "shape": list(array.shape), "data": flat}


def stack_to_wire(stack: np.ndarray) -> list[dict[str, Any]]:
    """``[array_to_wire(a) for a in stack]``: each entry a view into one little-endian copy of the stack
    (a track list's 50 covariances: one conversion, not 50; tested against ``array_to_wire``)."""
    le, dtype = _wire_form(stack.dtype)
    data = np.ascontiguousarray(stack, dtype=le)
    shape = list(stack.shape[1:])
    step = data.itemsize * int(np.prod(shape, dtype=np.int64))
    if not len(data) or not step:
        return [{"dtype": dtype, "shape": list(shape), "data": b""} for _ in range(len(data))]
    flat = memoryview(data.reshape(-1)).cast("B")  # type: ignore[arg-type]
    return [
        {"dtype": dtype, "shape": list(shape), "data": flat[i : i + step]}
        for i in range(0, len(data) * step, step)
    ]


def array_from_wire(value: Any) -> np.ndarray:
    if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
        raise ValueError("an array must be a map with exactly the keys dtype, shape, data")
    dtype = dtype_from_wire(value["dtype"])
    shape = value["shape"]
    data = value["data"]
    if not isinstance(shape, list | tuple) or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise ValueError(f"shape must be a list of non-negative integers, got {shape!r}")
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ValueError(f"data must be bytes, got {type(data).__name__}")
    expected = math.prod(shape) * dtype.itemsize
    if len(data) != expected:
        raise ValueError(
            f"data holds {len(data)} bytes, dtype {dtype} and shape {list(shape)} need {expected}"
        )
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def _summary(array: np.ndarray) -> dict[str, Any]:
    return {"dtype": dtype_to_wire(array.dtype), "shape": list(array.shape), "nbytes": int(array.nbytes)}


def Array(dtype: Any = None, shape: Sequence[int | None] | None = None) -> Any:
    """Annotated ndarray field type with an optional required dtype and shape."""
    want_dtype = None if dtype is None else np.dtype(dtype)
    want_shape = None if shape is None else tuple(shape)

    def validate(value: Any) -> np.ndarray:
        array = value if isinstance(value, np.ndarray) else array_from_wire(value)
        if want_dtype is not None and array.dtype != want_dtype:
            structured = want_dtype.names is not None or array.dtype.names is not None
            if structured and array.dtype.names != want_dtype.names:
                raise ValueError(f"array fields {array.dtype.names} differ from {want_dtype.names}")
            array = array.astype(want_dtype, copy=False)
        if want_shape is not None and (
            array.ndim != len(want_shape)
            or any(w is not None and w != n for w, n in zip(want_shape, array.shape, strict=True))
        ):
            raise ValueError(f"array shape {array.shape} does not match {want_shape}")
        return array

    def serialize(array: np.ndarray, info: SerializationInfo) -> dict[str, Any]:
        return _summary(array) if info.mode == "json" else array_to_wire(array)

    return Annotated[np.ndarray, PlainValidator(validate), PlainSerializer(serialize)]
