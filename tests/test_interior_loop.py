"""One start's iterations (common/solvers/interior_loop.py): the inertia correction's δ.

The Newton step through the compiled kernel is checked in tests/test_native.py and
tests/test_solvers_interior.py; here ``_factor``'s rule alone, on a system whose failing
pivot is its smallest eigenvalue (what a Cholesky of A + δI lacks to succeed)."""

import numpy as np
import pytest

from vicmpc.common.solvers.interior_loop import _factor


class _Eigen:
    """``newton(μ, δ, τ)`` of a symmetric A: the smallest eigenvalue of A + δI (> 0: factored)."""

    def __init__(self, lowest: float):
        self.lowest = lowest
        self.deltas: list[float] = []

    def newton(self, mu: float, delta: float, tau: float) -> float:
        self.deltas.append(delta)
        return self.lowest + delta


def test_a_positive_system_takes_no_correction_and_a_small_last_one_is_forgotten():
    system = _Eigen(1.0)
    assert _factor(system, 0.1, 0.0) == 0.0 and system.deltas == [0.0]
    system = _Eigen(1.0)
    assert _factor(system, 0.1, 1e-9) == 0.0  # below 1e-8: start from no correction


@pytest.mark.parametrize("lowest", [-1e-6, -0.3, -40.0, -1e6])
def test_delta_grows_by_what_the_failed_pivot_lacks_and_at_least_doubles(lowest):
    system = _Eigen(lowest)
    delta = _factor(system, 0.1, 0.0)
    assert delta > -lowest  # the system it returns with is factored
    tried = system.deltas
    for before, after in zip(tried, tried[1:], strict=False):
        lacking = 1.25 * -(lowest + before)
        assert after >= max(2.0 * before, before + lacking, 1e-8) - 1e-15
    assert len(tried) <= 3  # by what it lacks: one step past the first failure


def test_the_next_iteration_starts_from_a_third_of_the_last_correction():
    system = _Eigen(-2.0)
    assert _factor(system, 0.1, 30.0) == 10.0 and system.deltas == [10.0]
    system = _Eigen(-20.0)
    delta = _factor(system, 0.1, 30.0)
    assert system.deltas[0] == 10.0 and delta > 20.0


def test_a_system_no_delta_mends_ends_past_1e20_instead_of_looping():
    system = _Eigen(-np.inf)
    assert _factor(system, 0.1, 0.0) > 1e20
