"""The Newton kernels: exact second derivatives and the Riccati solve equal a dense solve."""

import casadi as ca
import numpy as np
import pytest

from vicmpc.common.horizon import prepare
from vicmpc.common.solvers.transcription import (
    split_step_parameters,
    step_expression,
    step_parameters,
)

from .support.newton_kernel import newton_kernel
from .support.problems import fr3_like_problem


def _dense_reference(horizon, scale, x, lam_N):
    """Single shooting in task coordinates, differentiated densely by CasADi."""
    m, N = horizon.m, horizon.N
    X = ca.SX.sym("X", 2 * m, N)
    z = ca.DM(horizon.problem.z0)
    params = step_parameters(horizon)
    for k in range(N):
        u = X[:, k] * ca.DM(scale[k])
        z = step_expression(z, u[:m], u[m:], *split_step_parameters(ca.DM(params[:, k]), m))
    flat = ca.vec(X)
    hessian = ca.hessian(ca.dot(ca.DM(lam_N), z), flat)[0]
    f = ca.Function("dense", [X], [z, ca.jacobian(z, flat), hessian])
    return [np.array(a) for a in f(x.T)]


@pytest.mark.parametrize("compiled", [True, False])
def test_newton_step_equals_the_dense_newton_step(compiled):
    rng = np.random.default_rng(21)
    m, N = 6, 8
    horizon = prepare(fr3_like_problem(rng, N=N, F=rng.normal(size=m)))
    scale = np.hstack([horizon.v_ref, np.ones((N, m))])
    kernel = newton_kernel(m, N, compiled)
    kernel.load(horizon, scale)
    x = np.hstack([rng.uniform(0.5, 2.0, (N, m)), rng.uniform(0.3, 1.2, (N, m))])
    kernel.x[:] = x
    kernel.lam_N[:] = rng.normal(size=2 * m)
    kernel.derivatives()
    z_N, J, W = _dense_reference(horizon, scale, x, kernel.lam_N)
    assert np.allclose(kernel.z_N, z_N.ravel(), rtol=1e-12, atol=1e-14)
    assert np.allclose(kernel.gradient.ravel(), J.T @ kernel.lam_N, rtol=1e-10, atol=1e-14)

    R = rng.uniform(1.0, 2.0, (N, 2 * m))
    r = rng.normal(size=(N, 2 * m))
    P_N, p_N = rng.uniform(0.0, 1.0, 2 * m), rng.normal(size=2 * m)
    kernel.R[:], kernel.r[:], kernel.P_N[:], kernel.p_N[:] = R, r, P_N, p_N
    reduced = W + np.diag(R.ravel()) + J.T @ np.diag(P_N) @ J
    pivot = kernel.solve()
    dx = np.linalg.solve(reduced, -(r.ravel() + J.T @ p_N))
    assert pivot > 0.0 and np.linalg.eigvalsh(reduced).min() > 0.0
    assert np.allclose(kernel.dx.ravel(), dx, rtol=1e-9, atol=1e-12 * np.abs(dx).max())
    assert np.allclose(kernel.dz_N, J @ dx, rtol=1e-9, atol=1e-12 * np.abs(J @ dx).max())

    # re-solving with new right-hand sides reuses the factors
    r2, p2 = rng.normal(size=(N, 2 * m)), rng.normal(size=2 * m)
    kernel.r[:], kernel.p_N[:] = r2, p2
    kernel.resolve()
    dx2 = np.linalg.solve(reduced, -(r2.ravel() + J.T @ p2))
    assert np.allclose(kernel.dx.ravel(), dx2, rtol=1e-9, atol=1e-12 * np.abs(dx2).max())


def test_a_non_convex_system_reports_a_non_positive_pivot():
    rng = np.random.default_rng(22)
    N = 8
    problem = fr3_like_problem(rng, N=N, F=rng.normal(size=6))
    horizon = prepare(problem)
    kernel = newton_kernel(6, N)
    kernel.load(horizon, np.hstack([horizon.v_ref, np.ones((N, 6))]))
    kernel.x[:] = np.hstack([np.ones((N, 6)), 0.7 * np.ones((N, 6))])
    kernel.lam_N[:] = 0.0
    kernel.derivatives()
    kernel.R[:] = 1.0
    kernel.R[2, 3] = -5.0  # one negative curvature
    kernel.r[:], kernel.P_N[:], kernel.p_N[:] = 0.0, 0.0, 0.0
    assert kernel.solve() <= 0.0
    assert np.all(np.isfinite(kernel.dx))
