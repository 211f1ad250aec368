"""The interior point's iteration in hand-written C (``iteration.c``), bound to numpy arrays.

:mod:`.iteration` writes one iteration as CasADi functions (``evaluate``, ``newton``,
``again``, ``trial``) composed of MX graphs; their generated C goes through work arrays,
copies between sub-functions and, for the Riccati recursion, ~9 500 scalar temporaries a
step. ``iteration.c`` computes the same functions on the problem's structure: the Riccati
recursion on small dense row-major blocks (loops over contiguous rows the compiler
vectorises), the modal rollout and the costates as plain loops around the per-mode exact
step and its derivatives, which stay CasADi-generated (:func:`.stages.
mode_derivative_functions`, prepended to the source), plus ``accept``, the step from one
iterate to the next, and ``solve``, :func:`.interior_loop.iterate`'s loop
over them (the same decisions, bit for bit). Compiled per task dimension m (-O3
-march=native, about a second; cached like :mod:`.kernels`, keyed by the processor too) and
called through ctypes with one array of pointers prepared once, so a call converts no
arguments. Each function's arguments and the layout of its small vectors are declared once,
in :mod:`.boundary`; the C enumerations and these bindings follow from that table.
``tests/test_native.py`` checks it equals CasADi's functions and the Python loop;
without a compiler :mod:`.iteration` and :mod:`.interior_loop` run those.
"""

from __future__ import annotations

import ctypes
import os
import platform
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from ..oscillator import SERIES_LIMIT
from .boundary import (
    ACCEPT,
    EVALUATE,
    FUNCTIONS,
    NEWTON,
    SETTINGS,
    SOLVE,
    STATUS,
    TRIAL,
    CFunction,
    c_header,
    dimensions,
)
from .kernels import build_library
from .stages import MODE_DERIVATIVES, mode_derivative_functions
from .unrolled import PIVOT_FLOOR

SOURCE = Path(__file__).with_name("iteration.c")
#: compiler flags, tried in order: for the machine it runs on (so the cache key names the
#: processor), then portable. On x86-64, 256-bit vectors: with 512-bit ones the mostly scalar
#: parts ran slower (the README's profile; a lower clock for 512-bit code is the likely cause)
_FLAGS = (
    ("-O3", "-march=native", "-mprefer-vector-width=256", "-shared", "-fPIC")
    if platform.machine() in ("x86_64", "AMD64") else ("-O3", "-march=native", "-shared", "-fPIC"),
    ("-O2", "-shared", "-fPIC"),
)


def _processor() -> str:
    """What ``-march=native`` depends on: the architecture and the CPU's feature flags."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith(("flags", "Features"))), "")
    except OSError:
        flags = ""
    return platform.machine() + flags


def _mode_code() -> tuple[str, int]:
    """C of the modes' steps and derivatives (CasADi-generated) and their largest work."""
    derivatives, values = mode_derivative_functions()
    functions = derivatives + values
    generator = ca.CodeGenerator("vicmpc_modes.c", {"with_header": False})
    for function in functions:
        generator.add(function)
    return generator.dump(), max(function.sz_w() for function in functions)


@lru_cache(maxsize=8)
def _library(m: int) -> ctypes.CDLL | None:
    """``iteration.c`` for task dimension m, built (or found in the cache) and loaded; None if
    no flags set compiles. The constants it shares with the Python code are defined here
    from their Python definitions, so there is one source of each."""
    modes, work = _mode_code()
    names, sizes = zip(*MODE_DERIVATIVES, strict=True)
    starts = dict(zip(names, np.cumsum([0, *sizes[:-1]]).tolist(), strict=True))
    defines = {"VICMPC_M": m, "VICMPC_MODE_WORK": max(work, 1),
               "VICMPC_SERIES_LIMIT": repr(SERIES_LIMIT), "VICMPC_PIVOT_FLOOR": repr(PIVOT_FLOOR),
               "VICMPC_MODE_OUTPUTS": sum(sizes),
               **{f"VICMPC_AT_{name.upper()}": starts[name] for name in
                  ("Phi", "B", "hess_pos", "hess_rate", "cross_pos", "cross_rate")}}
    source = "".join(f"#define {key} {value}\n" for key, value in defines.items()) \
        + f"{modes}\n{c_header()}{SOURCE.read_text()}"

    def write_source(directory: str) -> str:
        path = os.path.join(directory, SOURCE.name)
        with open(path, "w") as f:
            f.write(source)
        return path

    for index, flags in enumerate(_FLAGS):
        then = ("trying portable flags" if index + 1 < len(_FLAGS)
                else "the iteration runs CasADi's functions")
        library = build_library(f"vicmpc_native_{m}", f"{_processor()}\n{source}",
                                write_source, flags, then)
        if library is not None:
            break
    else:
        return None
    handle = ctypes.CDLL(str(library))
    for declared in FUNCTIONS:
        function = getattr(handle, declared.name)
        function.argtypes = declared.argtypes()
        function.restype = ctypes.c_int
    return handle


def available(m: int) -> bool:
    """Whether the hand-written iteration is built for task dimension m (it needs a C
    compiler: :func:`.kernels.build_library`)."""
    return _library(m) is not None


