"""The tick's linear algebra compiled (``tick.c``): eq. 2, eq. 6 with continuous slots, eq. 3,
the guards and the observer on preallocated arrays, one C call for each step of a tick
(:data:`.tick_layout.ENTRY_POINTS`).

The boundary is declared once, in :mod:`.tick_layout`: the C struct and ``#define``s are
generated from its tables and prepended to ``tick.c``; the ctypes structure is generated from
the same table, and every array is allocated from it with its shape, so C and Python cannot
disagree about a layout (``tests/test_tick.py`` checks the generated header against the table
and the kernel against the numpy modules it mirrors).

Built once per machine (``-O3``, about a second, cached like the solver's kernels) when a
:class:`TickKernel` is made — before the loop starts, never inside a tick. Without a compiler
:func:`tick_kernel` returns None and the loop runs the numpy statement of the same method
(:mod:`.dynamics`, :mod:`.diagonalisation`, :mod:`.impedance`, :mod:`.guards`,
:mod:`.observer`).
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from pathlib import Path

import numpy as np

from .tick_layout import (
    ARRAY_TYPES,
    C_TYPES,
    CONSTANTS,
    ENTRY_POINTS,
    FIELDS,
    MMAX,
    NMAX,
    header,
)

SOURCE = Path(__file__).with_name("tick.c")


class _Context(ctypes.Structure):
    _fields_ = [(name, C_TYPES[kind][1]) for name, kind, _ in FIELDS]


@lru_cache(maxsize=1)
def _library() -> ctypes.CDLL | None:
    from .solvers.kernels import build_library  # the solver's build cache (imports the OCP)

    source = header() + SOURCE.read_text()

    def write_source(directory: str) -> str:
        path = Path(directory) / "vicmpc_tick.c"
        path.write_text(source)
        return str(path)

    library = build_library("vicmpc_tick", source, write_source, flags=("-O3", "-shared", "-fPIC"),
                            then="the loop runs the numpy code")
    if library is None:
        return None
    lib = ctypes.CDLL(str(library))
    for name in ENTRY_POINTS:  # each takes the context's address (the fastest call ctypes makes)
        function = getattr(lib, f"vicmpc_tick_{name}")
        function.argtypes = (ctypes.c_void_p,)
        function.restype = ctypes.c_int
    return lib


def available() -> bool:
    """Whether the kernel compiles (or is cached) on this machine."""
    return _library() is not None


class TickKernel:
    """The compiled tick for n joints and task dimension m, on arrays it owns.

    Every array member the kernel allocates (``double*``, ``int64*``, ``byte*``) is an
    attribute here (a numpy array of its shape, the memory C reads and writes); the
    ``bound`` ones are Pinocchio's (:meth:`bind_terms`). Write the inputs in place, call the
    entry points (:data:`ENTRY_POINTS`, in tick order), read the outputs (overwritten next
    call).

    Raises:
        ValueError: for dimensions above the kernel's limits.
        RuntimeError: if the kernel cannot be built (check :func:`available` first).
    """

    def __init__(self, n: int, m: int):
        if not (0 < n <= NMAX and 0 < m <= MMAX and m <= n):
            raise ValueError(f"the tick kernel takes 1 ≤ m ≤ n, n ≤ {NMAX}, m ≤ {MMAX}; "
                             f"got n = {n}, m = {m}")
        lib = _library()
        if lib is None:
            raise RuntimeError("the tick kernel could not be compiled (is gcc installed?)")
        self.n, self.m = n, m
        self._context = _Context()
        self._dims = dims = {"n": n, "m": m}
        self._bound: tuple | None = None  # Pinocchio's arrays and their owner (bind_terms)
        for name, kind, shape in FIELDS:
            dtype = ARRAY_TYPES.get(kind)
            if dtype is None:
                continue
            array = np.zeros(tuple(dims.get(d, d) for d in shape), dtype=dtype)
            setattr(self, name, array)
            setattr(self._context, name, array.ctypes.data_as(C_TYPES[kind][1]))
        self._context.n, self._context.m = n, m
        self._address = ctypes.addressof(self._context)
        (self._dynamics, self._modes, self._modal_gains, self._command, self._observe,
         self._task_wrench, self._pack, self._modes_stack) = (
            getattr(lib, f"vicmpc_tick_{name}") for name in ENTRY_POINTS)

    @property
    def context(self) -> _Context:
        """The C context (its scalar members: configuration and flags)."""
        return self._context

    def bind_terms(self, arrays: dict[str, np.ndarray], support: np.ndarray, owner) -> None:
        """Read Pinocchio's terms from its own data from now on (:meth:`.TaskDynamics.arrays`:
        ``M``, ``Minv``, ``C``, ``g``, ``J``, ``dJ``, ``ov``, ``position``, ``rotation``), and
        the frame's support (n,); ``owner`` (the data) is kept alive with them.

        Raises:
            ValueError: an array is not of its shape, or not stored as this Pinocchio stores
                it (M, C, J, J̇ and the rotation column-major, M⁻¹ row-major).
        """
        views = {"pin_Mt": arrays["M"].T, "pin_Minv": arrays["Minv"], "pin_Ct": arrays["C"].T,
                 "pin_g": arrays["g"], "pin_Jt": arrays["J"].T, "pin_dJt": arrays["dJ"].T,
                 "pin_ov": arrays["ov"], "pin_position": arrays["position"],
                 "pin_Rt": arrays["rotation"].T}
        for name, kind, shape in FIELDS:
            if kind != "bound":
                continue
            view = views[name]
            expected = tuple(self._dims.get(d, d) for d in shape)
            if view.shape != expected or view.dtype != np.float64 or \
                    not view.flags.c_contiguous:
                raise ValueError(f"Pinocchio's {name[4:]} is not a {expected} array stored as "
                                 "the kernel reads it: this Pinocchio's layout is not the one "
                                 "the tick kernel was written for")
            setattr(self._context, name, view.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
        self.support[:] = support
        self._bound = (views, owner)

    def dynamics(self) -> int:
        """Eq. 2 and the task error from the inputs and the bound terms (:meth:`bind_terms`);
        returns OK, SINGULAR, or REFLEX where the reflexes are armed and the state is past
        one of their limits (:meth:`.safety.Reflexes.check` names which; the outputs are the
        tick's) (CONSTANTS).

        Raises:
            RuntimeError: no terms were bound.
        """
        status = self._dynamics(self._address)
        if status == CONSTANTS["UNBOUND"]:
            raise RuntimeError("the tick kernel reads Pinocchio's terms: bind them first")
        return status

    def modes(self) -> int:
        """Eq. 6 for (Λ, K_ref), continuing the slots of ``H`` (K_ref first evaluated at
        ``kref_t`` where ``kref_sinusoid`` is set); returns OK, SINGULAR or NOT_SPD
        (CONSTANTS)."""
        return self._modes(self._address)

    def modes_stack(self) -> int:
        """:meth:`modes` for ``K_stack[:steps]``, each step continuing the previous one's
        slots (from ``H``), into ``H_stack`` and ``v_stack``; returns OK, or SINGULAR or
        NOT_SPD with ``failed_step`` the step that was not positive definite."""
        return self._modes_stack(self._address)

    def modal_gains(self, H: np.ndarray, v: np.ndarray,
                    xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """K(v) = H diag(v) Hᵀ and D(ξ, v) = 2 H diag(ξ ⊙ √v) Hᵀ (eq. 8, 9), new arrays (m, m)
        (:func:`.diagonalisation.stiffness` and :func:`.diagonalisation.damping` to
        round-off)."""
        self.gain_H[...], self.gain_v[...], self.gain_xi[...] = H, v, xi
        self._modal_gains(self._address)
        return self.gain_K.copy(), self.gain_D.copy()

    def bounded_gains(self, H: np.ndarray, v: np.ndarray, xi: np.ndarray, k_scale: np.ndarray,
                      d_scale: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """:meth:`modal_gains` and the loads of K and D for the scales of
        :class:`.safety.GainLimits` (its ``_load``, to round-off; NaN stays NaN)."""
        self.gain_k_scale[...], self.gain_d_scale[...] = k_scale, d_scale
        K, D = self.modal_gains(H, v, xi)
        k_load, d_load = self.gain_load.tolist()
        return K, D, k_load, d_load

    def command(self) -> int:
        """Eq. 3 with ``K_d``, ``D_d`` into ``tau``, then the guards; returns the guard bits
        (GUARD_SATURATED | GUARD_RATE_LIMITED | GUARD_NON_FINITE)."""
        return self._command(self._address)

    def observe(self) -> int:
        """The momentum observer over the period with ``tau`` (``residual``, ``F_ext_hat``),
        then the tick's passivity terms with ``K_d``, ``D_d`` (``passivity``)."""
        return self._observe(self._address)

    def pack(self) -> int:
        """Fill ``sample`` from its tables: the arrays' bytes, the doubles big-endian."""
        return self._pack(self._address)

    def task_wrench(self) -> int:
        """``wrench`` (world frame, at the frame) in task coordinates into ``F_ext``, with this
        tick's orientation map; returns OK or SINGULAR."""
        return self._task_wrench(self._address)


def tick_kernel(n: int, m: int) -> TickKernel | None:
    """A kernel for (n, m), or None where it cannot be built or does not fit."""
    if not available() or not (0 < n <= NMAX and 0 < m <= MMAX and m <= n):
        return None
    return TickKernel(n, m)
