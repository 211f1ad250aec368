"""A problem prepared for solving: the exact prediction of eq. 10–11 and its settling."""

import numpy as np
import pytest
from scipy.linalg import expm

from vicmpc.common.horizon import predict, prepare
from vicmpc.common.ocp import OcpProblem

from .support.problems import fr3_like_problem


def _expm_prediction(horizon, v, xi):
    """Eq. 10 integrated exactly by the matrix exponential of the physical system."""
    p, m = horizon.problem, horizon.m
    z = p.z0.copy()
    out = [z]
    Lambda_inv = np.linalg.inv(p.Lambda)
    for i in range(horizon.N):
        H = horizon.H[i]
        HinvT = np.linalg.inv(H).T
        A = np.zeros((2 * m + 1, 2 * m + 1))
        A[:m, m : 2 * m] = np.eye(m)
        A[m : 2 * m, :m] = -HinvT @ np.diag(v[i]) @ H.T
        A[m : 2 * m, m : 2 * m] = -2 * HinvT @ np.diag(xi[i] * np.sqrt(v[i])) @ H.T
        A[m : 2 * m, -1] = Lambda_inv @ p.F_ext
        z = (expm(A * horizon.dt) @ np.r_[z, 1.0])[:-1]
        out.append(z)
    return np.array(out)


def test_prediction_matches_matrix_exponential(rng):
    problem = fr3_like_problem(rng, F=np.array([5.0, -3, 2, 0.3, 0.1, -0.05]))
    horizon = prepare(problem)
    assert np.sqrt(horizon.v_ref.max()) * horizon.dt > 2.8  # past RK4's stability limit
    v = horizon.v_ref * rng.uniform(0.5, 2.0, horizon.v_ref.shape)
    xi = rng.uniform(0.05, 2.5, v.shape)
    exact = _expm_prediction(horizon, v, xi)
    got = predict(horizon, v, xi)
    assert np.abs(got - exact).max() <= 1e-9 * max(1.0, np.abs(exact).max())


def test_reference_plan_settles_to_static_offset(rng):
    F = np.array([6.0, 0, 0, 0, 0, 0])
    problem = fr3_like_problem(rng, N=200, F=F)
    problem = OcpProblem(**{**problem.__dict__, "T": 20.0, "K_ref": np.repeat(
        problem.K_ref[:1], 201, axis=0)})
    horizon = prepare(problem)
    z = predict(horizon, horizon.v_ref, problem.xi_ref)
    assert np.allclose(z[-1], horizon.target, atol=1e-8)
    assert horizon.target[0] == pytest.approx(6.0 / problem.K_ref[0][0, 0])
