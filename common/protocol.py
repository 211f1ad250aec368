"""The wire protocol between the loop, the MPC and the supervisor: keys, messages, validation.

Pure encode/decode (msgpack maps); zenoh stays in ``services/``. A third party talks to the
system with plain zenoh and msgpack:

Keys (``<robot>`` defaults to ``fr3``)::

    vicmpc/<robot>/state            loop → all       1 kHz (or decimated) state samples
    vicmpc/<robot>/gains            MPC → loop       plans v_0..v_{N−1}, ξ_0..ξ_{N−1}
    vicmpc/<robot>/kref             supervisor → loop        a K_ref schedule from a start time
    vicmpc/<robot>/wrench           supervisor → emulator    an external wrench for a while
    vicmpc/<robot>/status/<service> periodic counters and timings (msgpack map)
    vicmpc/<robot>/alive/<service>  liveliness tokens
    vicmpc/<robot>/cmd/<verb>       queryables: start, stop, reset, strategy, config, recover
    vicmpc/<robot>/cmd/settings     loop → MPC (read-only query): the MPC settings and the
                                    active K_ref schedules, versioned (``settings`` below)

Every payload is a msgpack map with ``schema`` (:data:`SCHEMA`), ``seq`` (per sender, strictly
increasing), ``t`` (the loop clock in [s], or the sender's best estimate of it) and
``sender``. Arrays travel as msgpack ``bin``: float64, little-endian, row-major, of the
field's shape (one copy, no per-element conversion at 1 kHz); nested lists of numbers (a
vector, or a matrix as rows) are accepted too, for senders without numpy. :func:`decode` validates a
received payload against :data:`MESSAGES` (size, version, fields, types, shapes, finiteness,
SPD where required) and raises :class:`ProtocolError` with a short ``reason`` that receivers
count; :class:`SequenceGuard` rejects replayed or reordered samples per sender. The layout is
pinned by ``tests/data/protocol_golden.json``.

K_ref has one owner, the loop: every ``state`` sample carries ``kref_version``, the version of
the loop's schedule store, and the ``settings`` reply of ``cmd/settings`` (its header's
``sender`` is the loop's) carries that version with the schedules and the MPC settings, so an
MPC holding (sender, version) knows whether what it solves for is the loop's.

The schema (:data:`MESSAGES`, :func:`layout`) is :mod:`vicmpc.common.messages`, a receiver's
checks (:func:`unpack`, :func:`validate_body`) are :mod:`vicmpc.common.checks`; this module
names them all, with the sender's :func:`encode`, :func:`decode` and :class:`SequenceGuard`.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from .checks import unpack, validate_body
from .messages import (
    ARRAYS,
    COMMANDS,
    DEFAULT_ROBOT,
    HEADER,
    MAX_LIST,
    MAX_PAYLOAD,
    MESSAGES,
    PREFIX,
    READ_ONLY,
    SCHEMA,
    VERBS,
    WIRE_FLOAT,
    Field,
    ProtocolError,
    layout,
)

__all__ = ["ARRAYS", "COMMANDS", "DEFAULT_ROBOT", "HEADER", "MAX_LIST", "MAX_PAYLOAD",
           "MESSAGES", "PREFIX", "READ_ONLY", "SCHEMA", "VERBS", "Encoder", "Field",
           "ProtocolError", "SequenceGuard", "check_schedule", "decode", "decode_kref", "encode",
           "key", "layout", "unpack", "validate_body"]

_SCALARS = (str, bool, int, float, type(None))
#: Types the packer takes as they are (a float64 scalar packs as a float).
_PACKED_AS_IS = frozenset((*_SCALARS, np.float64))


def key(robot: str, name: str) -> str:
    """The key expression ``vicmpc/<robot>/<name>``."""
    return f"{PREFIX}/{robot}/{name}"


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


class Encoder:
    """Packs payloads as :func:`encode` does, byte for byte, keeping one msgpack packer for its
    calls (a sender at 1 kHz keeps one; one per thread: it is not shared).

    A payload is the msgpack map header, then each key and value in order: the schema's keys
    are packed once, an array is its bin header and its own memory (no copy where it is
    C-ordered float64), a scalar goes through the packer.
    """

    def __init__(self):
        self._packer = msgpack.Packer(use_bin_type=True)

    def encode(self, kind: str, seq: int, t: float, sender: str, *groups: dict[str, Any]) -> bytes:
        """A payload of ``kind`` with the header filled in and the fields of ``groups`` in
        order (no validation)."""
        if kind not in MESSAGES:
            raise ProtocolError("kind", f"unknown message kind {kind!r}")
        packer = self._packer
        pack = packer.pack
        parts = [packer.pack_map_header(4 + sum(map(len, groups))), _HEAD, pack(int(seq)),
                 _T_KEY, pack(float(t)), _SENDER_KEY, pack(sender)]
        append = parts.append
        for fields in groups:
            if any(map(fields.__contains__, HEADER)):
                raise ProtocolError("kind", f"{sorted(set(HEADER) & set(fields))} are the "
                                    "header's, set by encode, not fields")
            for name, value in fields.items():  # this runs for every 1 kHz state sample
                try:
                    key = _KEYS[name]
                except KeyError:  # not a field of the schema
                    key = pack(name)
                append(key)
                of = type(value)
                if of is np.ndarray:  # row-major bytes whatever the strides
                    if value.dtype is not WIRE_FLOAT or not value.flags.c_contiguous:
                        value = np.ascontiguousarray(value, dtype=WIRE_FLOAT)
                    try:
                        header = _BIN_HEADERS[value.nbytes]
                    except KeyError:  # above 4 KiB
                        header = bin_header(value.nbytes)
                    append(header)
                    append(value)
                elif of in _PACKED_AS_IS:
                    append(pack(value))
                else:
                    append(pack(_plain(value)))
        return b"".join(parts)


def bin_header(size: int) -> bytes:
    """msgpack's bin 8, 16 or 32 header of a ``size``-byte value."""
    if size < 0x100:
        return b"\xc4" + size.to_bytes(1, "big")
    if size < 0x10000:
        return b"\xc5" + size.to_bytes(2, "big")
    return b"\xc6" + size.to_bytes(4, "big")


