"""The control tick's state sample packed from the tick kernel's own arrays (:class:`Sampler`).

Most arrays of a state sample are outputs of the tick kernel (:mod:`vicmpc.common.tick`)
that still hold this tick's values when the sample is encoded, between the observer and the
plant step (:data:`KERNEL_ARRAYS`). The generic path copies each into the tick's fields
(:func:`~vicmpc.common.loopcore.tick_fields`) and the encoder then handles each field; the
sampler instead learns the sample's layout from one sample the generic encoder packed, binds
those fields to the kernel's memory (only where the value packed equals the kernel's array,
bit for bit) and joins, per tick, their bytes with the other fields' (the loop's scalars, the
wrenches, the gains' v and ξ, the passivity terms), byte for byte the generic encoder's
payload. A sample whose other fields differ in names or order from the layout's, or an array
among them of another size or dtype, is left to the generic path (``encode`` returns None),
and the sampler learns the layout again from it.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from vicmpc.common.messages import HEADER, SCHEMA, WIRE_FLOAT
from vicmpc.common.protocol import bin_header
from vicmpc.common.tick import TickKernel

#: The state sample's fields that a control tick's kernel holds when the sample is encoded
#: (field → the kernel's array).
KERNEL_ARRAYS = {"Lambda": "Lambda", "H": "H", "x_err": "x_err", "xd_err": "xd_err",
                 "K_d": "K_d", "D_d": "D_d", "K_ref": "K_ref", "tau": "tau", "q": "q",
                 "qd": "qd", "F_ext_hat": "F_ext_hat", "v_ref": "v", "ee_position": "position"}


class Sampler:
    """State samples of one sender from a control tick's kernel (see the module).

    Args:
        kernel: the loop core's tick kernel.
        sender: the loop's sender name (the header's ``sender``).
    """

    def __init__(self, kernel: TickKernel, sender: str):
        self.kernel = kernel
        self.sender = sender
        self._packer = msgpack.Packer(use_bin_type=True)
        self._names: tuple[str, ...] | None = None  #: the other fields, in order
        self.refused = False  #: a layout seen whose kernel fields did not hold its values
        self.packed = 0  #: samples packed from the layout

    @property
    def ready(self) -> bool:
        """Whether a layout is learnt (encode packs from it)."""
        return self._names is not None

    def learn(self, groups: tuple[dict[str, Any], ...]) -> bool:
        """Learn the layout of a sample the generic encoder packed from ``groups`` (in order)
        at this tick; False (and ``refused``) where a kernel field's value is not the
        kernel's array, bit for bit, or a field is not of a kind packed as it is."""
        self._names = None  # not ready until this layout stands
        names = [name for fields in groups for name in fields]
        values = [value for fields in groups for value in fields.values()]
        pack = self._packer.pack
        template: list = [self._packer.pack_map_header(len(HEADER) + len(names)) +
                          pack("schema") + pack(SCHEMA) + pack("seq"), None, pack("t"), None,
                          pack("sender") + pack(self.sender)]
        # (index in the template, the range of the other fields that fills it, how)
        slots: list[tuple[int, int, int, _ScalarRun | _ArraySlot]] = []
        others: list[str] = []
        run: list[str] = []  # the current run of other scalar fields

        def close_run() -> None:
            if run:
                start = len(others) - len(run)
                slots.append((len(template), start, len(others), _ScalarRun(tuple(run), pack)))
                template.append(None)
                run.clear()

        for name, value in zip(names, values, strict=True):
            source = KERNEL_ARRAYS.get(name)
            if source is not None:
                array = getattr(self.kernel, source)
                if type(value) is not np.ndarray or value.shape != array.shape or \
                        value.tobytes() != array.tobytes():
                    self.refused = True
                    return False
                close_run()
                template += [pack(name) + bin_header(array.nbytes), array]
                continue
            if type(value) is np.ndarray:
                if value.dtype != WIRE_FLOAT or not value.flags.c_contiguous:
                    self.refused = True
                    return False
                close_run()
                others.append(name)
                template.append(pack(name) + bin_header(value.nbytes))
                slots.append((len(template), len(others) - 1, len(others),
                              _ArraySlot(value.nbytes)))
                template.append(None)
            else:
                others.append(name)
                run.append(name)
        close_run()
        self._template, self._slots, self._names = template, slots, tuple(others)
        return True

    def encode(self, seq: int, t: float, others: dict[str, Any]) -> bytes | None:
        """The payload for this tick: the kernel's fields from its memory, ``others`` (the
        other fields, in the layout's order) as given; None where ``others`` does not fit."""
        if tuple(others) != self._names:
            return None
        values = list(others.values())
        pack = self._packer.pack
        parts = self._template
        parts[1], parts[3] = pack(int(seq)), pack(float(t))
        for index, start, end, slot in self._slots:
            piece = slot.piece(values[start:end])
            if piece is None:
                return None
            parts[index] = piece
        try:
            payload = b"".join(parts)
        except TypeError:  # an array not C-ordered: the generic encoder copies it
            return None
        self.packed += 1
        return payload


class _ScalarRun:
    """Scalar fields next to each other: one msgpack call on their names and values
    interleaved, its array header cut off."""

    def __init__(self, names: tuple[str, ...], pack):
        self.pairs: list = [None] * (2 * len(names))
        self.pairs[0::2] = names
        self.skip = 1 if len(self.pairs) < 16 else 3  # fixarray, or array 16
        self.pack = pack

    def piece(self, values: list) -> bytes | None:
        self.pairs[1::2] = values
        try:
            return self.pack(self.pairs)[self.skip:]
        except TypeError:  # a value the packer does not take (the generic encoder converts)
            return None


class _ArraySlot:
    """One array field that is not the kernel's: its value, if of the layout's size."""

    def __init__(self, nbytes: int):
        self.nbytes = nbytes

    def piece(self, values: list) -> np.ndarray | None:
        (value,) = values
        if type(value) is not np.ndarray or value.dtype != WIRE_FLOAT or \
                value.nbytes != self.nbytes:
            return None
        return value

