"""What the tick kernel (:mod:`.tick`) computes, seen as the numpy modules' objects: the modes
whose gains it computes (:class:`KernelModes`) and the passivity terms it books
(:class:`KernelPassivity`), the same numbers to round-off."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .diagonalisation import Modes
from .passivity import PASSIVITY_FIELDS
from .safety import GainLimits
from .tick import TickKernel
from .tick_layout import CONSTANTS


@dataclass(frozen=True)
class KernelModes(Modes):
    """Modes whose gains (eq. 8, 9) the tick kernel computes (numpy's to round-off)."""

    kernel: TickKernel = field(repr=False, compare=False)

    def gains(self, v: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.kernel.modal_gains(self.H, v, xi)

    def bounded_gains(self, v: np.ndarray, xi: np.ndarray,
                      limits: GainLimits) -> tuple[np.ndarray, np.ndarray, str]:
        K, D, k_load, d_load = self.kernel.bounded_gains(self.H, v, xi, limits.k_scale,
                                                         limits.d_scale)
        return K, D, limits.judge(k_load, d_load)


#: The slot of ``passivity`` that holds each monitor field, and S of the tick (``step``).
PASSIVITY_SLOTS = {name: CONSTANTS[f"P_{name.upper()}"] for name in (*PASSIVITY_FIELDS, "step")}


class KernelPassivity:
    """:class:`~.passivity.PassivityMonitor`'s terms as the kernel's ``observe`` books them
    each tick, from the ``K_d`` and ``D_d`` of its ``command``: the monitor's fields
    (:data:`~.passivity.PASSIVITY_FIELDS`) and ``step`` read as attributes.

    Args:
        kernel: the loop core's kernel (its passivity slots start at zero).
        dt: the loop period Δt [s] (the kernel's ``dt``).
    """

    def __init__(self, kernel: TickKernel, dt: float):
        self.kernel = kernel
        self.dt = float(dt)
        self._fields = kernel.passivity[:len(PASSIVITY_FIELDS)]  # the slots before S

    def mark_switch(self) -> None:
        """The next tick's gains come from a newly switched-in strategy."""
        self.kernel.context.switching = 1

    def fields(self) -> dict[str, float]:
        """This tick's :data:`~.passivity.PASSIVITY_FIELDS`."""
        return dict(zip(PASSIVITY_FIELDS, self._fields.tolist(), strict=True))

    def __getattr__(self, name: str) -> float:
        try:
            slot = PASSIVITY_SLOTS[name]
        except KeyError:
            raise AttributeError(name) from None
        return float(self.kernel.passivity[slot])
