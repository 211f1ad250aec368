"""iteration.c computes the Newton step and its re-solve exactly as CasADi's generated code."""

import numpy as np
import pytest

from vicmpc.common.horizon import prepare
from vicmpc.common.ocp import OcpProblem
from vicmpc.common.solvers import native as native_code
from vicmpc.common.solvers.condensed import scaled_plan
from vicmpc.common.solvers.iteration_kernel import IterationKernel

from .support.problems import fr3_like_problem

pytestmark = pytest.mark.skipif(not native_code.available(6), reason="no C compiler")

MOVES = ("dw", "dy", "dzl", "dzu")


def _problem(rng, m: int, N: int) -> OcpProblem:
    """An FR3-like problem for m = 6, else a random one of task dimension m."""
    if m == 6:
        return fr3_like_problem(rng, N=N, F=rng.normal(size=m))
    A = np.eye(m) + 0.3 * rng.normal(size=(m, m))
    t = np.arange(N + 1) / N
    K_ref = np.array([np.diag(200 + 50 * np.sin(2 * s + np.arange(m))) for s in t])
    return OcpProblem(Lambda=A @ A.T + 0.5 * np.eye(m), z0=0.01 * rng.normal(size=2 * m),
                      F_ext=rng.normal(size=m), K_ref=K_ref, T=1.0, w=np.ones(m), eta=1400.0,
                      xi_ref=np.sqrt(0.5), eps=1e-3 * np.ones(2 * m))


def _loaded(m: int, N: int, costate: float, seed: int, xi, compiled: bool, native: bool):
    """A kernel loaded with a random problem and iterate (the same for the same seed)."""
    rng = np.random.default_rng(seed)
    horizon = prepare(_problem(rng, m, N))
    plan = scaled_plan(horizon)
    n = 2 * m
    lower = np.concatenate([plan.lower.ravel(), -np.ones(n)])
    upper = np.concatenate([plan.upper.ravel(), np.ones(n)])
    weight = rng.uniform(0.5, 2.0, plan.weight.size)
    x = np.hstack([rng.uniform(0.5, 2.0, (N, m)),
                   rng.uniform(0.3, 1.2, (N, m)) if xi is None else np.full((N, m), xi)])
    w = np.concatenate([x.ravel(), rng.uniform(-0.9, 0.9, n)])
    y = costate * rng.normal(size=n)
    zl, zu = rng.uniform(0.01, 1.0, (2, w.size))
    kernel = IterationKernel(m, N, compiled, native)
    kernel.load(horizon, plan.scale, lower, upper, weight, plan.centre.ravel())
    kernel.w[:], kernel.y[:], kernel.zl[:], kernel.zu[:] = w, y, zl, zu
    kernel.evaluate()
    return kernel


def _kernels(m: int, N: int, costate: float, seed: int = 3, xi=None):
    """The native and the generated kernel loaded with the same problem and iterate; a large
    ``costate`` (terminal multipliers) makes the Newton system non-convex."""
    kernels = [_loaded(m, N, costate, seed, xi, True, native) for native in (True, False)]
    assert [kernel.native for kernel in kernels] == [True, False]
    return kernels


def _close(a, b, name):
    assert np.allclose(a, b, rtol=1e-11, atol=1e-13 * max(1.0, np.abs(b).max())), name


@pytest.mark.parametrize("xi", [0.4, 1.0, 1.7, None],
                         ids=["oscillatory", "near-critical", "overdamped", "mixed"])
def test_evaluate_and_trial_equal_the_generated_code(xi):
    """Every regime of the exact step (ξ = 1 is the near-critical series)."""
    native, generated = _kernels(6, 12, costate=1.0, xi=xi)
    for ours, theirs, name in zip(native.blocks, generated.blocks, ("Phi", "B", "Huu", "Huz"),
                                  strict=True):
        _close(ours, theirs, name)
    _close(native.c, generated.c, "c")
    _close(native.kkt, generated.kkt, "kkt")
    for kernel in (native, generated):
        kernel.w_trial[:] = kernel.w + 1e-3
    values = [kernel.trial(1e-2) for kernel in (native, generated)]
    assert values[0] == pytest.approx(values[1], rel=1e-12)
    _close(native.trial_values, generated.trial_values, "trial_values")
    _close(native.c_trial, generated.c_trial, "c_trial")
    for kernel in (native, generated):  # outside a bound there is no barrier value
        kernel.w_trial[0] = kernel.lower[0] - 1e-3
    assert native.trial(1e-2)[0] == generated.trial(1e-2)[0] == np.inf


