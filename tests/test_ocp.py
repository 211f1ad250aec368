"""The OCP's problem layout and bounds (eq. 12–13): PROBLEM.json, its checks, the v cap."""

import json

import numpy as np
import pytest

from vicmpc.common.errors import ProblemError
from vicmpc.common.horizon import prepare
from vicmpc.common.ocp import OcpBounds, OcpProblem
from vicmpc.common.solvers import make_solver

from .support.problems import fr3_like_problem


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
