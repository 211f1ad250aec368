"""The exact modal step equals the matrix exponential, in every damping regime."""

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from vicmpc.common.oscillator import modal_step_np, transition_ca, transition_np

CASES = [
    (15000.0, 0.707, 1 / 26),  # the FR3's stiffest mode at the paper's Δt
    (1.2, 0.0456, 0.1),  # scenario A
    (100.0, 1.0, 0.04),  # critically damped
    (100.0, 1.0 + 1e-7, 0.04),  # just over
    (100.0, 3.0, 0.04),  # overdamped
    (1e6, 3.0, 0.4),  # large exponents
    (50.0, 0.01, 0.05),
]


@pytest.mark.parametrize(("v", "xi", "dt"), CASES)
def test_transition_equals_expm(v, xi, dt):
    A = np.array([[0.0, 1.0], [-v, -2 * xi * np.sqrt(v)]])
    exact = expm(A * dt)
    got = np.array(transition_np(v, xi, dt)).reshape(2, 2)
    assert np.abs(got - exact).max() <= 1e-12 * max(1.0, np.abs(exact).max())


@pytest.mark.parametrize(("v", "xi", "dt"), CASES)
def test_casadi_and_numpy_agree(v, xi, dt):
    sv, sxi = ca.SX.sym("v"), ca.SX.sym("xi")
    f = ca.Function("phi", [sv, sxi], list(transition_ca(sv, sxi, dt)))
    assert np.allclose([float(x) for x in f(v, xi)], transition_np(v, xi, dt), rtol=1e-12,
                       atol=1e-14)


def test_forced_step_converges_to_static_offset():
    eta, rate = np.array([0.0]), np.array([0.0])
    for _ in range(200):
        eta, rate = modal_step_np(eta, rate, np.array([400.0]), np.array([0.7]),
                                  np.array([8.0]), 0.01)
    assert eta[0] == pytest.approx(8.0 / 400.0, rel=1e-9)
    assert abs(rate[0]) < 1e-9