@pytest.mark.parametrize("mu, delta", [(1e-1, 0.0), (1e-6, 0.3)])
def test_factor_and_solve_equal_the_generated_code(mu, delta):
    native, generated = _kernels(6, 12, costate=1e-3)
    pivots = [kernel.newton(mu, delta, 0.99) for kernel in (native, generated)]
    assert pivots[0] > 0 and pivots[0] == pytest.approx(pivots[1], rel=1e-12)
    for name in MOVES:
        _close(getattr(native, name), getattr(generated, name), name)
    _close(native.pivots, generated.pivots, "pivots")
    _close(native.step_info, generated.step_info, "step_info")
    for ours, theirs in zip(native.factors, generated.factors, strict=True):
        _close(ours, theirs, "factors")


def test_resolve_equals_the_generated_code():
    native, generated = _kernels(6, 12, costate=1e-3)
    for kernel in (native, generated):
        kernel.newton(1e-4, 0.0, 0.99)
        kernel.again(1e-2, 0.995, kernel.c + 0.05)
    for ours, theirs, name in zip(native.correction, generated.correction, MOVES, strict=True):
        _close(ours, theirs, name)
    _close(native.correction_info, generated.correction_info, "correction_info")
    assert native.correction_info[0] == 0.0  # a re-solve reports no pivot


def test_a_non_convex_system_reports_the_same_failed_pivot():
    native, generated = _kernels(6, 12, costate=1e3)
    pivots = [kernel.newton(1e-3, 0.0, 0.99) for kernel in (native, generated)]
    assert pivots[0] <= 0.0
    assert pivots[0] == pytest.approx(pivots[1], rel=1e-9)
    failed = np.flatnonzero(~(generated.pivots > 0.0))[-1]  # first in the backward recursion
    _close(native.pivots[failed:], generated.pivots[failed:], "pivots from the failure on")
    # the inertia correction's δ makes it convex for both
    delta = 2.0 * -pivots[0]
    while native.newton(1e-3, delta, 0.99) <= 0.0:
        delta *= 2.0
    assert generated.newton(1e-3, delta, 0.99) > 0.0
    for name in MOVES:
        _close(getattr(native, name), getattr(generated, name), name)


@pytest.mark.parametrize("m", [1, 3])
def test_other_task_dimensions(m):
    native, generated = _kernels(m, 7, costate=1e-3, seed=m)
    for kernel in (native, generated):
        kernel.newton(1e-2, 0.0, 0.99)
    for name in MOVES:
        _close(getattr(native, name), getattr(generated, name), name)


def test_arrays_of_the_wrong_type_or_size_are_refused():
    kernel = _kernels(6, 4, costate=1e-3)[0]
    arrays = [kernel.params, kernel.M, kernel.lower, kernel.upper, kernel.weight,
              kernel.centre, kernel.eps, kernel.w, kernel.y, kernel.zl, kernel.zu,
              *kernel.blocks, kernel.c, kernel.mu, kernel.delta, kernel.tau, *kernel.factors,
              kernel.pivots, kernel.dw, kernel.dy, kernel.dzl, kernel.dzu, kernel.step_info]
    native_code.NewtonStep(6, 4, arrays, factor=True)  # the kernel's own arrays are right
    wrong = list(arrays)
    wrong[3] = kernel.upper.astype(np.float32)
    with pytest.raises(ValueError, match="argument 3 of vicmpc_newton must be 60 contiguous "
                                         "float64, got 60 float32"):
        native_code.NewtonStep(6, 4, wrong, factor=True)
    wrong[3] = np.zeros(59)  # one short: the C code would write past it
    with pytest.raises(ValueError, match="argument 3 .* got 59 float64"):
        native_code.NewtonStep(6, 4, wrong, factor=True)
    with pytest.raises(ValueError, match="takes 28 arrays, 27 given"):
        native_code.NewtonStep(6, 4, arrays[:-1], factor=True)


