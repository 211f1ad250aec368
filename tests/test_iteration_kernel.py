"""The compiled interior-point iteration equals its formulas written out with numpy."""

import numpy as np
import pytest

from vicmpc.common.horizon import prepare
from vicmpc.common.solvers import native as native_code
from vicmpc.common.solvers.boundary import KKT, STEP
from vicmpc.common.solvers.condensed import scaled_plan
from vicmpc.common.solvers.iteration_kernel import IterationKernel
from vicmpc.common.solvers.kernels import rollout_kernel

from .support.newton_kernel import newton_kernel
from .support.problems import fr3_like_problem

M_DIM, N_STEPS = 6, 8


def _fraction_to_boundary(distance, step, tau):
    falling = step < 0
    if not falling.any():
        return 1.0
    return min(1.0, float((tau * distance[falling] / -step[falling]).min()))


#: (compiled, native Newton step): iteration.c, CasADi's generated C, CasADi's virtual machine
KERNELS = {"native": (True, True), "generated": (True, False), "virtual": (False, False)}


@pytest.fixture(scope="module", params=list(KERNELS))
def setup(request):
    compiled, native = KERNELS[request.param]
    if native and not native_code.available(M_DIM):
        pytest.skip("no C compiler for iteration.c")
    rng = np.random.default_rng(5)
    horizon = prepare(fr3_like_problem(rng, N=N_STEPS, F=rng.normal(size=M_DIM)))
    plan = scaled_plan(horizon)
    n = 2 * M_DIM
    lower = np.concatenate([plan.lower.ravel(), -np.ones(n)])
    upper = np.concatenate([plan.upper.ravel(), np.ones(n)])
    weight, centre = rng.uniform(0.5, 2.0, plan.weight.size), plan.centre.ravel()
    kernel = IterationKernel(M_DIM, N_STEPS, compiled, native)
    assert kernel.native == native
    kernel.load(horizon, plan.scale, lower, upper, weight, centre)
    x = np.hstack([rng.uniform(0.5, 2.0, (N_STEPS, M_DIM)),
                   rng.uniform(0.3, 1.2, (N_STEPS, M_DIM))])
    kernel.w[:] = np.concatenate([x.ravel(), rng.uniform(-0.9, 0.9, n)])
    kernel.y[:] = 1e-3 * rng.normal(size=n)  # small: the system is convex
    kernel.zl[:], kernel.zu[:] = rng.uniform(0.01, 1.0, (2, kernel.w.size))
    kernel.evaluate()
    return horizon, plan, kernel, lower, upper, weight, centre, compiled


def _numpy_newton(setup, mu, delta):
    """The Newton step of the barrier problem assembled in numpy, solved by the Riccati
    kernel of :mod:`riccati` (tested against a dense solve in ``test_riccati``)."""
    horizon, plan, kernel, lower, upper, weight, centre, compiled = setup
    nk = newton_kernel(M_DIM, N_STEPS, compiled)
    nk.load(horizon, plan.scale)
    nx = kernel.weight.size
    w, y, zl, zu = kernel.w, kernel.y, kernel.zl, kernel.zu
    eps = horizon.problem.eps
    nk.x[:] = w[:nx].reshape(N_STEPS, -1)
    nk.lam_N[:] = y / eps
    nk.derivatives()
    c = (nk.z_N - horizon.target) / eps - w[nx:]
    d_lower, d_upper = w - lower, upper - w
    sigma = zl / d_lower + zu / d_upper
    barrier_gradient = mu / d_upper - mu / d_lower
    grad_cost = 2 * weight * (w[:nx] - centre)
    r_s = barrier_gradient[nx:] - y
    nk.R[:] = (2 * weight + sigma[:nx] + delta).reshape(N_STEPS, -1)
    nk.r[:] = (grad_cost + barrier_gradient[:nx]).reshape(N_STEPS, -1)
    nk.P_N[:] = sigma[nx:] / eps**2
    nk.p_N[:] = (y + sigma[nx:] * c + r_s) / eps
    pivot = nk.solve()
    dw = np.concatenate([nk.dx.ravel(), nk.dz_N / eps + c])
    return {
        "c": c, "pivot": pivot, "dw": dw, "dy": sigma[nx:] * dw[nx:] + r_s,
        "dzl": mu / d_lower - zl - zl / d_lower * dw,
        "dzu": mu / d_upper - zu + zu / d_upper * dw,
        "slope": float(np.concatenate([nk.r.ravel(), r_s + y]) @ dw),
        "grad": np.concatenate([grad_cost + nk.gradient.ravel(), -y]),
    }


def test_evaluate_gives_the_residual_and_the_kkt_scalars(setup):
    horizon, plan, kernel, lower, upper, weight, centre, _ = setup
    expected = _numpy_newton(setup, 0.0, 0.0)
    w, zl, zu = kernel.w, kernel.zl, kernel.zu
    assert np.allclose(kernel.c, expected["c"], rtol=1e-10, atol=1e-12)
    products = np.concatenate([zl * (w - lower), zu * (upper - w)])
    values = dict(zip(KKT.fields, kernel.kkt, strict=True))
    assert values["stationarity"] == pytest.approx(np.abs(expected["grad"] - zl + zu).max())
    assert values["feasibility"] == pytest.approx(np.abs(expected["c"]).max())
    assert values["theta"] == pytest.approx(np.abs(expected["c"]).sum())
    assert values["product_min"] == pytest.approx(products.min())
    assert values["product_max"] == pytest.approx(products.max())
    assert values["multiplier_sum"] == pytest.approx(zl.sum() + zu.sum() + np.abs(kernel.y).sum())
    nx = weight.size
    assert values["objective"] == pytest.approx(weight @ (w[:nx] - centre) ** 2)


