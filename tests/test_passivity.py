"""The passivity monitor: its terms against an independent recomputation from the trace, the
energy balance over closed-loop runs, and what a strategy switch is booked as."""

import numpy as np
import pytest

from vicmpc.common.loopcore import LoopCore, make_strategy
from vicmpc.common.passivity import PASSIVITY_FIELDS, PassivityMonitor
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.simulator import run
from vicmpc.common.trace import TICK_FIELDS

from .conftest import ClosedLoop


def test_every_field_is_in_the_trace():
    assert set(PASSIVITY_FIELDS) <= set(TICK_FIELDS)


def test_terms_of_one_tick(rng):
    monitor = PassivityMonitor(dt=1e-3)
    m = 3
    A = rng.normal(size=(m, m))
    Lambda, K0, D = A @ A.T + np.eye(m), 100.0 * np.eye(m), 5.0 * np.eye(m)
    K1 = K0 + np.diag([10.0, 0.0, -4.0])
    x, xd, F = rng.normal(size=m), rng.normal(size=m), rng.normal(size=m)
    monitor.update(x, xd, Lambda, K0, D, F)
    assert monitor.stiffness_energy == 0.0  # the first tick has no previous gains
    monitor.update(x, xd, Lambda, K1, D, F)
    step = 0.5 * (10.0 * x[0] ** 2 - 4.0 * x[2] ** 2)
    assert monitor.stiffness_energy == pytest.approx(step, rel=1e-12)
    assert monitor.stiffness_power == pytest.approx(step / 1e-3, rel=1e-12)
    assert monitor.stiffness_energy_injected == pytest.approx(max(step, 0.0), abs=1e-15)
    assert monitor.storage == pytest.approx(0.5 * xd @ Lambda @ xd + 0.5 * x @ K1 @ x)
    assert monitor.dissipated_energy == pytest.approx(1e-3 * 5.0 * xd @ xd)  # one period
    assert monitor.port_energy == pytest.approx(1e-3 * xd @ F)
    assert monitor.switch_energy == 0.0


def _balance(trace):
    change = trace["storage"] - trace["storage"][0]
    explained = trace["stiffness_energy"] + trace["port_energy"] - trace["dissipated_energy"]
    return change - explained


@pytest.mark.slow
@pytest.mark.parametrize("name, strategy", [("paper-1dof", "naive"), ("paper-1dof", "constant"),
                                            ("paper-fr3", "naive")])
def test_energy_balance_closes_over_a_run(name, strategy):
    """V(T) − V(0) = Σ ½x̃ᵀΔK_d x̃ + ∫x̃̇ᵀF̂ − ∫x̃̇ᵀD_d x̃̇ up to the sampled-data loop's own
    discretisation: the stiffness jumps are booked exactly (recomputed here from K_d and x̃),
    the period terms by the rectangle rule, and the remainder — a torque held over a 1 ms
    plant step, Λ(q) drifting within it — stays below 1 % of the energy exchanged (largest
    storage + dissipated + Σ|jumps|) on these frictionless plants, whether the stiffness
    varies (naive) or not (constant)."""
    trace = run(make_scenario(name), strategy, duration=3.0).trace
    x, K, dt = trace["x_err"], trace["K_d"], 1e-3
    steps = 0.5 * np.einsum("ki,kij,kj->k", x[1:], K[1:] - K[:-1], x[1:])
    np.testing.assert_allclose(trace["stiffness_energy"][1:], np.cumsum(steps),
                               rtol=1e-9, atol=1e-12)
    power = np.einsum("ki,kij,kj->k", trace["xd_err"], trace["D_d"], trace["xd_err"])
    np.testing.assert_allclose(trace["dissipated_energy"][1:], dt * np.cumsum(power[:-1]),
                               rtol=1e-9, atol=1e-15)
    exchanged = trace["storage"].max() + trace["dissipated_energy"][-1] + np.abs(steps).sum()
    assert np.abs(_balance(trace)).max() < 1e-2 * exchanged
    if strategy == "naive":  # the term the balance is about is not negligible here
        assert np.abs(steps).sum() > 0.1 * exchanged


def test_a_switch_books_its_step():
    scenario = make_scenario("paper-fr3-contact")
    core = LoopCore(scenario, make_strategy("constant", scenario))
    loop = ClosedLoop(core, scenario)
    loop.run(1.5)  # pushed since 1 s; K_ref,yy has moved by 100 sin(1.5) N/m from K_ref(0)
    before = core.monitor.stiffness_energy
    core.switch(make_strategy("naive", scenario, current=core.gains))
    steps = []
    loop.run(0.002, lambda c, t: steps.append(c.monitor.step))
    assert steps[0] > 0.0 and core.monitor.switch_energy == pytest.approx(steps[0], rel=1e-12)
    assert core.monitor.stiffness_energy == pytest.approx(before + sum(steps), rel=1e-9)
