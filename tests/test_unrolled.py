"""The unrolled Cholesky factor, its substitutions and the symmetric product equal numpy's."""

import casadi as ca
import numpy as np

from vicmpc.common.solvers.unrolled import (
    backward_substitution,
    cholesky,
    forward_substitution,
    symmetric_product,
)


def test_unrolled_cholesky_substitutions_and_symmetric_product():
    rng = np.random.default_rng(23)
    A = rng.normal(size=(5, 5))
    M = A @ A.T + 5 * np.eye(5)
    b = rng.normal(size=(5, 2))
    S, B = ca.SX.sym("S", 5, 5), ca.SX.sym("B", 5, 2)
    L, pivot = cholesky(S)
    X = backward_substitution(L, forward_substitution(L, B))
    f = ca.Function("f", [S, B], [X, pivot, symmetric_product(B.T, B.T)])
    x, p, BBt = f(M, b)
    assert np.allclose(np.array(x), np.linalg.solve(M, b), rtol=1e-12)
    assert float(p) > 0.0
    assert np.allclose(np.array(BBt), b @ b.T, rtol=1e-12)
    _, p, _ = f(-M, b)
    assert float(p) < 0.0