@pytest.fixture
def fresh_build(monkeypatch, tmp_path):
    """An empty kernel cache and no memory of built libraries (restored afterwards)."""
    monkeypatch.setenv("VICMPC_CACHE", str(tmp_path / "cache"))
    native_code._library.cache_clear()
    yield tmp_path
    native_code._library.cache_clear()


def test_a_compiler_refusing_the_machine_flags_gets_the_portable_build(fresh_build, capfd,
                                                                        monkeypatch):
    fussy = fresh_build / "fussy-cc"
    fussy.write_text('#!/bin/sh\ncase "$*" in *-march=native*) echo "no" >&2; exit 1;; esac\n'
                     'exec gcc "$@"\n')
    fussy.chmod(0o755)
    with monkeypatch.context() as patch:
        patch.setenv("CC", str(fussy))
        assert native_code.available(2)
    assert "trying portable flags" in capfd.readouterr().err
    native, generated = _kernels(2, 5, costate=1e-3, seed=11)
    for kernel in (native, generated):
        kernel.newton(1e-2, 0.0, 0.99)
    for name in MOVES:
        _close(getattr(native, name), getattr(generated, name), name)


def test_without_a_compiler_the_iteration_runs_casadis_functions(fresh_build, monkeypatch):
    expected = _loaded(2, 4, 1e-3, 5, None, True, True)
    expected.newton(1e-2, 0.0, 0.99)
    monkeypatch.setenv("CC", str(fresh_build / "no-such-compiler"))
    native_code._library.cache_clear()
    assert not native_code.available(2)
    kernel = _loaded(2, 4, 1e-3, 5, None, True, True)  # asks for native, falls back
    assert not kernel.native
    _close(kernel.kkt, expected.kkt, "kkt")
    kernel.newton(1e-2, 0.0, 0.99)
    for name in MOVES:
        _close(getattr(kernel, name), getattr(expected, name), name)


def _own_loop(loop_in_c: bool, m: int, N: int, count: int):
    from vicmpc.common.solvers.interior import InteriorPointSolver
    from vicmpc.common.solvers.starts import InteriorSettings
    from vicmpc.services.supervisor.bench_problems import closed_loop

    # every start runs, however long the slower Python loop takes
    settings = InteriorSettings(improve_within=1.0)
    solver = InteriorPointSolver(max_wall_s=60.0, settings=settings, loop_in_c=loop_in_c)
    return [solution for _, solution, _ in closed_loop(solver, m, N, count)]


@pytest.mark.parametrize("m, N", [(6, 30), (1, 100)])
def test_the_loop_in_c_takes_the_python_loops_path(m, N):
    """vicmpc_solve makes the same decisions as interior_loop.iterate in Python: the same
    iterations and bit for bit the same plans, through the transient of a closed loop."""
    python, in_c = _own_loop(False, m, N, 8), _own_loop(True, m, N, 8)
    assert [s.iterations for s in in_c] == [s.iterations for s in python]
    assert all(s.found for s in in_c)
    for ours, theirs in zip(in_c, python, strict=True):
        assert np.array_equal(ours.v, theirs.v) and np.array_equal(ours.xi, theirs.xi)
        assert ours.cost == theirs.cost


def test_the_loop_in_c_stops_at_its_limits():
    kernel = _loaded(6, 12, 1e-3, 3, None, True, True)
    start = kernel.w.copy()
    status, iterations, _ = kernel.solve(1e-1, 3, 60.0, 1e-8, 4)
    assert (status, iterations) == ("Maximum_Iterations_Exceeded", 3)
    assert not np.array_equal(kernel.w, start)  # it moved the iterate
    assert kernel.solve(1e-1, 50, -1.0, 1e-8, 4)[0] == "Maximum_WallTime_Exceeded"
    with pytest.raises(ValueError, match="at most 1000 iterations"):
        kernel.solve(1e-1, 1001, 60.0, 1e-8, 4)
