"""The C boundary of ``iteration.c``, declared once: each function's arguments and the layout
of every fixed-size vector that crosses it.

Every function of ``iteration.c`` is ``int f(int, int, double **arguments)``. The table below
gives, per function, what its two integers are and its arguments in order (name, size,
meaning); :data:`LAYOUTS` names the fields of the small vectors (the KKT scalars, the step
scalars, …). From it follow

- the C constants (:func:`c_header`, prepended to the source by :mod:`.native`): one
  enumerator per argument index (``NEWTON_MU``), per field (``STEP_SLOPE``) and per count
  (``NEWTON_ARGUMENTS``, ``STEP_FIELDS``), which the C source uses instead of numbers;
- the bindings (:mod:`.native`): the ctypes signature, the order of the arrays and the size
  each must have (:meth:`CFunction.sizes`);
- the fields of the CasADi functions of :mod:`.iteration`, the specification of the C ones,
  and the Python that reads them (:class:`Layout` indices).

``tests/test_native.py`` checks that the table, the C source and the bindings agree.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

from .stages import MODE_DERIVATIVES
from .transcription import modal_step_parameter_count


class Layout:
    """The fields of a fixed-size vector, in order; ``layout.name`` is a field's index."""

    def __init__(self, prefix: str, fields: tuple[str, ...], doc: str):
        self.prefix, self.fields, self.doc = prefix, fields, doc
        self._index = {field: i for i, field in enumerate(fields)}

    def __getattr__(self, field: str) -> int:
        try:
            return self.__dict__["_index"][field]
        except KeyError:
            raise AttributeError(f"{self.__dict__.get('prefix')} has no field {field!r}") from None

    @property
    def size(self) -> int:
        return len(self.fields)

    def pack(self, **values):
        """The values in the layout's order (every field exactly once)."""
        if set(values) != set(self.fields):
            raise ValueError(f"{self.prefix} takes {self.fields}, got {tuple(values)}")
        return [values[field] for field in self.fields]


#: the scalars of the KKT error at an evaluated iterate (``vicmpc_evaluate``'s ``kkt``)
KKT = Layout("KKT", ("stationarity", "feasibility", "theta", "product_min", "product_max",
                     "multiplier_sum", "objective"),
             "max |∇L|, max |c|, ‖c‖₁, least and largest bound product, Σ multipliers, "
             "the objective")
#: the scalars of a Newton step (``vicmpc_newton``'s ``step_info``)
STEP = Layout("STEP", ("pivot", "slope", "alpha_primal", "alpha_dual"),
              "the least pivot (or the first failed one; 0 for a re-solve), ∇φ_μ·d_w, the "
              "largest primal and dual steps")
#: the values at a trial point (``vicmpc_trial``'s ``values``)
VALUES = Layout("VALUE", ("phi", "theta", "objective", "barrier"),
               "φ_μ, θ = ‖c‖₁, the objective, −Σ log(distances); φ_μ and the barrier are "
               "inf outside the bounds")
#: the scalars of ``vicmpc_accept``
SCALARS = Layout("SCALAR", ("alpha", "alpha_dual", "mu", "kappa"),
                "α, α_dual, μ and the multipliers' safeguard κ_Σ")
#: ``vicmpc_solve``'s settings (in) and results (out)
SETTINGS = Layout("SETTING", ("tol", "mu", "wall", "corrections", "status", "iterations"),
                  "tolerance, μ (in and out), wall time left in [s], second-order "
                  "corrections; status and iterations (out)")
#: ``vicmpc_solve``'s return values
STATUS = Layout("STATUS", ("max_iter", "converged", "wall_time"),
                "iteration cap reached, converged, wall time reached")
LAYOUTS = (KKT, STEP, VALUES, SCALARS, SETTINGS, STATUS)


def dimensions(m: int, N: int, filter_capacity: int = 0) -> dict[str, int]:
    """The sizes the table refers to, for task dimension m and N steps."""
    n = 2 * m
    nx = n * N
    mode_outputs = sum(size for _, size in MODE_DERIVATIVES)
    return {"1": 1, "n": n, "ny": n, "m²": m * m, "N": N, "nN": nx, "nw": nx + n,
            "params": N * modal_step_parameter_count(m), "block": 4 * m * N,
            "factors": N * n * n, "newton work": 4 * nx + 2 * n,
            "evaluate work": N * m * mode_outputs + nx,
            "filter": 2 * (filter_capacity + 1),
            **{layout.prefix: layout.size for layout in LAYOUTS}}


@dataclass(frozen=True)
class Argument:
    """One array a function takes: its name, its size (a key of :func:`dimensions`, or
    ``"call"``: another function's argument array) and what it holds."""

    name: str
    size: str
    doc: str = ""


