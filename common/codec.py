"""The wire format of every message: a small JSON header followed by raw array bytes.

Layout of one sample::

    b"HRC1" | u32 little-endian header length | header (UTF-8 JSON, space-padded) | arrays

The header names the message type, carries the scalar fields, and describes each array
(name, dtype, shape, units). Arrays follow in the order of the header, each starting on an
8-byte boundary, little-endian. Decoding checks the magic, lengths, message type, dtypes and
byte counts before building the model, whose validators check shapes and finiteness once;
it raises one typed error, `CodecError`, for every kind of bad input.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from pydantic import ValidationError
from pydantic_core import core_schema

if TYPE_CHECKING:
    from common.messages import Message

MAGIC = b"HRC1"
_PREFIX = struct.Struct("<4sI")
_ALIGN = 8
MAX_HEADER_BYTES = 1 << 20

M = TypeVar("M", bound="Message")


class CodecError(ValueError):
    """A sample that cannot be encoded or decoded as the expected message."""


@dataclass(frozen=True)
class ArraySpec:
    """What an array field of a message must look like.

    `shape` holds one entry per dimension: an int fixes it, None leaves it free. Used as
    `Annotated[np.ndarray, ArraySpec(...)]` in the message models.
    """

    dtype: str
    shape: tuple[int | None, ...]
    units: str = ""
    finite: bool = True

    @cached_property
    def numpy_dtype(self) -> np.dtype:
        return np.dtype(self.dtype).newbyteorder("<")

    def check(self, array: np.ndarray) -> None:
        if array.ndim != len(self.shape):
            raise CodecError(f"expected {len(self.shape)} dimensions, got shape {array.shape}")
        for size, want in zip(array.shape, self.shape, strict=True):
            if want is not None and size != want:
                raise CodecError(f"expected shape {self.shape}, got {array.shape}")
        if self.finite and array.dtype.kind == "f" and not np.isfinite(array).all():
            raise CodecError("array holds NaN or infinite values")

    def coerce(self, value: Any) -> np.ndarray:
        """Validator used when a message is built in code: safe casts only, then read-only."""
        array = np.asarray(value)
        target = self.numpy_dtype
        if array.dtype != target:
            if not np.can_cast(array.dtype, target, casting="same_kind"):
                raise ValueError(f"cannot cast {array.dtype} to {target}")
            array = array.astype(target)
        try:
            self.check(array)
        except CodecError as exc:
            raise ValueError(str(exc)) from None
        if array.flags.writeable:
            # A message is immutable: never share a buffer its builder can still write.
            array = array.copy()
            array.flags.writeable = False
        return array

    def __get_pydantic_core_schema__(self, source: Any, handler: Any) -> core_schema.CoreSchema:
        return core_schema.no_info_plain_validator_function(
            self.coerce,
            serialization=core_schema.plain_serializer_function_ser_schema(lambda a: a.tolist()),
        )


def array_fields(model: type[Message]) -> dict[str, ArraySpec]:
    """The array fields of a message model and their specs."""
    specs = {}
    for name, info in model.model_fields.items():
        for meta in info.metadata:
            if isinstance(meta, ArraySpec):
                specs[name] = meta
    return specs


def encode(message: Message) -> bytes:
    specs = array_fields(type(message))
    scalars = message.model_dump(mode="json", exclude=set(specs))
    arrays = [
        np.ascontiguousarray(getattr(message, n), dtype=s.numpy_dtype) for n, s in specs.items()
    ]
    descriptors = [
        {"n": name, "d": spec.numpy_dtype.str, "s": list(a.shape), "u": spec.units}
        for (name, spec), a in zip(specs.items(), arrays, strict=True)
    ]
    header = json.dumps(
        {"m": type(message).__name__, "v": scalars, "a": descriptors}, separators=(",", ":")
    ).encode()
    header += b" " * (-(_PREFIX.size + len(header)) % _ALIGN)
    parts = [_PREFIX.pack(MAGIC, len(header)), header]
    for array in arrays:
        raw = array.tobytes()
        parts.append(raw)
        parts.append(b"\0" * (-len(raw) % _ALIGN))
    return b"".join(parts)


def decode(model: type[M], payload: bytes | bytearray | memoryview) -> M:
    """Decode a sample as `model`, or raise CodecError saying what is wrong with it."""
    data = memoryview(payload).cast("B")
    header = _read_header(data)
    if header.get("m") != model.__name__:
        raise CodecError(f"expected a {model.__name__}, got {header.get('m')!r}")
    scalars = header.get("v")
    descriptors = header.get("a")
    if not isinstance(scalars, dict) or not isinstance(descriptors, list):
        raise CodecError("header lacks its fields or array list")
    arrays = _read_arrays(model, data, _PREFIX.size + _header_length(data), descriptors)
    if set(arrays) & set(scalars):
        raise CodecError("a field is both a scalar and an array")
    if scalars.get("schema_version") != model.SCHEMA_VERSION:
        raise CodecError(
            f"{model.__name__} schema version {scalars.get('schema_version')!r}, "
            f"this build reads {model.SCHEMA_VERSION}"
        )
    try:
        return model.model_validate({**scalars, **arrays})
    except ValidationError as exc:
        raise CodecError(f"invalid {model.__name__}: {_first_error(exc)}") from None
    except (TypeError, ValueError, RecursionError) as exc:
        raise CodecError(f"invalid {model.__name__}: {exc}") from None


def _header_length(data: memoryview) -> int:
    if len(data) < _PREFIX.size:
        raise CodecError(f"sample of {len(data)} bytes is shorter than the prefix")
    magic, length = _PREFIX.unpack_from(data)
    if magic != MAGIC:
        raise CodecError(f"bad magic {bytes(magic)!r}")
    if length > MAX_HEADER_BYTES or _PREFIX.size + length > len(data):
        raise CodecError(f"header length {length} does not fit a {len(data)}-byte sample")
    return length


def _read_header(data: memoryview) -> dict[str, Any]:
    length = _header_length(data)
    raw = bytes(data[_PREFIX.size : _PREFIX.size + length])
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise CodecError(f"header is not JSON: {exc}") from None
    if not isinstance(header, dict):
        raise CodecError("header is not a JSON object")
    return header


def _read_arrays(
    model: type[Message], data: memoryview, offset: int, descriptors: list[Any]
) -> dict[str, np.ndarray]:
    specs = array_fields(model)
    names = [d.get("n") if isinstance(d, dict) else None for d in descriptors]
    if sorted(map(str, names)) != sorted(specs) or len(set(names)) != len(names):
        raise CodecError(f"arrays {names} do not match {model.__name__}'s {sorted(specs)}")
    arrays = {}
    for descriptor, name in zip(descriptors, names, strict=True):
        spec = specs[name]
        shape = _shape(descriptor.get("s"), name)
        if descriptor.get("d") != spec.numpy_dtype.str:
            raise CodecError(f"{name}: dtype {descriptor.get('d')!r}, expected {spec.dtype}")
        count = math.prod(shape)  # Python ints: a forged shape must not overflow
        nbytes = count * spec.numpy_dtype.itemsize
        if offset + nbytes > len(data):
            raise CodecError(f"{name}: {nbytes} bytes announced, sample too short")
        array = np.frombuffer(data, dtype=spec.numpy_dtype, count=count, offset=offset)
        # Shape and finiteness are checked once, by the model's validator (`coerce`).
        arrays[name] = array.reshape(shape)
        offset += nbytes + (-nbytes % _ALIGN)
    if offset != len(data):
        raise CodecError(f"sample is {len(data)} bytes, its header accounts for {offset}")
    return arrays


def _shape(value: Any, name: str) -> tuple[int, ...]:
    if not isinstance(value, list) or not all(
        isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 1 << 31 for s in value
    ):
        raise CodecError(f"{name}: bad shape {value!r}")
    if len(value) > 8:
        raise CodecError(f"{name}: too many dimensions")
    return tuple(value)


def _first_error(exc: ValidationError) -> str:
    error = exc.errors()[0]
    where = ".".join(str(p) for p in error.get("loc", ()))
    return f"{where}: {error.get('msg')}"
