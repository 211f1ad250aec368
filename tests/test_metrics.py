"""Figures of merit on synthetic traces."""

import numpy as np
import pytest

from vicmpc.common.metrics import envelope, error_summary, push_summary, stiffness_deviation


def _trace(T=1001):
    t = np.linspace(0, 10, T)
    x = np.zeros((T, 6))
    x[:, 0] = 0.01 * np.exp(0.1 * t) * np.sin(5 * t)
    K_ref = np.repeat(np.diag([100.0, 200, 200, 50, 50, 50])[None], T, axis=0)
    K_d = K_ref.copy()
    K_d[:, 0, 0] *= 1.1
    K_d[:, 0, 1] = K_d[:, 1, 0] = 5.0
    F = np.zeros((T, 6))
    F[(t >= 2) & (t < 8), 0] = 10.0
    return {"t": t, "x_err": x, "K_ref": K_ref, "K_d": K_d, "F_ext": F, "F_ext_hat": 0.8 * F}


def test_envelope_and_error():
    tr = _trace()
    env = envelope(tr, 2.0)
    assert len(env) == 5 and env[-1] > env[0]
    assert error_summary(tr, 8.0)["position_max"] == pytest.approx(
        np.abs(tr["x_err"][tr["t"] >= 8.0, 0]).max())


def test_stiffness_deviation():
    dev = stiffness_deviation(_trace(), 0.0)
    assert dev["rel_diag_max"] == pytest.approx(0.1)
    assert dev["rel_diag_mean_per_axis"][1] == 0.0
    assert dev["offdiag_over_diag_max"] == pytest.approx(5.0 / 200.0)


def test_push_summary_compares_displacement_to_k_inverse_f():
    tr = _trace()
    tr["x_err"][:, 0] = tr["F_ext_hat"][:, 0] / 100.0
    rows = push_summary(tr, [{"start": 2.0, "duration": 6.0}])
    axis = rows[0]["axes"][0]
    assert axis["axis"] == 0
    assert axis["F_hat_over_F"] == pytest.approx(0.8)
    assert axis["displacement_over_expected_F_hat"] == pytest.approx(1.0)
    assert axis["displacement_over_expected_F"] == pytest.approx(0.8)
