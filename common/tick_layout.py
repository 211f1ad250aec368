"""The tick kernel's boundary, declared once: the context's members (:data:`FIELDS`: name, C
type, shape in the dimensions n and m), the values C and Python share (:data:`CONSTANTS`) and
the entry points (:data:`ENTRY_POINTS`). The C struct and ``#define``s (:func:`header`) and
the ctypes structure of :mod:`.tick` are generated from them."""

from __future__ import annotations

import ctypes
import sys

import numpy as np

from .guards import NON_FINITE, RATE_LIMITED, SATURATED
from .passivity import PASSIVITY_FIELDS

#: Largest joint count and task dimension the kernel's stack buffers hold.
NMAX, MMAX = 16, 6
#: Most steps one ``modes_stack`` call diagonalises (a horizon's N + 1 nodes).
STEPS_MAX = 64
#: A task-space inertia entry above this [kg or kg m²] means the arm is at a singularity.
SINGULAR_INERTIA = 1e4
#: ``pack``'s limits: bytes of a sample, array copies, big-endian doubles, staged doubles.
SAMPLE_BYTES, PACK_COPIES, PACK_FLOATS, STAGE_DOUBLES = 8192, 32, 16, 64

#: Values shared by C and Python: return codes of the entry points, the guard's bits.
CONSTANTS = {
    "NMAX": NMAX, "MMAX": MMAX, "STEPS_MAX": STEPS_MAX, "SINGULAR_INERTIA": repr(SINGULAR_INERTIA),
    "SAMPLE_BYTES": SAMPLE_BYTES, "LITTLE_ENDIAN": int(sys.byteorder == "little"),
    "OK": 0, "SINGULAR": 1, "NOT_SPD": 2, "UNBOUND": 3, "REFLEX": 4,
    "GUARD_SATURATED": SATURATED, "GUARD_RATE_LIMITED": RATE_LIMITED,
    "GUARD_NON_FINITE": NON_FINITE,
    # the slots of ``passivity``: the monitor's fields in their order, then S of the tick
    **{f"P_{name.upper()}": slot for slot, name in enumerate(PASSIVITY_FIELDS)},
    "P_STEP": len(PASSIVITY_FIELDS), "P_SLOTS": len(PASSIVITY_FIELDS) + 1,
}

#: The context ``vicmpc_tick``: (name, type, shape). Scalars are ``int``; arrays ``double``
#: with a shape in n (joints) and m (task dimension), row-major: ``double*`` ones the kernel
#: allocates, ``bound`` ones are memory of another library's (set by a ``bind`` method);
#: ``int64*`` and ``byte*`` arrays the kernel allocates too (``pack``'s tables and sample).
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
    # pack: a state sample laid out in ``sample`` (services/loop/sampler.py) filled in place:
    # ``copies`` arrays (bytes at copy_at[i] from the address copy_from[i], copy_bytes[i]
    # long), ``floats`` msgpack float 64 values (big-endian, at float_at[i], from the double
    # at float_from[i]); ``stage`` holds the values the sample takes from Python
    ("copies", "int", ()), ("floats", "int", ()), ("sample", "byte*", (SAMPLE_BYTES,)),
    ("copy_at", "int64*", (PACK_COPIES,)), ("copy_from", "int64*", (PACK_COPIES,)),
    ("copy_bytes", "int64*", (PACK_COPIES,)), ("float_at", "int64*", (PACK_FLOATS,)),
    ("float_from", "int64*", (PACK_FLOATS,)), ("stage", "double*", (STAGE_DOUBLES,)),
)

#: The kernel's functions, each ``int vicmpc_tick_<name>(vicmpc_tick *)``: a tick's, in tick
#: order, then the horizon's (the optimiser's eq. 6 and the loop's check of a plan).
ENTRY_POINTS = ("dynamics", "modes", "modal_gains", "command", "observe", "task_wrench",
                "pack", "modes_stack")

C_TYPES = {"int": ("int", ctypes.c_int), "int3": ("int", ctypes.c_int * 3),
            "double": ("double", ctypes.c_double),
            "double*": ("double *", ctypes.POINTER(ctypes.c_double)),
            "bound": ("const double *", ctypes.POINTER(ctypes.c_double)),
            "int64*": ("long long *", ctypes.POINTER(ctypes.c_longlong)),
            "byte*": ("unsigned char *", ctypes.POINTER(ctypes.c_ubyte))}
#: The numpy type of each kind of array the kernel allocates.
ARRAY_TYPES = {"double*": np.float64, "int64*": np.int64, "byte*": np.uint8}


def header() -> str:
    """The C declarations generated from :data:`CONSTANTS` and :data:`FIELDS`."""
    lines = [f"#define VICMPC_TICK_{name} {value}" for name, value in CONSTANTS.items()]
    lines.append("typedef struct {")
    for name, kind, _ in FIELDS:
        c_type = C_TYPES[kind][0]
        lines.append(f"    {c_type} {name}[3];" if kind == "int3" else f"    {c_type} {name};")
    lines.append("} vicmpc_tick;")
    return "\n".join(lines) + "\n"
