"""The passivity monitor: its terms against an independent recomputation from the trace, the
energy balance over closed-loop runs (its residual first order in the step, and on the 1-DoF
plant exactly the held loop's own terms), and what a strategy switch is booked as."""

import functools

import numpy as np
import pytest

from vicmpc.common.dynamics import TaskDynamics
from vicmpc.common.loopcore import LoopCore, make_strategy
from vicmpc.common.passivity import PASSIVITY_FIELDS, PassivityMonitor
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.simulator import run
from vicmpc.common.trace import TICK_FIELDS

from .support.closed_loop import ClosedLoop, with_plant_step


def test_every_field_is_in_the_trace():
    assert set(PASSIVITY_FIELDS) <= set(TICK_FIELDS)


def test_terms_of_one_tick(rng):
    monitor = PassivityMonitor(dt=1e-3)
    m = 3
    A = rng.normal(size=(m, m))
    Lambda, K0, D = A @ A.T + np.eye(m), 100.0 * np.eye(m), 5.0 * np.eye(m)
    K1 = K0 + np.diag([10.0, 0.0, -4.0])
    x, xd0, xd1 = rng.normal(size=m), rng.normal(size=m), rng.normal(size=m)
    F0, F1 = rng.normal(size=m), rng.normal(size=m)
    monitor.update(x, xd0, Lambda, K0, D, F0)
    assert monitor.stiffness_energy == 0.0  # the first tick has no previous gains
    assert monitor.dissipated_energy == monitor.port_energy == 0.0  # nor a period behind it
    monitor.update(x, xd1, Lambda, K1, D, F1)
    step = 0.5 * (10.0 * x[0] ** 2 - 4.0 * x[2] ** 2)
    assert monitor.stiffness_energy == pytest.approx(step, rel=1e-12)
    assert monitor.stiffness_power == pytest.approx(step / 1e-3, rel=1e-12)
    assert monitor.stiffness_energy_injected == pytest.approx(max(step, 0.0), rel=1e-12,
                                                               abs=1e-15)
    assert monitor.storage == pytest.approx(0.5 * xd1 @ Lambda @ xd1 + 0.5 * x @ K1 @ x)
    # the period's forces are tick 0's, over the displacement Δt (x̃̇_0 + x̃̇_1)/2
    displacement = 0.5e-3 * (xd0 + xd1)
    assert monitor.dissipated_energy == pytest.approx((D @ xd0) @ displacement, rel=1e-12)
    assert monitor.port_energy == pytest.approx(F0 @ displacement, rel=1e-12)
    assert monitor.dissipation_power == pytest.approx(xd1 @ D @ xd1, rel=1e-12)  # tick 1's
    assert monitor.port_power == pytest.approx(xd1 @ F1, rel=1e-12)
    assert monitor.switch_energy == 0.0


def _quadratic(a, M, b):
    return np.einsum("ki,kij,kj->k", a, M, b)


def _jumps(trace):
    """S_k = ½ x̃_kᵀ (K_d,k − K_d,k−1) x̃_k of ticks 1… (recomputed from the trace) [J]."""
    x, K = trace["x_err"], trace["K_d"]
    return 0.5 * _quadratic(x[1:], K[1:] - K[:-1], x[1:])


def _residual(trace):
    """V(t_k) − V(t_0) − (stiffness + port − dissipated) at each tick [J]."""
    change = trace["storage"] - trace["storage"][0]
    explained = trace["stiffness_energy"] + trace["port_energy"] - trace["dissipated_energy"]
    return change - explained


def _exchanged(trace):
    """The energy a run moves: largest storage + dissipated + Σ|S_k| [J]."""
    return (trace["storage"].max() + abs(trace["dissipated_energy"][-1])
            + np.abs(_jumps(trace)).sum())


@functools.lru_cache(maxsize=4)
def _default_run(name, strategy, duration):
    return run(make_scenario(name), strategy, duration=duration).trace


@pytest.mark.slow
@pytest.mark.parametrize("name, strategy", [("paper-1dof", "naive"), ("paper-1dof", "constant"),
                                            ("paper-fr3", "naive")])
