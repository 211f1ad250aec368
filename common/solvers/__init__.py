"""Solver backends for the OCP of eq. 12–13, one module per backend, one result type.

Every backend has ``name``, ``build(m, N)`` and
``solve(horizon, warm=None, on_plan=None) -> Solution``
(:class:`vicmpc.common.solution.Solution`). Use :func:`make_solver` to pick one by name.
"""

from __future__ import annotations

from typing import Protocol

from ..errors import ProblemError
from ..horizon import Horizon
from ..solution import OnPlan, Solution


class Solver(Protocol):
    """What the MPC needs of a backend."""

    name: str

    def build(self, m: int, N: int) -> None:
        """Build (and compile, once per machine) what solves of this shape need.

        A solve builds on first use too, outside its wall-time limit; a service calls this
        at start-up so that its first solve is not delayed.
        """
        ...

    def solve(self, horizon: Horizon, warm: Solution | None = None,
              on_plan: OnPlan | None = None) -> Solution:
        """Solve one prepared problem, optionally warm-started from the previous plan.

        A backend that looks for a lower cost after a first plan (``fast-multistart``) calls
        ``on_plan`` with that plan once, before it goes on; one that returns its first plan
        never calls it.
        """
        ...


SOLVER_NAMES = ("fast", "fast-multistart", "reference", "fatrop")
#: the backend services and commands use unless told otherwise
DEFAULT_SOLVER = "fast"


def make_solver(name: str = DEFAULT_SOLVER, *, max_wall_s: float = 1.0) -> Solver:
    """A solver backend by name.

    Args:
        name: ``"fast"`` (:mod:`.interior`: an interior point with exact Newton steps by a
            Riccati recursion, compiled kernels; deterministic), ``"fast-multistart"`` (the
            same with several starts, :data:`.starts.MULTISTART`), ``"reference"``
            (:mod:`.reference`: CasADi + Ipopt on the paper's formulation) or ``"fatrop"``
            (:mod:`.fatrop`: the same formulation stage-ordered, solved by FATROP, the
            yardstick of ``fast``).
        max_wall_s: hard wall-time limit of one solve in [s]; a plan not converged within
            it is not found.
    """
    if name in ("fast", "fast-multistart"):
        from .interior import InteriorPointSolver
        from .starts import MULTISTART

        if name == "fast":
            return InteriorPointSolver(max_wall_s=max_wall_s)
        solver = InteriorPointSolver(max_wall_s=max_wall_s, settings=MULTISTART)
        solver.name = name
        return solver
    if name == "reference":
        from .reference import ReferenceSolver

        return ReferenceSolver(max_wall_s=max_wall_s)
    if name == "fatrop":
        from .fatrop import FatropSolver

        return FatropSolver(max_wall_s=max_wall_s)
    raise ProblemError(f"unknown solver {name!r}: choose one of {', '.join(SOLVER_NAMES)}")
