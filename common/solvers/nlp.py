"""What the CasADi ``nlpsol`` backends (:mod:`.reference`, :mod:`.fatrop`) share: one solver
per shape (m, N), built on first use and kept, and a timed solve call."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np


class NlpSolver:
    """One CasADi ``nlpsol`` per (m, N), built by :meth:`_make` on first use.

    Args:
        max_wall_s: the wall time in [s] after which a solve is not found.
    """

    def __init__(self, max_wall_s: float):
        self.max_wall_s = float(max_wall_s)
        self._solvers: dict[tuple[int, int], ca.Function] = {}

    def build(self, m: int, N: int) -> None:
        """Build the NLP and its solver of this shape (once; excluded from the limit)."""
        self._solver(m, N)

    def _make(self, m: int, N: int) -> ca.Function:
        """The ``nlpsol`` of shape (m, N)."""
        raise NotImplementedError

    def _solver(self, m: int, N: int) -> ca.Function:
        key = (m, N)
        if key not in self._solvers:
            self._solvers[key] = self._make(m, N)
        return self._solvers[key]

    @staticmethod
    def _call(solver: ca.Function, x0: np.ndarray, params: np.ndarray, lbx: np.ndarray,
              ubx: np.ndarray) -> tuple[np.ndarray, dict, float]:
        """One solve with equality constraints g = 0: (x, the solver's stats, wall time [s])."""
        start = time.perf_counter()
        result = solver(x0=x0, p=params, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        wall = time.perf_counter() - start
        return np.asarray(result["x"]).ravel(), solver.stats(), wall
