"""The sampled modal oscillator (common/sampled_oscillator.py): the cap against its matrix and
against MuJoCo, and the scenarios' cap against the gain that was unstable."""

import numpy as np
import pytest

from vicmpc.common.plant import MujocoPlant
from vicmpc.common.sampled_oscillator import sampled_cap, sampled_v_max
from vicmpc.common.scenarios import make_scenario

from .support import H


def _roots(v, xi, h=H):
    """The eigenvalues of the sampled oscillator, from its update written out."""
    w = np.sqrt(v)
    A = np.array([[1 - h * h * v, h * (1 - 2 * xi * w * h)], [-h * v, 1 - 2 * xi * w * h]])
    return np.linalg.eigvals(A)


def spectral_radius(v, xi, h=H):
    return float(np.abs(_roots(v, xi, h)).max())


@pytest.mark.parametrize("xi", [0.0, 0.01, 0.7071, 1.0, 3.0, 10.0])
@pytest.mark.parametrize("margin", [0.0, 0.1, 0.5])
def test_the_cap_is_where_a_root_reaches_minus_r(xi, margin):
    cap, r = sampled_cap(xi, H, margin), 1 - margin
    assert _roots(cap * 0.999, xi).real.min() > -r
    assert _roots(cap * 1.001, xi).real.min() < -r
    if margin > 0 and xi > 0:
        assert spectral_radius(cap, xi, H) < 1.0


def test_the_cap_falls_as_damping_rises_so_xi_max_bounds_every_xi():
    xi = np.linspace(0.0, 10.0, 201)
    caps = sampled_cap(xi, H, 0.1)
    assert np.all(np.diff(caps) < 0)
    assert sampled_v_max(H, 3.0, 0.1) == pytest.approx(caps[np.searchsorted(xi, 3.0)])


def _mujoco_oscillator(mass1d, v, xi, steps):
    """|x| over ``steps`` periods of the 10 kg slide under τ = −M (v x + 2ξ√v ẋ), the command
    computed from each period's state and held over it, as the loop does."""
    plant = MujocoPlant(mass1d, np.array([0.01]), friction=False)
    state, peak = plant.state(), []
    for _ in range(steps):
        tau = -10.0 * (v * state.q + 2 * xi * np.sqrt(v) * state.qd)
        state = plant.step(tau)
        peak.append(abs(state.q[0]))
        if peak[-1] > 1.0:  # diverged (MuJoCo would warn of huge commands next)
            break
    return np.array(peak)


@pytest.mark.parametrize("xi", [0.01, 3.0])
def test_mujoco_holds_the_oscillator_under_the_cap_and_loses_it_past_the_boundary(mass1d, xi):
    assert mass1d.dt == H
    held = _mujoco_oscillator(mass1d, sampled_cap(xi, H, 0.1), xi, 3000)
    lost = _mujoco_oscillator(mass1d, 1.05 * sampled_cap(xi, H, 0.0), xi, 3000)
    assert held[-100:].max() < 1e-3 * 0.01
    assert lost[-1] > 10 * 0.01


def test_the_issues_gain_is_unstable_and_the_scenarios_cap_is_not():
    scenario = make_scenario("paper-fr3-contact")
    bounds = scenario.mpc.bounds
    v_ref = 1143.3  # the wrist slot's v_ref at t = 0 [1/s²]
    assert spectral_radius(bounds.v_max_ratio * v_ref, bounds.xi_max, H) > 1.0
    assert bounds.v_max < bounds.v_max_ratio * v_ref
    assert spectral_radius(bounds.v_max, bounds.xi_max, H) < 1.0
    assert bounds.v_max == sampled_v_max(H, bounds.xi_max, scenario.safety.stability_margin)
