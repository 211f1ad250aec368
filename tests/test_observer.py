"""The momentum observer estimates the external wrench from q, q̇ and the commanded torque."""

import numpy as np
import pytest

from vicmpc.common.scenarios import Push, make_scenario
from vicmpc.common.simulator import run


def _short_push(friction, wrench):
    from dataclasses import replace

    scenario = make_scenario("paper-fr3-contact", friction=friction)
    return replace(scenario, pushes=(Push(0.2, 1.0, np.asarray(wrench, dtype=float)),))


@pytest.mark.parametrize("wrench", [[15.0, 0, 0, 0, 0, 0], [0, -10.0, 5.0, 0.5, 0, 0.2]])
def test_estimate_matches_applied_wrench_without_friction(wrench):
    result = run(_short_push(False, wrench), "naive", duration=1.2)
    t, F, F_hat = result.trace["t"], result.trace["F_ext"], result.trace["F_ext_hat"]
    held = (t > 0.5) & (t < 1.19)
    scale = np.abs(F[held]).max()
    assert np.abs(F_hat[held] - F[held]).max() < 0.02 * scale
    before = t < 0.19
    assert np.abs(F_hat[before]).max() < 0.01 * scale


def test_friction_biases_the_estimate():
    result = run(_short_push(True, [15.0, 0, 0, 0, 0, 0]), "naive", duration=1.2)
    t, F_hat = result.trace["t"], result.trace["F_ext_hat"]
    held = (t > 0.8) & (t < 1.19)
    # friction holds part of the push: the estimate falls short of 15 N but sees most of it
    assert 5.0 < F_hat[held, 0].mean() < 15.0
