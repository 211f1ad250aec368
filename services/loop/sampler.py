"""The control tick's state sample filled in place by the tick kernel (:class:`Sampler`).

Most arrays of a state sample are outputs of the tick kernel (:mod:`vicmpc.common.tick`)
that still hold this tick's values when the sample is encoded, between the observer and the
plant step (:data:`KERNEL_ARRAYS`), and so are its passivity terms. The generic path copies
each into the tick's fields (:func:`~vicmpc.common.trace.tick_fields`) and the encoder then
handles each field. The sampler instead learns the sample's layout from one sample the generic
encoder packed and lays the whole sample out once in the kernel's ``sample`` buffer: keys and
headers as bytes, and the places the kernel's ``pack`` fills each tick — the kernel's arrays
and passivity terms from its own memory (bound only where the value packed equals the
kernel's, bit for bit), the time and the arrays taken from Python (:data:`STAGED`) from its
``stage``. In Python a tick then packs only its sequence number and, when they change, the
loop's scalars. A layout stands only if the payload it makes equals the generic encoder's,
byte for byte. A sample whose values do not fit it (an array of another shape or dtype, loop
scalars msgpack refuses) is left to the generic path (``encode`` returns None), and the
sampler learns the layout again from it.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from vicmpc.common.kernel_views import PASSIVITY_SLOTS
from vicmpc.common.messages import HEADER, SCHEMA, WIRE_FLOAT
from vicmpc.common.passivity import PASSIVITY_FIELDS
from vicmpc.common.protocol import bin_header
from vicmpc.common.tick import TickKernel
from vicmpc.common.tick_layout import PACK_COPIES, PACK_FLOATS, SAMPLE_BYTES, STAGE_DOUBLES

#: The state sample's fields that a control tick's kernel holds when the sample is encoded
#: (field → the kernel's array).
KERNEL_ARRAYS = {"Lambda": "Lambda", "H": "H", "x_err": "x_err", "xd_err": "xd_err",
                 "K_d": "K_d", "D_d": "D_d", "K_ref": "K_ref", "tau": "tau", "q": "q",
                 "qd": "qd", "F_ext_hat": "F_ext_hat", "v_ref": "v", "ee_position": "position"}
#: The arrays a control tick's sample takes from Python, in the order :meth:`Sampler.encode`
#: is given them: the wrench in task coordinates, the wrench, the gains' v and ξ.
STAGED = ("F_ext", "wrench", "v", "xi")
_FLOAT64 = b"\xcb"  # msgpack's float 64 marker, then 8 bytes the kernel writes


class _Refused(Exception):
    """A sample whose layout the kernel cannot fill."""


class Sampler:
    """State samples of one sender from a control tick's kernel (see the module).

    Args:
        kernel: the loop core's tick kernel.
        sender: the loop's sender name (the header's ``sender``).
        loop_names: the loop's scalar fields, in the order :meth:`encode` is given them.
    """

    def __init__(self, kernel: TickKernel, sender: str, loop_names: tuple[str, ...]):
        self.kernel = kernel
        self.sender = sender
        self.loop_names = loop_names
        self._packer = msgpack.Packer(use_bin_type=True)
        self._parts: list | None = None  #: the payload's pieces, once a layout stands
        self.refused = False  #: a layout seen that the kernel cannot fill
        self.packed = 0  #: samples packed from the layout

    @property
    def ready(self) -> bool:
        """Whether a layout is learnt (encode packs from it)."""
        return self._parts is not None

    def learn(self, groups: tuple[dict[str, Any], ...], payload: bytes, seq: int,
              t: float) -> bool:
        """Learn the layout of ``payload``, the sample number ``seq`` at ``t`` [s] that the
        generic encoder packed from ``groups`` (in order) at this tick; False (and
        ``refused``) where a kernel field's value is not the kernel's, bit for bit, a field
        is of no kind the kernel fills, or the layout does not make ``payload`` again."""
        self._parts = None  # not ready until this layout stands
        names = [name for fields in groups for name in fields]
        values = [value for fields in groups for value in fields.values()]
        try:
            parts, self._stages, self._loop_index, loop = self._lay_out(names, values, t)
        except _Refused:
            self.refused = True
            return False
        self._loop_run = _ScalarRun(self.loop_names, self._packer.pack)
        self._loop_key = self._loop_types = None
        self._time = self.kernel.stage[:1]
        self._parts = parts
        staged = tuple(values[names.index(name)] for name in STAGED)
        if self._payload(seq, t, loop, staged) != payload:
            self._parts = None
            self.refused = True
            return False
        return True

    def _lay_out(self, names: list[str], values: list, t: float) -> tuple:
        """The payload's pieces, the staged arrays' views (:data:`STAGED`'s order), the
        index of the loop's scalars among the pieces and their values; the kernel's buffer
        and tables filled.

        Raises:
            _Refused: a field the kernel cannot fill, or a layout past its tables.
        """
        pack = self._packer.pack
        layout = _Layout(self.kernel, pack, t, self.sender)
        loop, i, run = None, 0, len(self.loop_names)
        while i < len(names):
            if layout.place(names[i], values[i]):
                i += 1
            elif loop is None and tuple(names[i:i + run]) == self.loop_names:
                loop = tuple(values[i:i + run])
                layout.gap()
                i += run
            else:
                raise _Refused
        if loop is None:
            raise _Refused
        prefix = (self._packer.pack_map_header(len(HEADER) + len(names)) + pack("schema") +
                  pack(SCHEMA) + pack("seq"))
        parts, loop_index, stages = layout.finish(prefix)
        return parts, stages, loop_index, loop

    def encode(self, seq: int, t: float, loop: tuple, arrays: tuple) -> bytes | None:
        """The payload for this tick: the kernel's fields from its memory, the loop's scalars
        ``loop`` (in :attr:`loop_names`' order) and ``arrays`` (:data:`STAGED`'s order) as
        given; None where they do not fit the layout."""
        payload = self._payload(seq, t, loop, arrays)
        if payload is not None:
            self.packed += 1
        return payload

    def _payload(self, seq: int, t: float, loop: tuple, arrays: tuple) -> bytes | None:
        parts = self._parts
        if len(arrays) != len(STAGED):
            return None
        for stage, value in zip(self._stages, arrays, strict=True):
            if type(value) is not np.ndarray or value.dtype != WIRE_FLOAT or \
                    value.shape != stage.shape:
                return None
            stage[...] = value
        types = tuple(map(type, loop))
        if loop != self._loop_key or types != self._loop_types:
            piece = self._loop_run.piece(loop)
            if piece is None:
                return None
            parts[self._loop_index] = piece
            self._loop_key, self._loop_types = loop, types
        self._time[0] = t
        self.kernel.pack()
        parts[1] = self._packer.pack(int(seq))
        return b"".join(parts)


class _Layout:
    """A sample laid out in the kernel's ``sample`` buffer field by field (for
    :meth:`Sampler._lay_out`): bytes, the places ``pack`` fills, the staged arrays' views."""

    def __init__(self, kernel: TickKernel, pack, t: float, sender: str):
        self.kernel, self.pack = kernel, pack
        self.buf, self.copies, self.floats = bytearray(), [], []
        self.spans: list[tuple[int, int] | None] = []  # the segments; None: the loop's run
        self.start = 0  # where the current segment starts
        self.stages: dict[str, np.ndarray] = {}
        self.used = 1  # stage[0] is the time
        kernel.stage[0] = t
        self.buf.extend(pack("t"))
        self._double(kernel.stage, 0)
        self.buf.extend(pack("sender") + pack(sender))

    def _copy(self, array: np.ndarray) -> None:
        self.copies.append((len(self.buf), array.ctypes.data, array.nbytes))
        self.buf.extend(bytes(array.nbytes))

    def _double(self, array: np.ndarray, index: int) -> None:
        self.buf.extend(_FLOAT64)
        self.floats.append((len(self.buf), array.ctypes.data + array.itemsize * index))
        self.buf.extend(bytes(8))

    def place(self, name: str, value: Any) -> bool:
        """Lay out a kernel array, a staged array or a passivity term; False for a field of
        none of these kinds.

        Raises:
            _Refused: the value is not what the kernel holds, or not of the kind it fills.
        """
        k, pack = self.kernel, self.pack
        if name in KERNEL_ARRAYS:
            array = getattr(k, KERNEL_ARRAYS[name])
            if type(value) is not np.ndarray or value.shape != array.shape or \
                    value.tobytes() != array.tobytes():
                raise _Refused
            self.buf.extend(pack(name) + bin_header(array.nbytes))
            self._copy(array)
        elif name in STAGED and name not in self.stages:
            if type(value) is not np.ndarray or value.dtype != WIRE_FLOAT or \
                    self.used + value.size > STAGE_DOUBLES:
                raise _Refused
            view = k.stage[self.used:self.used + value.size].reshape(value.shape)
            self.stages[name], self.used = view, self.used + value.size
            self.buf.extend(pack(name) + bin_header(view.nbytes))
            self._copy(view)
        elif name in PASSIVITY_FIELDS:
            slot = PASSIVITY_SLOTS[name]
            if type(value) is not float or \
                    np.float64(value).tobytes() != k.passivity[slot:slot + 1].tobytes():
                raise _Refused
            self.buf.extend(pack(name))
            self._double(k.passivity, slot)
        else:
            return False
        return True

    def gap(self) -> None:
        """End the current segment: the loop's scalars, packed in Python, come here."""
        self.spans += [(self.start, len(self.buf)), None]
        self.start = len(self.buf)

    def finish(self, prefix: bytes) -> tuple[list, int, list[np.ndarray]]:
        """The kernel's buffer and ``pack``'s tables filled; the payload's pieces (``prefix``,
        the sequence number's place, the segments as views of the buffer, the loop's place),
        the index of the loop's place and the staged views in :data:`STAGED`'s order.

        Raises:
            _Refused: an array of :data:`STAGED` missing, or a layout past the tables.
        """
        buf, copies, floats, k = self.buf, self.copies, self.floats, self.kernel
        self.spans.append((self.start, len(buf)))
        if set(self.stages) != set(STAGED) or len(buf) > SAMPLE_BYTES or \
                len(copies) > PACK_COPIES or len(floats) > PACK_FLOATS:
            raise _Refused
        k.sample[:len(buf)] = np.frombuffer(bytes(buf), dtype=np.uint8)
        for table, rows in (((k.copy_at, k.copy_from, k.copy_bytes), copies),
                            ((k.float_at, k.float_from), floats)):
            for column, values in zip(table, zip(*rows, strict=True), strict=True):
                column[:len(values)] = values
        k.context.copies, k.context.floats = len(copies), len(floats)
        view = memoryview(k.sample)
        parts: list = [prefix, None]
        loop_index = 0
        for span in self.spans:
            if span is None:
                loop_index = len(parts)
                parts.append(None)
            else:
                parts.append(view[span[0]:span[1]])
        return parts, loop_index, [self.stages[name] for name in STAGED]


class _ScalarRun:
    """Scalar fields next to each other: one msgpack call on their names and values
    interleaved, its array header cut off."""

    def __init__(self, names: tuple[str, ...], pack):
        self.pairs: list = [None] * (2 * len(names))
        self.pairs[0::2] = names
        self.skip = 1 if len(self.pairs) < 16 else 3  # fixarray, or array 16
        self.pack = pack

    def piece(self, values: tuple) -> bytes | None:
        if 2 * len(values) != len(self.pairs):
            return None
        self.pairs[1::2] = values
        try:
            return self.pack(self.pairs)[self.skip:]
        except TypeError:  # a value the packer does not take (the generic encoder converts)
            return None