#: the schema's keys packed
_KEYS = {name: msgpack.packb(name) for name in
         set(HEADER).union(*(set(fields) for fields in MESSAGES.values()))}
_HEAD = _KEYS["schema"] + msgpack.packb(SCHEMA) + _KEYS["seq"]
_T_KEY, _SENDER_KEY = _KEYS["t"], _KEYS["sender"]
#: bin headers by size, those up to 4 KiB made once (every array of a state sample)
_BIN_HEADERS = {size: bin_header(size) for size in range(0, 4096 + 1, 8)}


def encode(kind: str, *, seq: int, t: float, sender: str, **fields: Any) -> bytes:
    """A msgpack payload of ``kind`` with the header filled in (no validation)."""
    return Encoder().encode(kind, seq, t, sender, fields)


def decode(kind: str, payload: bytes, dims: dict[str, int] | None = None) -> dict[str, Any]:
    """Validate and decode a received payload of ``kind``.

    Args:
        kind: one of :data:`MESSAGES`.
        payload: the raw bytes.
        dims: expected dimensions (``m``, ``n``; ``N`` is taken from the message when absent).

    Raises:
        ProtocolError: with ``reason`` in too_large, malformed, schema, missing, type, shape,
            non_finite, not_spd, invalid.
    """
    return validate_body(kind, unpack(payload), dims)


def decode_kref(payload: bytes, m: int, guard: SequenceGuard):
    """A validated ``kref`` sample: (start time [s], schedule).

    The schedule gets :func:`check_schedule`'s bounded check: the sender validates the whole
    span before sending, and the loop drops a schedule that turns out not to be SPD later.

    Raises:
        ProtocolError: the reasons of :func:`decode`, ``replay``, or ``schedule``.
    """
    from .errors import ScheduleError
    from .schedules import from_dict

    msg = decode("kref", payload)
    guard.check(msg)
    try:
        schedule = from_dict(msg["schedule"], m=m)
    except (ScheduleError, ValueError) as exc:
        raise ProtocolError("schedule", str(exc)) from None
    check_schedule(schedule)
    return msg["start"], schedule


def check_schedule(schedule) -> None:
    """Raise unless ``schedule`` is finite, symmetric and SPD at 16 instants over its first
    second (bounded work, for whoever receives one).

    Raises:
        ProtocolError: ``schedule``, with the schedule's own message.
    """
    from .errors import ScheduleError
    from .schedule_validation import validate

    try:
        validate(schedule, 0.0, 1.0, min_samples=16, max_samples=16)
    except (ScheduleError, ValueError) as exc:
        raise ProtocolError("schedule", str(exc)) from None


#: Most senders a :class:`SequenceGuard` remembers.
MAX_SENDERS = 256


@dataclass
class SequenceGuard:
    """Rejects replayed or reordered samples: seq must increase strictly per sender.

    Remembers the ``capacity`` (:data:`MAX_SENDERS`) most recently seen senders, so forged
    sender names cannot grow it without bound: a sender is forgotten once that many others
    were heard after it, and only then could its old samples pass again.
    """

    last: OrderedDict[str, int] = field(default_factory=OrderedDict)
    capacity: int = MAX_SENDERS

    def check(self, message: dict[str, Any]) -> None:
        sender, seq = message["sender"], message["seq"]
        previous = self.last.get(sender)
        if previous is not None and seq <= previous:
            raise ProtocolError("replay", f"seq {seq} from {sender!r} after {previous}")
        self.last[sender] = seq
        self.last.move_to_end(sender)
        if len(self.last) > self.capacity:
            self.last.popitem(last=False)
