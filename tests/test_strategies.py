"""Gain strategies and the loop-side watchdog."""

from dataclasses import replace

import numpy as np
import pytest

from vicmpc.common import tick
from vicmpc.common.diagonalisation import ModeTracker, stiffness
from vicmpc.common.dynamics import TaskSpace
from vicmpc.common.kernel_views import KernelModes
from vicmpc.common.safety import GainLimits, SafetySettings
from vicmpc.common.solution import Solution
from vicmpc.common.strategies import (
    DampingRule,
    MpcStrategy,
    NaiveStrategy,
    Plan,
    element_index,
    refusal,
)

LAMBDA = np.diag([3.0, 2.0])
K_REF = np.diag([300.0, 100.0])


def _modes():
    return ModeTracker().update(LAMBDA, K_REF)


def _plan(t0=0.0, found=True, N=5, dt=0.1):
    v = np.array([[100.0 + 10 * i, 50.0] for i in range(N)])
    return Solution(found=found, status="test", solver="test", v=v, xi=np.full((N, 2), 0.7),
                    H=np.repeat(_modes().H[None], N, axis=0), t0=t0, dt=dt, cost=0.0,
                    iterations=1, wall_s=0.0, terminal_excess=np.zeros(4))


def test_mpc_follows_the_plan_in_time():
    s = MpcStrategy(xi_ref=np.full(2, 0.7))
    assert s.accept(_plan())
    modes = _modes()
    for t, i in ((0.0, 0), (0.05, 0), (0.1, 1), (0.29, 2), (0.45, 4)):
        g = s.gains(t, modes, K_REF)
        assert g.source == "plan"
        assert np.allclose(g.v, [100.0 + 10 * i, 50.0])
        assert np.allclose(g.K, stiffness(modes.H, g.v))


def test_an_element_starts_at_its_interval_s_start_despite_round_off():
    plan = _plan(t0=0.2, dt=0.01)
    assert (0.25 - 0.2) / 0.01 < 5  # the start of element 5, short of it in floating point
    assert [element_index(plan, t) for t in (0.199, 0.2, 0.205, 0.25, 0.2599)] == [-1, 0, 0, 5, 5]


def test_hold_first_applies_the_first_element():
    s = MpcStrategy(xi_ref=np.full(2, 0.7), hold_first=True)
    s.accept(_plan())
    assert np.allclose(s.gains(0.37, _modes(), K_REF).v, [100.0, 50.0])


def test_watchdog_holds_constant_gains_when_the_plan_runs_out():
    s = MpcStrategy(xi_ref=np.full(2, 0.7))
    s.accept(_plan())
    last = s.gains(0.49, _modes(), K_REF)
    held = s.gains(0.8, _modes(), 3 * K_REF)  # K_ref rises; the watchdog must not follow
    assert held.source == "hold" and s.state == "hold"
    assert np.array_equal(held.K, last.K) and np.array_equal(held.D, last.D)
    assert [state for _, state in s.transitions] == ["plan", "hold"]


def test_stale_plan_is_not_followed():
    s = MpcStrategy(xi_ref=np.full(2, 0.7), max_age=0.2)
    s.accept(_plan())
    s.gains(0.1, _modes(), K_REF)
    assert s.gains(0.3, _modes(), K_REF).source == "hold"


def test_failed_or_older_plans_are_refused():
    s = MpcStrategy(xi_ref=np.full(2, 0.7))
    assert not s.accept(_plan(found=False))
    assert s.accept(_plan(t0=1.0))
    assert not s.accept(_plan(t0=0.5))
    assert s.gains(0.0, _modes(), K_REF).source == "hold"  # t before the plan: not applied