@dataclass(frozen=True)
class CFunction:
    """One function ``int name(int first, int second, double **arguments)``."""

    name: str
    first: str
    second: str
    arguments: tuple[Argument, ...]

    @property
    def prefix(self) -> str:
        return self.name.removeprefix("vicmpc_").upper()

    def index(self, argument: str) -> int:
        return [a.name for a in self.arguments].index(argument)

    def sizes(self, m: int, N: int, filter_capacity: int = 0) -> list[int | None]:
        """Each argument's length in doubles (None for another call's arguments)."""
        d = dimensions(m, N, filter_capacity)
        return [None if a.size == "call" else d[a.size] for a in self.arguments]

    def argtypes(self) -> tuple:
        """The ctypes signature: the two integers and the array of argument pointers."""
        return ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p)


def _arguments(*specs: tuple[str, str] | tuple[str, str, str]) -> tuple[Argument, ...]:
    return tuple(Argument(*spec) for spec in specs)


#: the problem's data, the first arguments of ``evaluate`` and ``trial``
_DATA = (("zeta0", "n", "ζ_0"), ("params", "params", "N columns [vec T_i; f_i; Δt]"),
         ("scale", "nN", "the plan's scale"), ("M", "m²", "𝓜 (column-major)"),
         ("lower", "nw"), ("upper", "nw"), ("weight", "nN"), ("centre", "nN"),
         ("target", "n"), ("eps", "n"))
_ITERATE = (("w", "nw", "primal [x; s]"), ("y", "n", "terminal multipliers"),
            ("zl", "nw"), ("zu", "nw"))
_BLOCKS = (("Phi", "block", "4m nonzeros a step"), ("B", "block"), ("Huu", "block"),
           ("Huz", "block"))

EVALUATE = CFunction("vicmpc_evaluate", "N", "unused", _arguments(
    *_DATA, *_ITERATE, *_BLOCKS, ("c", "n", "terminal residual (out)"),
    ("kkt", "KKT", "KKT (out)"), ("work", "evaluate work", "mode derivatives, then Bψᵀλ̃")))
NEWTON = CFunction("vicmpc_newton", "N", "factor", _arguments(
    *(_DATA[i] for i in (1, 3, 4, 5, 6, 7, 9)), *_ITERATE, *_BLOCKS,
    ("c", "n", "terminal residual"), ("mu", "1"), ("delta", "1"), ("tau", "1"),
    ("factor_L", "factors", "Riccati factors (out with factor = 1, else in)"),
    ("factor_W", "factors"),
    ("pivots", "N"), ("dw", "nw", "directions (out)"), ("dy", "n"), ("dzl", "nw"),
    ("dzu", "nw"), ("step_info", "STEP", "STEP (out)"),
    ("work", "newton work", "r, w_k, 1/(w − lower), 1/(upper − w)")))
TRIAL = CFunction("vicmpc_trial", "N", "unused", _arguments(
    *_DATA, ("w_trial", "nw"), ("mu", "1"), ("values", "VALUE", "VALUE (out)"),
    ("c_trial", "n", "terminal residual (out)")))
ACCEPT = CFunction("vicmpc_accept", "nw", "ny", _arguments(
    ("w", "nw"), ("w_trial", "nw"), ("y", "n"), ("dy", "n"), ("zl", "nw"), ("dzl", "nw"),
    ("zu", "nw"), ("dzu", "nw"), ("lower", "nw"), ("upper", "nw"),
    ("scalars", "SCALAR", "SCALAR")))
SOLVE = CFunction("vicmpc_solve", "N", "max_iter", _arguments(
    ("evaluate", "call"), ("newton", "call"), ("again", "call", "newton's re-solve"),
    ("trial", "call"), ("accept", "call"), ("settings", "SETTING", "SETTING"),
    ("filter", "filter", "room for (θ, φ) pairs")))
FUNCTIONS = (EVALUATE, NEWTON, TRIAL, ACCEPT, SOLVE)


def c_header(functions: tuple[CFunction, ...] = FUNCTIONS,
             layouts: tuple[Layout, ...] = LAYOUTS) -> str:
    """The C enumerations of the table: argument indices, layout fields and counts (a name
    defined twice is refused)."""
    lines = ["/* generated from boundary.py's table (native.py prepends it) */"]
    groups = [(f.prefix, [a.name for a in f.arguments], "ARGUMENTS") for f in functions]
    groups += [(layout.prefix, list(layout.fields), "FIELDS") for layout in layouts]
    seen: set[str] = set()
    for prefix, members, count in groups:
        names = [f"{prefix}_{member.upper()}" for member in members] + [f"{prefix}_{count}"]
        if seen.intersection(names) or len(set(names)) < len(names):
            raise ValueError(f"{prefix}: a C name is defined twice in {names}")
        seen.update(names)
        lines.append(f"enum {{ {', '.join(names)} }};")
    return "\n".join(lines) + "\n"