class _Call:
    """One of ``iteration.c``'s functions ``f(int, int, double **)`` bound to arrays: their
    addresses are prepared once, so a call costs no argument conversion. The arrays come in
    the order of the function's entry in :mod:`.boundary`, but for the work array, which is
    added here if it has one; they must outlive the object (only their addresses are kept),
    and each must be contiguous float64 of the size the table gives, which is checked here.
    The two integers are the table's dimensions where it names one, else ``second``."""

    def __init__(self, function: CFunction, m: int, N: int, arrays, second: int = 0):
        dims = dimensions(m, N)
        sizes = function.sizes(m, N)
        arrays = list(arrays)
        if function.arguments[-1].name == "work":
            self._work = np.zeros(sizes[-1])
            arrays.append(self._work)
        if len(arrays) != len(sizes):
            raise ValueError(f"{function.name} takes {len(sizes)} arrays, {len(arrays)} given")
        for index, (array, size) in enumerate(zip(arrays, sizes, strict=True)):
            if array.dtype != np.float64 or not array.flags.c_contiguous or array.size != size:
                raise ValueError(f"argument {index} of {function.name} must be {size} contiguous "
                                 f"float64, got {array.size} {array.dtype} "
                                 f"({function.arguments[index].name})")
        self._arrays = tuple(arrays)
        self._pointers = (ctypes.c_void_p * len(arrays))(*(a.ctypes.data for a in arrays))
        self._function = getattr(_loaded(m), function.name)
        self._first = dims[function.first]
        self._second = dims.get(function.second, second)

    def __call__(self) -> None:
        self._function(self._first, self._second, self._pointers)


def _loaded(m: int) -> ctypes.CDLL:
    library = _library(m)
    if library is None:
        raise RuntimeError("iteration.c could not be compiled; build the IterationKernel "
                           "with native=False (CasADi's functions)")
    return library


def ordered(function: CFunction, arrays: dict[str, np.ndarray]) -> list[np.ndarray]:
    """``function``'s arrays, in its order, picked by name from ``arrays`` (which may hold
    more; the work array is added by the binding)."""
    names = [a.name for a in function.arguments if a.name != "work"]
    missing = [name for name in names if name not in arrays]
    if missing:
        raise ValueError(f"{function.name}: no array for {', '.join(missing)}")
    return [arrays[name] for name in names]


class NewtonStep(_Call):
    """``vicmpc_newton`` for one (m, N) on the arrays of :data:`.boundary.NEWTON`. With
    ``factor`` a call is iteration's ``newton`` (factor and solve), without it ``again``
    (solve with the factors in L, W)."""

    def __init__(self, m: int, N: int, arrays, factor: bool):
        super().__init__(NEWTON, m, N, arrays, int(factor))


class Evaluate(_Call):
    """``vicmpc_evaluate`` (iteration's ``evaluate``) for one (m, N) on the arrays of
    :data:`.boundary.EVALUATE`."""

    def __init__(self, m: int, N: int, arrays):
        super().__init__(EVALUATE, m, N, arrays)


class Trial(_Call):
    """``vicmpc_trial`` (iteration's ``trial``) for one (m, N) on the arrays of
    :data:`.boundary.TRIAL`."""

    def __init__(self, m: int, N: int, arrays):
        super().__init__(TRIAL, m, N, arrays)


class AcceptStep(_Call):
    """``vicmpc_accept`` for one (m, N) on the arrays of :data:`.boundary.ACCEPT`."""

    def __init__(self, m: int, N: int, arrays):
        super().__init__(ACCEPT, m, N, arrays)


#: ``vicmpc_solve``'s statuses (:data:`.boundary.STATUS`), as interior_loop.py names them
SOLVE_STATUS = STATUS.pack(max_iter="Maximum_Iterations_Exceeded", converged="Solve_Succeeded",
                           wall_time="Maximum_WallTime_Exceeded")


class Solve:
    """``vicmpc_solve``: a whole interior-point solve (interior_loop.py's ``iterate``) in C, on the
    argument arrays of the other calls (``evaluate``, ``newton``, ``again``, ``trial``,
    ``accept``, each a :class:`_Call` of the same kernel; they must outlive this object).
    :meth:`__call__` runs from the iterate in the kernel's arrays."""

    def __init__(self, m: int, calls, capacity: int = 1000):
        names = [a.name for a in SOLVE.arguments if a.size == "call"]
        if len(calls) != len(names) or not all(isinstance(call, _Call) for call in calls):
            raise ValueError(f"vicmpc_solve takes the {len(names)} bound calls of one kernel "
                             f"({', '.join(names)})")
        self._calls = tuple(calls)
        self.settings = np.zeros(SETTINGS.size)
        self.filter = np.zeros(dimensions(m, 0, capacity)["filter"])
        self.capacity = capacity
        given = dict(zip(names, (ctypes.addressof(call._pointers) for call in calls),
                         strict=True))
        given.update(settings=self.settings.ctypes.data, filter=self.filter.ctypes.data)
        self._pointers = (ctypes.c_void_p * len(SOLVE.arguments))(
            *(given[a.name] for a in SOLVE.arguments))
        self._function, self._N = _loaded(m).vicmpc_solve, calls[0]._first

    def __call__(self, mu: float, max_iter: int, wall_s: float, tol: float,
                 max_corrections: int) -> tuple[str, int, float]:
        """At most ``max_iter`` iterations from barrier parameter ``mu`` within ``wall_s``
        seconds; returns (status, iterations, the last μ)."""
        if max_iter > self.capacity:
            raise ValueError(f"at most {self.capacity} iterations, {max_iter} asked")
        self.settings[[SETTINGS.tol, SETTINGS.mu, SETTINGS.wall, SETTINGS.corrections]] = (
            tol, mu, wall_s, max_corrections)
        status = self._function(self._N, max_iter, self._pointers)
        return (SOLVE_STATUS[status], int(self.settings[SETTINGS.iterations]),
                float(self.settings[SETTINGS.mu]))