@pytest.mark.parametrize("mu, delta", [(1e-2, 0.0), (1e-6, 0.5)])
def test_newton_equals_the_numpy_step(setup, mu, delta):
    kernel = setup[2]
    expected = _numpy_newton(setup, mu, delta)
    tau = 0.99
    pivot = kernel.newton(mu, delta, tau)
    assert pivot == pytest.approx(expected["pivot"], rel=1e-9)
    for name in ("dw", "dy", "dzl", "dzu"):
        assert np.allclose(getattr(kernel, name), expected[name], rtol=1e-8, atol=1e-10), name
    info = dict(zip(STEP.fields, kernel.step_info, strict=True))
    assert info["slope"] == pytest.approx(expected["slope"], rel=1e-8)
    d_lower, d_upper = kernel.w - kernel.lower, kernel.upper - kernel.w
    alpha_primal = min(_fraction_to_boundary(d_lower, expected["dw"], tau),
                       _fraction_to_boundary(d_upper, -expected["dw"], tau))
    alpha_dual = min(_fraction_to_boundary(kernel.zl, expected["dzl"], tau),
                     _fraction_to_boundary(kernel.zu, expected["dzu"], tau))
    assert info["alpha_primal"] == pytest.approx(alpha_primal, rel=1e-9)
    assert info["alpha_dual"] == pytest.approx(alpha_dual, rel=1e-9)


MOVES = ("dw", "dy", "dzl", "dzu")


def test_again_reuses_the_factors_for_another_mu_and_residual(setup):
    kernel = setup[2]
    kernel.newton(1e-6, 0.5, 0.99)
    step = {name: getattr(kernel, name).copy() for name in MOVES}
    kernel.again(1e-2, 0.99, kernel.c)  # the system's matrix does not depend on μ
    for name, value in step.items():  # the Newton step is kept apart from the correction
        assert np.array_equal(value, getattr(kernel, name)), name
    again = dict(zip(MOVES, (move.copy() for move in kernel.correction), strict=True))
    again_alphas = kernel.correction_info[2:].copy()
    kernel.newton(1e-2, 0.5, 0.99)
    for name, value in again.items():
        assert np.allclose(value, getattr(kernel, name), rtol=1e-9, atol=1e-12), name
    assert np.allclose(again_alphas, kernel.step_info[2:], rtol=1e-9)
    # a corrected residual moves only the terminal part of the system
    kernel.again(1e-2, 0.99, kernel.c + 0.1)
    assert not np.allclose(kernel.correction[0], again["dw"])


def test_accept_moves_the_iterate_and_keeps_the_multipliers_near_central(setup):
    kernel = setup[2]
    saved = [a.copy() for a in (kernel.w, kernel.y, kernel.zl, kernel.zu)]
    try:
        kernel.newton(1e-2, 0.5, 0.99)
        alpha, alpha_dual, mu = 0.5, 0.25, 1e-2
        kernel.w_trial[:] = kernel.w + alpha * kernel.dw
        w, y, zl, zu = (a.copy() for a in (kernel.w_trial, kernel.y, kernel.zl, kernel.zu))
        dzl = kernel.dzl.copy()
        dzl[0] = -1e30  # far below μ / distance: clamped to μ / (κ distance)
        kernel.dzl[:] = dzl
        kernel.accept(alpha, alpha_dual, mu)
        assert np.array_equal(kernel.w, w)
        assert np.allclose(kernel.y, y + alpha * kernel.dy)
        central_l, central_u = mu / (w - kernel.lower), mu / (kernel.upper - w)
        expected_l = np.clip(zl + alpha_dual * dzl, central_l / 1e10, 1e10 * central_l)
        expected_u = np.clip(zu + alpha_dual * kernel.dzu, central_u / 1e10, 1e10 * central_u)
        assert np.allclose(kernel.zl, expected_l, rtol=1e-14)
        assert np.allclose(kernel.zu, expected_u, rtol=1e-14)
        assert kernel.zl[0] == pytest.approx(central_l[0] / 1e10)
    finally:  # the module's kernel is shared by the other tests
        for array, value in zip((kernel.w, kernel.y, kernel.zl, kernel.zu), saved, strict=True):
            array[:] = value
        kernel.evaluate()


def test_trial_gives_the_barrier_function_and_the_violation(setup):
    horizon, plan, kernel, lower, upper, weight, centre, compiled = setup
    nx = weight.size
    w = kernel.w.copy()
    kernel.w_trial[:] = w
    phi, theta = kernel.trial(1e-3)
    rollout = rollout_kernel(M_DIM, N_STEPS, compiled)
    rollout.load(horizon)
    z_N = rollout.final(w[:nx].reshape(N_STEPS, -1) * plan.scale)
    c = (z_N - horizon.target) / horizon.problem.eps - w[nx:]
    barrier = weight @ (w[:nx] - centre) ** 2 - 1e-3 * np.log((w - lower) * (upper - w)).sum()
    assert phi == pytest.approx(barrier, rel=1e-10)
    objective, log_barrier = kernel.trial_values[2:]
    assert objective == pytest.approx(weight @ (w[:nx] - centre) ** 2, rel=1e-12)
    assert objective + 1e-3 * log_barrier == phi  # φ_μ for any μ from the two parts
    assert theta == pytest.approx(np.abs(c).sum(), rel=1e-9)
    assert np.allclose(kernel.c_trial, c, rtol=1e-9, atol=1e-12)
    kernel.w_trial[0] = lower[0] - 1e-3  # outside a bound: no barrier value
    assert kernel.trial(1e-3)[0] == np.inf
