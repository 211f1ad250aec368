"""The OCP's problem layout, preparation and exact prediction (eq. 10–13)."""

import json

import numpy as np
import pytest
from scipy.linalg import expm

from vicmpc.common.errors import ProblemError
from vicmpc.common.ocp import OcpBounds, OcpProblem, initial_guess, predict, prepare
from vicmpc.common.solvers import make_solver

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


def test_json_round_trip(rng):
    problem = fr3_like_problem(rng)
    again = OcpProblem.from_dict(json.loads(json.dumps(problem.to_dict())))
    for key in ("Lambda", "z0", "F_ext", "K_ref", "w", "xi_ref", "eps"):
        assert np.array_equal(getattr(again, key), getattr(problem, key))
    assert again.T == problem.T and again.eta == problem.eta and again.N == 26


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"z0": [0.0] * 11}, "z0 has shape"),
        ({"Lambda": -np.eye(6)}, "Lambda is not positive definite"),
        ({"F_ext": [np.nan] + [0.0] * 5}, "non-finite"),
        ({"T": 0.0}, "positive horizon"),
        ({"eps": np.zeros(12)}, "eps > 0"),
    ],
)
def test_invalid_problems_are_refused(rng, change, message):
    base = fr3_like_problem(rng).to_dict()
    base.update({k: np.asarray(v).tolist() if not np.isscalar(v) else v
                 for k, v in change.items()})
    with pytest.raises(ProblemError, match=message):
        OcpProblem.from_dict(base)


def test_non_spd_reference_names_the_step(rng):
    base = fr3_like_problem(rng).to_dict()
    base["K_ref"][7] = (-np.eye(6)).tolist()
    with pytest.raises(ProblemError, match=r"K_ref\[7\] is not positive definite"):
        OcpProblem.from_dict(base)


def test_unknown_and_inconsistent_fields(rng):
    base = fr3_like_problem(rng).to_dict()
    with pytest.raises(ProblemError, match="unknown problem fields"):
        OcpProblem.from_dict({**base, "horizon": 3})
    with pytest.raises(ProblemError, match="needs N\\+1"):
        OcpProblem.from_dict({**base, "N": 30})


def test_warm_start_shifts_by_elapsed_steps(rng):
    from vicmpc.common.ocp import make_solution

    first = prepare(fr3_like_problem(rng))
    v = first.v_ref * (1 + np.arange(26)[:, None] / 100)
    previous = make_solution(first, v, first.problem.xi_ref, converged=True, status="ok",
                             solver="test", iterations=1, wall_s=0.0)
    later = OcpProblem(**{**first.problem.__dict__, "t0": 2 * first.dt})
    v0, _ = initial_guess(prepare(later), previous)
    assert np.allclose(v0[:24], np.clip(v[2:], None, None))
    assert np.allclose(v0[24:], v[-1])


def test_the_first_bad_reference_step_is_named_with_its_fault(rng):
    base = fr3_like_problem(rng).to_dict()
    asymmetric = np.eye(6) * 100.0
    asymmetric[0, 1] = 1.0
    base["K_ref"][4] = asymmetric.tolist()
    base["K_ref"][9] = (-np.eye(6)).tolist()
    with pytest.raises(ProblemError, match=r"K_ref\[4\] is not symmetric: every K_ref"):
        OcpProblem.from_dict(base)
    base["K_ref"][4] = (np.eye(6) * 100.0).tolist()
    with pytest.raises(ProblemError, match=r"K_ref\[9\] is not positive definite"):
        OcpProblem.from_dict(base)
    base["Lambda"][2][3] += 1e-3  # Λ alone: named without an index
    with pytest.raises(ProblemError, match=r"^Lambda is not symmetric$"):
        OcpProblem.from_dict(base)


def test_v_max_caps_the_box_where_it_binds_and_nowhere_else(rng):
    base = fr3_like_problem(rng)
    free = prepare(base)
    cap = float(np.median(free.v_upper))  # binds on some slots only
    capped = prepare(OcpProblem(**{**base.__dict__, "bounds": OcpBounds(v_max=cap)}))
    np.testing.assert_allclose(capped.v_upper, np.minimum(free.v_upper, cap), rtol=1e-12)
    assert np.all(capped.v_lower <= capped.v_upper)
    loose = free.v_upper < cap
    assert loose.any() and not loose.all()
    assert np.array_equal(capped.v_upper[loose], free.v_upper[loose])  # bitwise unchanged
    assert np.array_equal(capped.v_lower[loose], free.v_lower[loose])
    again = OcpProblem.from_dict(json.loads(json.dumps(
        OcpProblem(**{**base.__dict__, "bounds": OcpBounds(v_max=cap)}).to_dict())))
    assert again.bounds.v_max == cap and "v_max" not in base.to_dict()["bounds"]


@pytest.mark.parametrize("solver", ["fast", "reference"])
def test_solvers_keep_v_under_the_cap(rng, solver):
    base = fr3_like_problem(rng, F=np.array([4.0, 0, 0, 0, 0, 0.05]))
    cap = 0.8 * float(prepare(base).v_ref[:, -1].min())  # under the reference itself
    problem = OcpProblem(**{**base.__dict__, "bounds": OcpBounds(v_max=cap)})
    solution = make_solver(solver, max_wall_s=30.0).solve(prepare(problem))
    assert solution.v.max() <= cap * (1 + 1e-9)
    assert solution.v[:, -1].max() >= 0.99 * cap  # the cap binds: the cost pulls to v_ref
