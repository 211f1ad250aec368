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
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from .errors import VicmpcError

SCHEMA = 3
#: Largest payload a receiver decodes, in bytes; larger ones are rejected unread.
MAX_PAYLOAD = 256 * 1024
PREFIX = "vicmpc"
DEFAULT_ROBOT = "fr3"
#: Verbs that act on the services; their replies are ``{"ok", "message", ...}`` maps.
COMMANDS = ("start", "stop", "reset", "strategy", "config", "recover")
#: Verbs that only read: the reply is the message of the same name in :data:`MESSAGES`.
READ_ONLY = ("settings",)
VERBS = COMMANDS + READ_ONLY
#: Most items a ``list`` field may hold.
MAX_LIST = 64
#: How an array field travels (see the module docstring).
ARRAYS = "msgpack bin of float64 little-endian row-major, or nested lists of numbers"
_WIRE_FLOAT = np.dtype("<f8")
_SCALARS = (str, bool, int, float, type(None))


class ProtocolError(VicmpcError, ValueError):
    """A received sample is invalid; ``reason`` is the counter it is filed under."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def key(robot: str, name: str) -> str:
    """The key expression ``vicmpc/<robot>/<name>``."""
    return f"{PREFIX}/{robot}/{name}"


@dataclass(frozen=True)
class Field:
    """One field of a message.

    Attributes:
        kind: ``float``, ``int``, ``str``, ``bool``, ``array``, ``map`` or ``list`` (at most
            :data:`MAX_LIST` items).
        shape: for arrays, dimension names (``m``, ``n``, ``N``) or numbers.
        spd: the (square) array must be symmetric positive definite.
        positive: every entry must be > 0.
        optional: may be absent (or nil).
        nan_ok: NaN entries allowed (infinities never are).
    """

    kind: str
    shape: tuple = ()
    spd: bool = False
    positive: bool = False
    optional: bool = False
    nan_ok: bool = False


HEADER = {"schema": Field("int"), "seq": Field("int"), "t": Field("float"),
          "sender": Field("str")}

MESSAGES: dict[str, dict[str, Field]] = {
    "state": {
        "m": Field("int"), "n": Field("int"),
        "q": Field("array", ("n",)), "qd": Field("array", ("n",)),
        "x_err": Field("array", ("m",)), "xd_err": Field("array", ("m",)),
        "Lambda": Field("array", ("m", "m"), spd=True),
        "F_ext_hat": Field("array", ("m",)),
        "K_d": Field("array", ("m", "m")), "D_d": Field("array", ("m", "m")),
        "K_ref": Field("array", ("m", "m")),
        "H": Field("array", ("m", "m")),
        "v": Field("array", ("m",), nan_ok=True), "xi": Field("array", ("m",), nan_ok=True),
        "v_ref": Field("array", ("m",)),
        "tau": Field("array", ("n",)),
        "ee_position": Field("array", (3,)),
        "gain_source": Field("str"), "watchdog": Field("str"), "strategy": Field("str"),
        "solve": Field("bool"),
        "kref_count": Field("int"),
        "F_ext": Field("array", ("m",), optional=True),
        "wrench": Field("array", (6,), optional=True),
        "plant": Field("str"), "fault": Field("str"),
        # the passivity monitor (vicmpc.common.passivity.PASSIVITY_FIELDS), [J] and [W];
        # absent from the loop's solve requests
        "storage": Field("float", optional=True),
        "dissipation_power": Field("float", optional=True),
        "port_power": Field("float", optional=True),
        "stiffness_power": Field("float", optional=True),
        "dissipated_energy": Field("float", optional=True),
        "port_energy": Field("float", optional=True),
        "stiffness_energy": Field("float", optional=True),
        "stiffness_energy_injected": Field("float", optional=True),
        "switch_energy": Field("float", optional=True),
        "kref_version": Field("int"),
        "safety": Field("str", optional=True),
    },
    "gains": {
        "t0": Field("float"), "dt": Field("float"), "N": Field("int"), "m": Field("int"),
        "v": Field("array", ("N", "m"), positive=True), "xi": Field("array", ("N", "m")),
        "found": Field("bool"), "status": Field("str"), "solver": Field("str"),
        "wall_s": Field("float"), "iterations": Field("int"), "cost": Field("float"),
        "state_seq": Field("int"),
    },
    "kref": {
        "start": Field("float"),
        "schedule": Field("map"),
    },
    "wrench": {
        "wrench": Field("array", (6,)), "frame": Field("str"),
        "start": Field("float"), "duration": Field("float"),
    },
    "status": {
        "service": Field("str"),
        "data": Field("map"),
    },
    # the loop's reply to cmd/settings: what an MPC builds eq. 12-13 from (common/mpc.py
    # MpcSettings, common/ocp.py OcpBounds) and the schedule store at ``version``
    # (common/kref.py: [{start, id, schedule}] in the order they take over)
    "settings": {
        "version": Field("int"), "scenario": Field("str"), "m": Field("int"), "N": Field("int"),
        "T": Field("float"), "period": Field("float"),
        "w": Field("array", ("m",)), "eta": Field("float"), "xi_ref": Field("array", ("m",)),
        "eps": Field("array", (2, "m")), "bounds": Field("map"),
        "cold_after_failures": Field("int"),
        "schedules": Field("list"),
    },
}


def layout() -> dict[str, Any]:
    """The wire layout as plain data (what the golden file pins)."""
    def describe(fields: dict[str, Field]) -> dict[str, Any]:
        return {name: {k: (list(v) if isinstance(v, tuple) else v)
                       for k, v in f.__dict__.items() if v not in ((), False)}
                for name, f in fields.items()}

    return {
        "schema": SCHEMA,
        "keys": {"state": "vicmpc/<robot>/state", "gains": "vicmpc/<robot>/gains",
                 "kref": "vicmpc/<robot>/kref", "wrench": "vicmpc/<robot>/wrench",
                 "status": "vicmpc/<robot>/status/<service>",
                 "alive": "vicmpc/<robot>/alive/<service>",
                 "cmd": "vicmpc/<robot>/cmd/<verb>"},
        "verbs": list(VERBS),
        "arrays": ARRAYS,
        "header": describe(HEADER),
        "messages": {kind: describe(fields) for kind, fields in MESSAGES.items()},
    }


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


def encode(kind: str, *, seq: int, t: float, sender: str, **fields: Any) -> bytes:
    """A msgpack payload of ``kind`` with the header filled in (no validation)."""
    if kind not in MESSAGES:
        raise ProtocolError("kind", f"unknown message kind {kind!r}")
    body = {"schema": SCHEMA, "seq": int(seq), "t": float(t), "sender": sender}
    for name, value in fields.items():  # arrays first: this runs for every 1 kHz state sample
        kind = type(value)
        if kind is np.ndarray:  # tobytes() is row-major whatever the strides
            body[name] = (value if value.dtype == _WIRE_FLOAT
                          else value.astype(_WIRE_FLOAT)).tobytes()
        elif kind in _SCALARS or kind is np.float64:  # a float64 scalar packs as a float
            body[name] = value
        else:
            body[name] = _plain(value)
    return msgpack.packb(body, use_bin_type=True)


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
        if not isinstance(value, str) or len(value) > 256:
            raise ProtocolError("type", f"{name} must be a string of at most 256 characters")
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
    if np.isinf(arr).any() if spec.nan_ok else not np.isfinite(arr).all():
        raise ProtocolError("non_finite", f"{name} has non-finite entries")
    if spec.positive and not (arr > 0).all():
        raise ProtocolError("invalid", f"{name} must be positive")
    if spec.spd:
        if not (np.abs(arr - arr.T) <= 1e-12 + 1e-9 * np.abs(arr.T)).all():
            raise ProtocolError("not_spd", f"{name} is not symmetric")
        try:
            np.linalg.cholesky(arr)
        except np.linalg.LinAlgError:
            raise ProtocolError("not_spd", f"{name} is not positive definite") from None
    return arr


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
        return np.frombuffer(value, dtype=_WIRE_FLOAT).reshape(expected)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProtocolError("type", f"{name} is not a numeric array") from exc
    if arr.shape != expected:
        raise ProtocolError("shape", f"{name} has shape {arr.shape}, expected {expected}")
    return arr


def unpack(payload: bytes) -> dict[str, Any]:
    """The raw msgpack map of a payload, bounded in size (first half of :func:`decode`)."""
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
    """Validate an unpacked map of ``kind`` (second half of :func:`decode`)."""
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
                arr = np.frombuffer(value, dtype=_WIRE_FLOAT).reshape(shape)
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
    from .schedules import ScheduleError, from_dict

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
    from .schedules import ScheduleError, validate

    try:
        validate(schedule, 0.0, 1.0, min_samples=16, max_samples=16)
    except (ScheduleError, ValueError) as exc:
        raise ProtocolError("schedule", str(exc)) from None


@dataclass
class SequenceGuard:
    """Rejects replayed or reordered samples: seq must increase strictly per sender."""

    last: dict[str, int] = field(default_factory=dict)

    def check(self, message: dict[str, Any]) -> None:
        sender, seq = message["sender"], message["seq"]
        previous = self.last.get(sender)
        if previous is not None and seq <= previous:
            raise ProtocolError("replay", f"seq {seq} from {sender!r} after {previous}")
        self.last[sender] = seq
