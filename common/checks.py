"""Checking a received payload against :data:`~vicmpc.common.messages.MESSAGES`: its size,
its msgpack map (:func:`unpack`), then its version and every field (:func:`validate_body`).
:func:`vicmpc.common.protocol.decode` is the two in a row."""

from __future__ import annotations

import functools
import math
from typing import Any

import msgpack
import numpy as np

from .messages import (
    HEADER,
    MAX_LIST,
    MAX_PAYLOAD,
    MAX_STRING,
    MESSAGES,
    SCHEMA,
    WIRE_FLOAT,
    Field,
    ProtocolError,
)


def _check_field(name: str, spec: Field, value: Any, dims: dict[str, int]) -> Any:
    if value is None:
        if spec.optional:
            return None
        raise ProtocolError("missing", f"field {name!r} is nil")
    if spec.kind == "float":
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ProtocolError("type", f"{name} must be a number")
        if not np.isfinite(value):
            raise ProtocolError("non_finite", f"{name} is {value}")
        return float(value)
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ProtocolError("type", f"{name} must be an integer")
        return int(value)
    if spec.kind == "str":
        if not isinstance(value, str) or len(value) > MAX_STRING:
            raise ProtocolError("type", f"{name} must be a string of at most {MAX_STRING} "
                                        "characters")
        return value
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise ProtocolError("type", f"{name} must be a boolean")
        return value
    if spec.kind == "map":
        if not isinstance(value, dict):
            raise ProtocolError("type", f"{name} must be a map")
        return value
    if spec.kind == "list":
        if not isinstance(value, list) or len(value) > MAX_LIST:
            raise ProtocolError("type", f"{name} must be a list of at most {MAX_LIST} items")
        return value
    arr = _array(name, spec, value, dims)
    check_values(name, spec, arr)
    return arr


def check_values(name: str, spec: Field, arr: np.ndarray) -> None:
    """Raise unless the values of array field ``name`` are what ``spec`` asks: finite (NaN
    where allowed), positive, symmetric positive definite. ``arr`` is the field (its shape)
    or a stack of it (…, its shape), checked at once."""
    if np.isinf(arr).any() if spec.nan_ok else not np.isfinite(arr).all():
        raise ProtocolError("non_finite", f"{name} has non-finite entries")
    if spec.positive and not (arr > 0).all():
        raise ProtocolError("invalid", f"{name} must be positive")
    if spec.spd:
        transposed = arr.swapaxes(-1, -2)
        if not (np.abs(arr - transposed) <= 1e-12 + 1e-9 * np.abs(transposed)).all():
            raise ProtocolError("not_spd", f"{name} is not symmetric")
        try:
            np.linalg.cholesky(arr)
        except np.linalg.LinAlgError:
            raise ProtocolError("not_spd", f"{name} is not positive definite") from None


def _array(name: str, spec: Field, value: Any, dims: dict[str, int]) -> np.ndarray:
    """An array field of the expected shape, from bin (float64 LE) or nested lists."""
    try:
        expected = tuple(dims[d] if isinstance(d, str) else d for d in spec.shape)
    except KeyError as exc:
        raise ProtocolError("missing", f"{name}: dimension {exc} unknown") from None
    if isinstance(value, bytes):
        count = math.prod(expected)
        if len(value) != 8 * count:
            raise ProtocolError("shape", f"{name} has {len(value)} bytes, expected "
                                         f"{8 * count} (float64 of shape {expected})")
        return np.frombuffer(value, dtype=WIRE_FLOAT).reshape(expected)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProtocolError("type", f"{name} is not a numeric array") from exc
    if arr.shape != expected:
        raise ProtocolError("shape", f"{name} has shape {arr.shape}, expected {expected}")
    return arr


def unpack(payload: bytes) -> dict[str, Any]:
    """The raw msgpack map of a payload, bounded in size (first half of
    :func:`~vicmpc.common.protocol.decode`)."""
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError("too_large", f"{len(payload)} bytes > {MAX_PAYLOAD}")
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for malformed input
        raise ProtocolError("malformed", f"not a msgpack map ({type(exc).__name__})") from None
    if not isinstance(body, dict):
        raise ProtocolError("malformed", "payload is not a msgpack map")
    return body


def validate_body(kind: str, body: dict[str, Any], dims: dict[str, int] | None = None):
    """Validate an unpacked map of ``kind`` (second half of
    :func:`~vicmpc.common.protocol.decode`)."""
    if body.get("schema") != SCHEMA:
        raise ProtocolError("schema", f"schema {body.get('schema')!r}, this build speaks {SCHEMA}")
    spec = MESSAGES[kind]
    unknown = set(body) - set(spec) - set(HEADER)
    if unknown:
        raise ProtocolError("invalid", f"unknown fields {sorted(unknown)}")
    dims = dict(dims or {})
    for d in ("m", "n", "N"):
        if d in spec and spec[d].kind == "int" and d in body:
            value = body[d]
            if not isinstance(value, int) or isinstance(value, bool) or not 0 < value <= 1000:
                raise ProtocolError("invalid", f"{d} must be an integer in 1..1000")
            if d in dims and dims[d] != value:
                raise ProtocolError("shape", f"{d} = {value}, expected {dims[d]}")
            dims[d] = value
    out: dict[str, Any] = {}
    finite: list[tuple[str, np.ndarray]] = []  # bin arrays whose finiteness is checked at once
    sizes = (dims.get("m"), dims.get("n"), dims.get("N"))
    for name, f in _FIELDS[kind]:
        value = body.get(name)
        if value is None:
            if name not in body and not f.optional:
                raise ProtocolError("missing", f"field {name!r} is missing")
            out[name] = _check_field(name, f, value, dims) if name in body else None
        elif f.kind == "array" and type(value) is bytes and not f.nan_ok and not f.spd:
            shape = _resolved(f.shape, sizes)
            if shape is None or len(value) != 8 * math.prod(shape):
                arr = _array(name, f, value, dims)  # raises, saying what is wrong
            else:
                arr = np.frombuffer(value, dtype=WIRE_FLOAT).reshape(shape)
            finite.append((name, arr))
            if f.positive and not (arr > 0).all():
                raise ProtocolError("invalid", f"{name} must be positive")
            out[name] = arr
        else:
            out[name] = _check_field(name, f, value, dims)
    if finite and not np.isfinite(np.concatenate([a.ravel() for _, a in finite])).all():
        bad = next(name for name, a in finite if not np.isfinite(a).all())
        raise ProtocolError("non_finite", f"{bad} has non-finite entries")
    return out


@functools.lru_cache(maxsize=256)
def _resolved(shape: tuple, sizes: tuple) -> tuple[int, ...] | None:
    """A field's shape with m, n, N = ``sizes`` put in; None if one of them is unknown."""
    names = dict(zip(("m", "n", "N"), sizes, strict=True))
    out = tuple(names.get(d) if isinstance(d, str) else d for d in shape)
    return None if None in out else out


#: Each message's fields, header first, in the order they are checked.
_FIELDS = {kind: tuple({**HEADER, **spec}.items()) for kind, spec in MESSAGES.items()}
