"""The loop's last-line torque guards."""

import numpy as np

from vicmpc.common.guards import TorqueGuard


def _guard():
    return TorqueGuard(tau_max=np.array([87.0, 12.0]), rate_max=1000.0, dt=1e-3,
                       last=np.zeros(2))


def test_rate_limit_ramps_a_step():
    guard = _guard()
    outputs = [guard(np.array([5.0, -5.0])) for _ in range(7)]
    assert np.allclose(outputs[0], [1.0, -1.0])
    assert np.allclose(outputs[4], [5.0, -5.0])
    assert np.all(np.abs(np.diff(np.array(outputs), axis=0)) <= 1.0 + 1e-12)
    assert guard.counters.rate_limited == 4


def test_saturation_to_limits():
    guard = _guard()
    for _ in range(200):
        out = guard(np.array([500.0, -500.0]))
    assert np.allclose(out, [87.0, -12.0])
    assert guard.counters.saturated == 200


def test_non_finite_command_holds_last_safe_torque():
    guard = _guard()
    guard(np.array([0.5, 0.5]))
    out = guard(np.array([np.nan, 1.0]))
    assert np.allclose(out, [0.5, 0.5])
    assert guard.counters.non_finite == 1
    out = guard(np.array([np.inf, 0.0]))
    assert np.allclose(out, [0.5, 0.5]) and guard.counters.non_finite == 2