def test_a_plan_for_the_same_instant_replaces_the_current_one():
    """The optimiser hands on a solve's first plan, then a cheaper one for the same t_j: the
    strategy follows the second from its next tick; the plan it holds is not taken twice."""
    s = MpcStrategy(xi_ref=np.full(2, 0.7))
    first = _plan()
    assert s.accept(first)
    assert np.allclose(s.gains(0.05, _modes(), K_REF).xi, 0.7)
    cheaper = replace(_plan(), xi=np.full((5, 2), 0.9))
    assert s.accept(cheaper) and not s.accept(cheaper)
    g = s.gains(0.06, _modes(), K_REF)
    assert g.source == "plan" and np.allclose(g.xi, 0.9)


def test_another_senders_plan_for_the_same_instant_does_not_replace_the_current_one():
    """Two optimisers for one loop (a restarted one beside a stalled one): only the sender of
    the plan followed replaces it for its instant; a later instant is taken from either."""
    s = MpcStrategy(xi_ref=np.full(2, 0.7))
    mine = Plan(t0=0.0, dt=0.1, v=_plan().v, xi=_plan().xi, sender="mpc-1")
    assert s.accept(mine)
    assert not s.accept(replace(mine, xi=np.full((5, 2), 0.9), sender="mpc-2"))
    assert s.accept(replace(mine, xi=np.full((5, 2), 0.8)))
    assert np.allclose(s.gains(0.05, _modes(), K_REF).xi, 0.8)
    assert s.accept(replace(mine, t0=0.1, sender="mpc-2"))


def test_the_refusal_names_why_a_plan_may_not_replace_the_current_one():
    current = Plan(t0=1.0, dt=0.1, v=_plan().v, xi=_plan().xi, sender="mpc-1")
    assert refusal(0.9, "mpc-1", current) == "older"
    assert refusal(1.0, "mpc-2", current) == "other_sender"
    assert refusal(1.0, "mpc-1", current) is None and refusal(1.1, "mpc-2", current) is None
    assert refusal(0.0, "x", None) is None
    assert refusal(1.0, "", _plan(t0=1.0)) is None  # solved in this process: no sender


def test_initial_gains_before_any_plan_are_the_reference():
    s = MpcStrategy(xi_ref=np.full(2, 0.7))
    g = s.gains(0.0, _modes(), K_REF)
    assert g.source == "initial" and np.allclose(g.K, K_REF)


def test_naive_applies_k_ref_with_the_scenario_damping():
    g = NaiveStrategy(DampingRule(matrix=np.eye(2))).gains(0.0, _modes(), K_REF)
    assert np.array_equal(g.K, K_REF) and np.array_equal(g.D, np.eye(2))


def test_hold_first_ages_out_too():
    s = MpcStrategy(xi_ref=np.full(2, 0.7), hold_first=True, max_age=0.2)
    s.accept(_plan())
    assert s.gains(0.19, _modes(), K_REF).source == "plan"
    assert s.gains(0.21, _modes(), K_REF).source == "hold" and s.state == "hold"


def test_a_plan_with_a_huge_step_is_followed_only_for_the_plan_age():
    s = MpcStrategy(xi_ref=np.full(2, 0.7), max_age=1.0)
    s.accept(_plan(dt=1e6))
    assert s.gains(0.99, _modes(), K_REF).source == "plan"
    assert s.gains(5.0, _modes(), K_REF).source == "hold"


def test_an_element_past_the_gain_bounds_drops_the_plan_and_is_counted():
    limits = GainLimits.for_task(TaskSpace(translation_axes=(0, 1), orientation=False),
                                 SafetySettings(k_max_translation=400.0))
    s = MpcStrategy(xi_ref=np.full(2, 0.7), limits=limits)
    plan = _plan()  # K_d grows with the element: 100 + 10 i along the first slot's mode
    s.accept(plan)
    modes = _modes()
    applied = [s.gains(0.1 * i + 0.01, modes, K_REF) for i in range(5)]
    sources = [g.source for g in applied]
    assert "plan" in sources and sources[-1] == "hold"
    first_held = sources.index("hold")
    assert limits.exceeded(stiffness(modes.H, plan.v[first_held]), np.zeros((2, 2))) == "k_max"
    assert all(limits.exceeded(g.K, g.D) == "" for g in applied)  # nothing past was applied
    assert s.rejections == {"gains:k_max": 1} and s.plan is None


