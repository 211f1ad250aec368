"""The compiled rollout kernel equals the exact prediction; buffers are checked when bound."""

import numpy as np

from vicmpc.common.horizon import predict, prepare
from vicmpc.common.solvers.kernels import rollout_kernel

from .support.problems import fr3_like_problem


def test_final_state_matches_the_exact_prediction():
    rng = np.random.default_rng(11)
    horizon = prepare(fr3_like_problem(rng, N=10, F=rng.normal(size=6)))
    for compiled in (True, False):
        kernel = rollout_kernel(6, 10, compiled)
        kernel.load(horizon)
        u = np.hstack([horizon.v_ref, horizon.problem.xi_ref]) * rng.uniform(0.8, 1.2, (10, 12))
        z_exact = predict(horizon, u[:, :6], u[:, 6:])[-1]
        assert np.allclose(kernel.final(u), z_exact, rtol=1e-12, atol=1e-15)


def test_plan_final_is_the_exact_prediction_and_a_copy():
    rng = np.random.default_rng(12)
    horizon = prepare(fr3_like_problem(rng, N=10, F=rng.normal(size=6)))
    kernel = rollout_kernel(6, 10)
    kernel.load(horizon)
    v, xi = horizon.v_ref * 1.1, horizon.problem.xi_ref * 0.9
    z = kernel.plan_final(v, xi)
    assert np.allclose(z, predict(horizon, v, xi)[-1], rtol=1e-12, atol=1e-15)
    kernel.final(np.hstack([horizon.v_ref, horizon.problem.xi_ref]))
    assert np.allclose(z, predict(horizon, v, xi)[-1], rtol=1e-12, atol=1e-15)
