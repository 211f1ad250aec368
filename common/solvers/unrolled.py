"""Dense linear algebra unrolled on CasADi symbols, for the small blocks of the Riccati step.

The Riccati recursion of :mod:`.riccati` factors one 2m × 2m reduced Hessian a step, written
out entry by entry in SX: a Cholesky factor that reports its pivots, the triangular solves
with it, and products known to be symmetric.
"""

from __future__ import annotations

import casadi as ca

#: floor of a Cholesky pivot (relative to the largest diagonal entry) so the factor stays finite
PIVOT_FLOOR = 1e-14


def cholesky(M: ca.SX) -> tuple[list[list], ca.SX]:
    """Unrolled Cholesky factor L (lower, as nested lists of SX) of symmetric M, and a
    pivot: the smallest if all are positive, else the first that is not (≤ 0 or NaN: M is
    not positive definite). A failed pivot is floored so the factor stays finite; the
    pivots after it mean nothing, the first one says how far M is from definite."""
    n = M.shape[0]
    floor = PIVOT_FLOOR * ca.mmax(ca.fabs(ca.diag(M))) + 1e-300
    L = [[ca.SX(0)] * n for _ in range(n)]
    pivots = []
    for j in range(n):
        d = M[j, j] - sum((L[j][k] * L[j][k] for k in range(j)), ca.SX(0))
        pivots.append(d)
        L[j][j] = ca.sqrt(ca.fmax(d, floor))
        for i in range(j + 1, n):
            L[i][j] = (M[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) / L[j][j]
    first_failed, failed = ca.SX(0), ca.SX(0)
    for d in pivots:
        bad = ca.logic_not(d > 0)
        first_failed = ca.if_else(failed, first_failed, ca.if_else(bad, d, 0))
        failed = ca.logic_or(failed, bad)
    return L, ca.if_else(failed, first_failed, ca.mmin(ca.vertcat(*pivots)))


def forward_substitution(L, rhs: ca.SX) -> ca.SX:
    """L⁻¹ rhs for a lower-triangular L (nested lists or an SX matrix)."""
    n = rhs.shape[0]
    columns = []
    for c in range(rhs.shape[1]):
        y = []
        for i in range(n):
            y.append((rhs[i, c] - sum((L[i][k] * y[k] for k in range(i)), ca.SX(0))) / L[i][i])
        columns.append(ca.vertcat(*y))
    return ca.horzcat(*columns)


def backward_substitution(L, rhs: ca.SX) -> ca.SX:
    """L⁻ᵀ rhs for a lower-triangular L."""
    n = rhs.shape[0]
    columns = []
    for c in range(rhs.shape[1]):
        x = [None] * n
        for i in reversed(range(n)):
            x[i] = (rhs[i, c] - sum((L[k][i] * x[k] for k in range(i + 1, n)), ca.SX(0))) \
                / L[i][i]
        columns.append(ca.vertcat(*x))
    return ca.horzcat(*columns)


def symmetric_product(A: ca.SX, B: ca.SX) -> ca.SX:
    """AᵀB for a product known to be symmetric: the upper triangle, mirrored."""
    n = A.shape[1]
    out = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(i, n):
            out[i, j] = ca.dot(A[:, i], B[:, j])
            out[j, i] = out[i, j]
    return out


def lower_matrix(L) -> ca.SX:
    """The nested lists of a lower-triangular factor (:func:`cholesky`) as an SX matrix."""
    n = len(L)
    out = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(i + 1):
            out[i, j] = L[i][j]
    return out