def test_an_element_past_its_bounds_at_a_later_tick_is_dropped_then():
    """The same element's K_d moves with Λ (H) from tick to tick: each tick is checked."""
    limits = GainLimits.for_task(TaskSpace(translation_axes=(0, 1), orientation=False),
                                 SafetySettings(k_max_translation=400.0))
    s = MpcStrategy(xi_ref=np.full(2, 0.7), limits=limits)
    s.accept(_plan())  # element 0: v = (100, 50); K_d 300 along the first axis with LAMBDA
    first = s.gains(0.01, _modes(), K_REF)
    heavier = ModeTracker().update(1.5 * LAMBDA, K_REF)  # the same v: K_d 450 along it
    assert limits.exceeded(stiffness(heavier.H, _plan().v[0]), np.zeros((2, 2))) == "k_max"
    held = s.gains(0.02, heavier, K_REF)
    assert first.source == "plan" and held.source == "hold" and s.plan is None
    assert s.rejections == {"gains:k_max": 1}
    assert np.array_equal(held.K, first.K)  # the last gains applied, held


@pytest.mark.skipif(not tick.available(), reason="no C compiler for the tick kernel")
def test_kernel_modes_bound_the_gains_as_numpy_modes_do():
    limits = GainLimits.for_task(TaskSpace(translation_axes=(0, 1), orientation=False),
                                 SafetySettings(k_max_translation=400.0))
    numpy_modes = _modes()
    kernel_modes = KernelModes(H=numpy_modes.H, v=numpy_modes.v, kernel=tick.TickKernel(2, 2))
    plan = _plan()
    runs = []
    for modes in (numpy_modes, kernel_modes):
        s = MpcStrategy(xi_ref=np.full(2, 0.7), limits=limits)
        s.accept(plan)
        runs.append(([s.gains(0.1 * i + 0.01, modes, K_REF) for i in range(5)], s.rejections))
    (numpy_gains, numpy_rejections), (kernel_gains, kernel_rejections) = runs
    assert [g.source for g in kernel_gains] == [g.source for g in numpy_gains]
    assert kernel_rejections == numpy_rejections == {"gains:k_max": 1}
    for a, b in zip(kernel_gains, numpy_gains, strict=True):
        np.testing.assert_allclose(a.K, b.K, rtol=1e-13)
        np.testing.assert_allclose(a.D, b.D, rtol=1e-13)


def test_prepare_makes_a_plans_first_later_check_between_ticks():
    calls = []

    def verify(index):
        calls.append(index)
        return None

    s = MpcStrategy(xi_ref=np.full(2, 0.7))
    s.accept(Plan(t0=0.0, dt=0.1, v=_plan().v, xi=_plan().xi, verify=verify))
    s.prepare(0.05)  # the next tick applies element 0: checked on arrival, nothing to do
    assert calls == []
    s.prepare(0.1)  # element 1 next: its check now, once for the plan
    s.prepare(0.2)
    assert calls == [1]
    assert s.gains(0.1, _modes(), K_REF).source == "plan" and calls == [1, 1]


def test_prepare_leaves_a_plan_that_fails_its_check_to_the_tick_to_drop():
    s = MpcStrategy(xi_ref=np.full(2, 0.7))
    s.accept(Plan(t0=0.0, dt=0.1, v=_plan().v, xi=_plan().xi,
                  verify=lambda i: "v_bounds" if i >= 1 else None))
    s.prepare(0.1)
    assert s.plan is not None
    assert s.gains(0.1, _modes(), K_REF).source == "hold"
    assert s.rejections["gains:v_bounds"] == 1 and s.plan is None
