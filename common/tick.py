"""The tick's linear algebra compiled (``tick.c``): eq. 2, eq. 6 with continuous slots, eq. 3,
the guards and the observer on preallocated arrays, one C call for each step of a tick
(:data:`ENTRY_POINTS`).

The boundary is declared once, here: :data:`FIELDS` lists the context's members (name, C type,
shape in the dimensions n and m) and :data:`CONSTANTS` the values C and Python share. The C
struct and ``#define``s are generated from them and prepended to ``tick.c``; the ctypes
structure is generated from the same table, and every array is allocated from it with its
shape, so C and Python cannot disagree about a layout (``tests/test_tick.py`` checks the
generated header against the table and the kernel against the numpy modules it mirrors).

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

from .guards import NON_FINITE, RATE_LIMITED, SATURATED
from .passivity import PASSIVITY_FIELDS

SOURCE = Path(__file__).with_name("tick.c")

#: Largest joint count and task dimension the kernel's stack buffers hold.
NMAX, MMAX = 16, 6
#: Most steps one ``modes_stack`` call diagonalises (a horizon's N + 1 nodes).
STEPS_MAX = 64
#: A task-space inertia entry above this [kg or kg m²] means the arm is at a singularity.
SINGULAR_INERTIA = 1e4

#: Values shared by C and Python: return codes of the entry points, the guard's bits.
CONSTANTS = {
    "NMAX": NMAX, "MMAX": MMAX, "STEPS_MAX": STEPS_MAX, "SINGULAR_INERTIA": repr(SINGULAR_INERTIA),
    "OK": 0, "SINGULAR": 1, "NOT_SPD": 2, "UNBOUND": 3, "REFLEX": 4,
    "GUARD_SATURATED": SATURATED, "GUARD_RATE_LIMITED": RATE_LIMITED,
    "GUARD_NON_FINITE": NON_FINITE,
    # the slots of ``passivity``: the monitor's fields in their order, then S of the tick
    **{f"P_{name.upper()}": slot for slot, name in enumerate(PASSIVITY_FIELDS)},
    "P_STEP": len(PASSIVITY_FIELDS), "P_SLOTS": len(PASSIVITY_FIELDS) + 1,
}

#: The context ``vicmpc_tick``: (name, type, shape). Scalars are ``int``; arrays ``double``
#: with a shape in n (joints) and m (task dimension), row-major: ``double*`` ones the kernel
#: allocates, ``bound`` ones are memory of another library's (set by a ``bind`` method).
FIELDS: tuple[tuple[str, str, tuple], ...] = (
    # configuration
    ("n", "int", ()), ("m", "int", ()), ("translations", "int", ()),
    ("orientation", "int", ()), ("rows", "int3", ()), ("posture", "int", ()),
    ("observer_started", "int", ()),
    ("posture_stiffness", "double", ()), ("posture_damping", "double", ()),
    ("dt", "double", ()),
    ("q_nominal", "double*", ("n",)), ("tau_max", "double*", ("n",)),
    ("rate_step", "double*", (1,)), ("observer_gain", "double*", ("n",)),
    # the reflexes' limits (safety.Reflexes) that dynamics tests the state against, if armed
    ("reflexes_armed", "int", ()), ("reflex_creep", "double", ()),
    ("reflex_speed_max", "double", ()), ("reflex_q_low", "double*", ("n",)),
    ("reflex_q_high", "double*", ("n",)), ("reflex_qd_max", "double*", ("n",)),
    # Pinocchio's data, bound once (:meth:`TickKernel.bind_terms`): M, C and the joint
    # Jacobians column-major as Pinocchio stores them (so each is its transpose row-major),
    # M⁻¹ row-major, g, the frame's parent joint velocity [v; ω], the frame's pose; and the
    # columns of the frame's Jacobian (1: in the frame's support)
    ("pin_Mt", "bound", ("n", "n")), ("pin_Minv", "bound", ("n", "n")),
    ("pin_Ct", "bound", ("n", "n")), ("pin_g", "bound", ("n",)),
    ("pin_Jt", "bound", ("n", 6)), ("pin_dJt", "bound", ("n", 6)), ("pin_ov", "bound", (6,)),
    ("pin_position", "bound", (3,)), ("pin_Rt", "bound", (3, 3)), ("support", "double*", ("n",)),
    # inputs of dynamics and modes: the state, the reference, K_ref; Pinocchio's terms at
    # (q, q̇) and the frame's Jacobians, copied from its data by the kernel
    ("q", "double*", ("n",)), ("qd", "double*", ("n",)),
    ("M", "double*", ("n", "n")), ("Minv", "double*", ("n", "n")),
    ("Cm", "double*", ("n", "n")), ("gravity", "double*", ("n",)),
    ("J6", "double*", (6, "n")), ("dJ6", "double*", (6, "n")),
    ("position", "double*", (3,)), ("rotation", "double*", (3, 3)),
    ("ref_position", "double*", (3,)), ("ref_velocity", "double*", (3,)),
    ("ref_acceleration", "double*", (3,)), ("ref_rotation", "double*", (3, 3)),
    # a sinusoidal x_ref(t) (references.SinusoidalPose) that dynamics evaluates at ``t``
    # into the four above where ``sinusoid`` is set: p0, a, ω, φ, a ⊙ ω and −a ⊙ ω²
    ("sinusoid", "int", ()), ("t", "double", ()), ("ref_p0", "double*", (3,)),
    ("ref_amplitude", "double*", (3,)), ("ref_omega", "double*", (3,)),
    ("ref_phase", "double*", (3,)), ("ref_rate", "double*", (3,)),
    ("ref_curvature", "double*", (3,)),
    ("K_ref", "double*", ("m", "m")),
    # a sinusoidal K_ref(t) (schedules.Sinusoid) that modes evaluates at ``kref_t`` into K_ref
    # where ``kref_sinusoid`` is set (``kref_uniform``: every entry has entry 0's ω and φ)
    ("kref_sinusoid", "int", ()), ("kref_uniform", "int", ()), ("kref_t", "double", ()),
    ("kref_offset", "double*", ("m", "m")), ("kref_amplitude", "double*", ("m", "m")),
    ("kref_omega", "double*", ("m", "m")), ("kref_phase", "double*", ("m", "m")),
    # the rotation maps, computed in the kernel: A = Jlog₃(R_refᵀR), Ȧ, J_body = Rᵀ J_ω, ω_b, log₃
    ("A", "double*", (3, 3)), ("dA", "double*", (3, 3)), ("J_body", "double*", (3, "n")),
    ("omega_body", "double*", (3,)), ("rotation_error", "double*", (3,)),
    # outputs of dynamics and modes (H is also the tracker's state: the previous basis)
    ("x_err", "double*", ("m",)), ("xd_err", "double*", ("m",)),
    ("J", "double*", ("m", "n")), ("Jdot_qd", "double*", ("m",)),
    ("Lambda", "double*", ("m", "m")), ("mu", "double*", ("m", "m")),
    ("J_pinv_dyn", "double*", ("n", "m")), ("coriolis", "double*", ("n",)),
    ("H", "double*", ("m", "m")), ("v", "double*", ("m",)),
    # modal_gains: eq. 8 and 9 for a basis and (v, ξ)
    ("gain_H", "double*", ("m", "m")), ("gain_v", "double*", ("m",)),
    ("gain_xi", "double*", ("m",)), ("gain_K", "double*", ("m", "m")),
    ("gain_D", "double*", ("m", "m")),
    # and the loads of K and D against safety.GainLimits' scales (k_load, d_load)
    ("gain_k_scale", "double*", ("m",)), ("gain_d_scale", "double*", ("m",)),
    ("gain_load", "double*", (2,)),
    # inputs of command: the gains
    ("K_d", "double*", ("m", "m")), ("D_d", "double*", ("m", "m")),
    # outputs of command and observe, and the guard's and the observer's state
    ("tau", "double*", ("n",)), ("tau_last", "double*", ("n",)),
    ("residual", "double*", ("n",)), ("F_ext_hat", "double*", ("m",)),
    ("momentum0", "double*", ("n",)), ("integral", "double*", ("n",)),
    # the passivity terms observe books (passivity.PassivityMonitor's state): whether a tick
    # was booked since the reset, whether this one's gains come from a switch, the last
    # tick's K_d, D_d x̃̇ and F̂_ext, the fields (slots P_*)
    ("passivity_started", "int", ()), ("switching", "int", ()),
    ("K_last", "double*", ("m", "m")), ("damping_force", "double*", ("m",)),
    ("port_force", "double*", ("m",)), ("passivity", "double*", (len(PASSIVITY_FIELDS) + 1,)),
    # task_wrench: a world-frame wrench [f; τ] at the frame in task coordinates (eq. 1)
    ("wrench", "double*", (6,)), ("F_ext", "double*", ("m",)),
    # modes_stack: eq. 6 for one Λ and each K of a stack, slots continuing H step by step
    ("steps", "int", ()), ("failed_step", "int", ()),
    ("K_stack", "double*", (STEPS_MAX, "m", "m")), ("H_stack", "double*", (STEPS_MAX, "m", "m")),
    ("v_stack", "double*", (STEPS_MAX, "m")),
)

#: The kernel's functions, each ``int vicmpc_tick_<name>(vicmpc_tick *)``: a tick's, in tick
#: order, then the horizon's (the optimiser's eq. 6 and the loop's check of a plan).
ENTRY_POINTS = ("dynamics", "modes", "modal_gains", "command", "observe", "task_wrench",
                "modes_stack")

_C_TYPES = {"int": ("int", ctypes.c_int), "int3": ("int", ctypes.c_int * 3),
            "double": ("double", ctypes.c_double),
            "double*": ("double *", ctypes.POINTER(ctypes.c_double)),
            "bound": ("const double *", ctypes.POINTER(ctypes.c_double))}


def header() -> str:
    """The C declarations generated from :data:`CONSTANTS` and :data:`FIELDS`."""
    lines = [f"#define VICMPC_TICK_{name} {value}" for name, value in CONSTANTS.items()]
    lines.append("typedef struct {")
    for name, kind, _ in FIELDS:
        c_type = _C_TYPES[kind][0]
        lines.append(f"    {c_type} {name}[3];" if kind == "int3" else f"    {c_type} {name};")
    lines.append("} vicmpc_tick;")
    return "\n".join(lines) + "\n"


class _Context(ctypes.Structure):
    _fields_ = [(name, _C_TYPES[kind][1]) for name, kind, _ in FIELDS]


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

    Every ``double*`` member of :data:`FIELDS` is an attribute here (a numpy array of its
    shape, the memory C reads and writes); the ``bound`` ones are Pinocchio's
    (:meth:`bind_terms`). Write the inputs in place, call the entry points
    (:data:`ENTRY_POINTS`, in tick order), read the outputs (overwritten next call).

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
            if kind != "double*":
                continue
            array = np.zeros(tuple(dims.get(d, d) for d in shape))
            setattr(self, name, array)
            setattr(self._context, name, array.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
        self._context.n, self._context.m = n, m
        self._address = ctypes.addressof(self._context)
        (self._dynamics, self._modes, self._modal_gains, self._command, self._observe,
         self._task_wrench, self._modes_stack) = (getattr(lib, f"vicmpc_tick_{name}")
                                                  for name in ENTRY_POINTS)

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

    def task_wrench(self) -> int:
        """``wrench`` (world frame, at the frame) in task coordinates into ``F_ext``, with this
        tick's orientation map; returns OK or SINGULAR."""
        return self._task_wrench(self._address)


def tick_kernel(n: int, m: int) -> TickKernel | None:
    """A kernel for (n, m), or None where it cannot be built or does not fit."""
    if not available() or not (0 < n <= NMAX and 0 < m <= MMAX and m <= n):
        return None
    return TickKernel(n, m)