def test_energy_balance_closes_over_a_run(name, strategy):
    """V(T) − V(0) = Σ ½x̃ᵀΔK_d x̃ + ∫x̃̇ᵀF̂ − ∫x̃̇ᵀD_d x̃̇ up to the sampled-data loop's own
    discretisation: the stiffness jumps and the held forces' work are booked as recomputed
    here from the trace, and the remainder stays below 1 % of the energy exchanged on these
    frictionless plants, whether the stiffness varies (naive) or not (constant)."""
    trace = _default_run(name, strategy, 3.0)
    v, dt = trace["xd_err"], 1e-3
    steps = _jumps(trace)
    np.testing.assert_allclose(trace["stiffness_energy"][1:], np.cumsum(steps),
                               rtol=1e-9, atol=1e-12)
    displacement = 0.5 * dt * (v[:-1] + v[1:])
    damping = np.einsum("kij,kj,ki->k", trace["D_d"][:-1], v[:-1], displacement)
    port = np.einsum("ki,ki->k", trace["F_ext_hat"][:-1], displacement)
    np.testing.assert_allclose(trace["dissipated_energy"][1:], np.cumsum(damping),
                               rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(trace["port_energy"][1:], np.cumsum(port), rtol=1e-9,
                               atol=1e-15)
    exchanged = _exchanged(trace)
    assert np.abs(_residual(trace)).max() < 1e-2 * exchanged
    if strategy == "naive":  # the term the balance is about is not negligible here
        assert np.abs(steps).sum() > 0.1 * exchanged


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-1dof", "paper-fr3"])
def test_the_residual_is_first_order_in_the_step(name, tmp_path):
    """The same run with the plant's and the loop's period halved and quartered: the largest
    residual halves each time (the integrator's order), so what the monitor leaves is the
    held loop's discretisation, not an error of its bookkeeping."""
    scenario = make_scenario(name)
    largest = []  # [J]
    for divisor in (1, 2, 4):
        trace = run(with_plant_step(scenario, divisor, tmp_path), "naive", duration=1.0).trace
        largest.append(np.abs(_residual(trace)).max())
        assert largest[-1] < 1e-2 * _exchanged(trace)
    halved, quartered = largest[1] / largest[0], largest[2] / largest[1]
    assert 0.35 < halved < 0.65 and 0.35 < quartered < 0.65, largest


def _held_terms(trace, scenario):
    """What the held loop adds to V over each period on the 1-DoF plant (Λ constant), beyond
    the monitor's terms [J]: MuJoCo's semi-implicit Euler step (x̃̇ first, then x̃ with the new
    x̃̇) stretches the spring held at K_d,k x̃_k by Δt x̃̇_k+1, which adds
    ½ Δt (x̃̇_k+1 K_d,k x̃_k+1 − x̃̇_k K_d,k x̃_k); the feed-forward Λ ẍ_ref(t_k) held over the
    period moves x̃̇ by δv = Δt ẍ_ref(t_k) − Δẋ_ref and x̃ by δx = Δt ẋ_ref(t_k+1) − Δx_ref,
    which adds Λ δv (x̃̇_k + x̃̇_k+1)/2 + K_d,k δx (x̃_k + x̃_k+1)/2."""
    dt = scenario.robot.dt
    x, v, K = trace["x_err"][:, 0], trace["xd_err"][:, 0], trace["K_d"][:-1, 0, 0]
    references = [scenario.reference.at(t) for t in trace["t"]]
    r, rd, rdd = (np.array([getattr(ref, a)[0] for ref in references])
                  for a in ("position", "velocity", "acceleration"))
    dynamics = TaskDynamics(scenario.robot, scenario.task)
    Lambda = dynamics.evaluate(scenario.q0, scenario.qd0, references[0]).Lambda[0, 0]
    spring = 0.5 * dt * K * (v[1:] * x[1:] - v[:-1] * x[:-1])
    dv = dt * rdd[:-1] - np.diff(rd)
    dx = dt * rd[1:] - np.diff(r)
    feed_forward = 0.5 * (v[:-1] + v[1:]) * Lambda * dv + 0.5 * (x[:-1] + x[1:]) * K * dx
    return spring + feed_forward


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["naive", "constant"])
def test_on_the_1dof_plant_the_residual_is_the_held_loops_own(strategy):
    """On the 1-DoF plant (Λ constant, no posture, F̂_ext at round-off) every term the monitor
    books is exact, and the residual is, to round-off, what holding the spring and the
    feed-forward over the plant's step adds (recomputed here from the trace and x_ref)."""
    scenario = make_scenario("paper-1dof")
    trace = _default_run("paper-1dof", strategy, 3.0)
    held = np.concatenate([[0.0], np.cumsum(_held_terms(trace, scenario))])
    residual = _residual(trace)
    exchanged = _exchanged(trace)
    assert np.abs(residual).max() > 1e-4 * exchanged  # there is something to explain
    assert np.abs(residual - held).max() < 1e-9 * exchanged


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
