"""The wire protocol's schema (see :mod:`vicmpc.common.protocol`): its version and limits, the
fields of every message (:data:`HEADER`, :data:`MESSAGES`), their plain-data :func:`layout`
and the :class:`ProtocolError` a receiver files an invalid sample under."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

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
#: Longest string a str field may hold (characters).
MAX_STRING = 256
#: How an array field travels (see :mod:`vicmpc.common.protocol`).
ARRAYS = "msgpack bin of float64 little-endian row-major, or nested lists of numbers"
#: The dtype of an array field on the wire.
WIRE_FLOAT = np.dtype("<f8")


class ProtocolError(VicmpcError, ValueError):
    """A received sample is invalid; ``reason`` is the counter it is filed under."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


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
