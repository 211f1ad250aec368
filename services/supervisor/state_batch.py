"""State samples validated in batches, as :func:`vicmpc.common.protocol.decode` validates one.

The recorder reads every state sample the loop publishes: under the sim clock several
thousand a second, each of ~40 fields. :func:`~vicmpc.common.checks.validate_body` checks a
sample field by field in Python (~60 µs); :class:`StateBatch` checks a batch of unpacked
samples at once. Samples that share a *layout* — the same field names in the same order, with
values of the same types — with an exemplar that ``validate_body`` accepted are checked
together, one vectorised check per field over the batch: the schema, m and n, every array's
size, finiteness (NaN only where the schema allows it), symmetry and a Cholesky factor where
SPD is required, positivity, string lengths. These are ``validate_body``'s checks on the
values, no weaker; field names, presence and types are those of the exemplar. A batch failing
any of them, and a sample of a layout that is not checked so (nested lists for arrays, an
integer for a float, a map), is decoded one by one by ``validate_body``, so that every
rejection is counted under the reason it always had.
"""

from __future__ import annotations

import collections
import math
from typing import Any

import numpy as np

from vicmpc.common import protocol as P
from vicmpc.common.checks import check_values
from vicmpc.common.messages import HEADER, MAX_STRING, MESSAGES, SCHEMA, WIRE_FLOAT, Field

_SPEC: dict[str, Field] = {**HEADER, **MESSAGES["state"]}
#: The value types checked in batches, per field kind (NoneType: an optional field's nil).
_BATCHED = {"float": (float,), "int": (int,), "str": (str,), "bool": (bool,),
            "array": (bytes,)}
#: Most layouts remembered: samples of others are checked one by one (forged layouts cannot
#: grow what is kept).
MAX_LAYOUTS = 16


class Layout:
    """What a batch of samples sharing one exemplar's layout is checked for.

    Args:
        body: the exemplar, unpacked; ``validate_body`` accepted it.
    """

    def __init__(self, body: dict[str, Any]):
        self.m, self.n = body["m"], body["n"]
        self.batched = True
        self.arrays: list[tuple[int, str, Field, tuple[int, ...]]] = []
        self.floats: list[int] = []
        self.strings: list[int] = []
        self.schema = -1
        for index, (name, value) in enumerate(body.items()):
            spec = _SPEC[name]
            if value is None:
                continue  # optional (the exemplar passed): nil in every sample of the layout
            if type(value) not in _BATCHED.get(spec.kind, ()):
                self.batched = False
            elif spec.kind == "array":
                self.arrays.append((index, name, spec, self._shape(spec)))
            elif spec.kind == "float":
                self.floats.append(index)
            elif spec.kind == "str":
                self.strings.append(index)
            if name == "schema":
                self.schema = index
        self.m_index = list(body).index("m")
        self.n_index = list(body).index("n")

    def _shape(self, spec: Field) -> tuple[int, ...]:
        sizes = {"m": self.m, "n": self.n}
        return tuple(sizes[d] if isinstance(d, str) else d for d in spec.shape)

    def accepts(self, bodies: list[dict[str, Any]]) -> bool:
        """Whether every sample of ``bodies`` (all of this layout) passes the checks."""
        columns = list(zip(*(body.values() for body in bodies), strict=True))
        count = len(bodies)
        if (columns[self.schema].count(SCHEMA) != count
                or columns[self.m_index].count(self.m) != count
                or columns[self.n_index].count(self.n) != count):
            return False
        if any(max(map(len, columns[i])) > MAX_STRING for i in self.strings):
            return False
        if self.floats and not np.isfinite(
                np.array([columns[i] for i in self.floats], dtype=float)).all():
            return False
        return all(self._array_ok(columns[index], spec, shape)
                   for index, _, spec, shape in self.arrays)

    @staticmethod
    def _array_ok(column: tuple[bytes, ...], spec: Field, shape: tuple[int, ...]) -> bool:
        size = 8 * math.prod(shape)
        if min(map(len, column)) != size or max(map(len, column)) != size:
            return False
        arr = np.frombuffer(b"".join(column), dtype=WIRE_FLOAT).reshape(len(column), *shape)
        try:
            check_values(spec.kind, spec, arr)  # validate_body's own value checks, stacked
        except P.ProtocolError:
            return False
        return True


class StateBatch:
    """Validates unpacked state samples in batches; counts rejections by reason."""

    def __init__(self):
        self.layouts: dict[tuple, Layout | None] = {}  # None: checked one by one
        self.rejections: collections.Counter = collections.Counter()

    def check(self, payloads: list[bytes]) -> list[dict[str, Any]]:
        """The valid samples of ``payloads``, in order: unpacked maps whose arrays are still
        bytes (batched) or as ``validate_body`` returns them; the others are counted."""
        bodies: list[dict[str, Any] | None] = []
        groups: dict[tuple, list[int]] = collections.defaultdict(list)
        for payload in payloads:
            try:
                body = P.unpack(payload)
            except P.ProtocolError as exc:
                self.rejections[exc.reason] += 1
                continue
            groups[(tuple(body), tuple(map(type, body.values())))].append(len(bodies))
            bodies.append(body)
        for signature, members in groups.items():
            layout = self._layout(signature, bodies[members[0]])
            if layout is None or not layout.accepts([bodies[i] for i in members]):
                for i in members:
                    bodies[i] = self._one(bodies[i])
        return [body for body in bodies if body is not None]

    def _layout(self, signature: tuple, exemplar: dict[str, Any]) -> Layout | None:
        """The layout of ``signature``, made from an exemplar ``validate_body`` accepts
        (None while none did, or when the layout is not checked in batches)."""
        if signature in self.layouts:
            return self.layouts[signature]
        if len(self.layouts) >= MAX_LAYOUTS:
            return None
        try:
            P.validate_body("state", exemplar)
        except P.ProtocolError:
            return None  # this one is rejected one by one; a later exemplar may pass
        layout = Layout(exemplar)
        self.layouts[signature] = layout if layout.batched else None
        return self.layouts[signature]

    def _one(self, body: dict[str, Any]) -> dict[str, Any] | None:
        try:
            return P.validate_body("state", body)
        except P.ProtocolError as exc:
            self.rejections[exc.reason] += 1
            return None
