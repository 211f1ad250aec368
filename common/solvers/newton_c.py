"""The interior point's Newton step in hand-written C (``newton.c``), bound to numpy arrays.

:mod:`.iteration` generates the Newton step (``newton``) and its re-solve (``again``) with
CasADi; generic generated code spells the Riccati recursion out as ~9 500 scalar operations a
step, through a work array. ``newton.c`` computes the same function on the structure: small
dense row-major blocks, products with the per-mode Jacobians as loops over contiguous rows.
It is compiled per task dimension m (a second; cached like :mod:`.kernels`) and called through
ctypes with one array of pointers prepared once, so a call costs no argument conversion.
Without a compiler, :mod:`.iteration` keeps CasADi's functions (same numbers, slower).
"""

from __future__ import annotations

import ctypes
import os
import platform
import shutil
from functools import lru_cache
from pathlib import Path

import numpy as np

from .kernels import build_library

SOURCE = Path(__file__).with_name("newton.c")
#: the code is compiled for the machine it runs on, so the cache key names the processor
_FLAGS = ("-O3", "-march=native", "-shared", "-fPIC")


def _processor() -> str:
    """What ``-march=native`` depends on: the architecture and the CPU's feature flags."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith(("flags", "Features"))), "")
    except OSError:
        flags = ""
    return platform.machine() + flags


@lru_cache(maxsize=8)
def _library(m: int) -> ctypes.CDLL | None:
    source = SOURCE.read_text()

    def write_source(directory: str) -> str:
        path = os.path.join(directory, SOURCE.name)
        with open(path, "w") as f:
            f.write(f"#define VICMPC_M {m}\n" + source)
        return path

    library = build_library(f"vicmpc_newton_c_{m}", f"{m}\n{_processor()}\n{source}",
                            write_source, _FLAGS)
    if library is None:
        return None
    handle = ctypes.CDLL(str(library))
    handle.vicmpc_newton.argtypes = (ctypes.c_int, ctypes.c_int,
                                     ctypes.POINTER(ctypes.c_void_p))
    handle.vicmpc_newton.restype = ctypes.c_int
    return handle


def available(m: int) -> bool:
    """Whether the C Newton step can be built (a C compiler) and was, for dimension m."""
    return shutil.which(os.environ.get("CC", "gcc")) is not None and _library(m) is not None


class NewtonStep:
    """``newton.c`` for one (m, N), bound to the iteration kernel's arrays.

    ``arrays`` are the 27 arrays of ``vicmpc_newton``'s argument list in its order (see the
    C source), each contiguous float64; they must outlive this object (only their addresses
    are kept). With ``factor`` a call is iteration's ``newton`` (factor and solve), without
    it ``again`` (solve with the factors in the L, W arrays).
    """

    def __init__(self, m: int, N: int, arrays, factor: bool):
        library = _library(m)
        if library is None:
            raise RuntimeError("newton.c could not be compiled; use CasADi's Newton step")
        n = 2 * m
        self.N, self.factor = N, int(factor)
        self._work = np.zeros(4 * n * N + 2 * n)
        arrays = (*arrays, self._work)
        if len(arrays) != 28:
            raise ValueError(f"vicmpc_newton takes 28 arrays, {len(arrays) - 1} given + work")
        for index, array in enumerate(arrays):
            if array.dtype != np.float64 or not array.flags.c_contiguous:
                raise ValueError(f"argument {index} of vicmpc_newton must be contiguous "
                                 f"float64, got {array.dtype}")
        self._arrays = arrays
        self._pointers = (ctypes.c_void_p * len(arrays))(*(a.ctypes.data for a in arrays))
        self._call = library.vicmpc_newton

    def __call__(self) -> None:
        self._call(self.N, self.factor, self._pointers)
