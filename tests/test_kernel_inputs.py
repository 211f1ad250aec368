"""What the loop core gives the tick kernel (common/kernel_inputs.py): x_ref(t) and K_ref(t)
evaluated by the kernel where they are sinusoids, in Python otherwise, as they change."""

from dataclasses import replace

import numpy as np
import pytest

from vicmpc.common import tick
from vicmpc.common.kref import TimedSchedule
from vicmpc.common.loopcore import LoopCore, make_strategy
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import Sinusoid, Table
from vicmpc.services.loop.approach import Approach

from .support.closed_loop import random_states

pytestmark = pytest.mark.skipif(not tick.available(), reason="no C compiler for the tick kernel")


def test_the_kernel_follows_a_reference_replaced_in_the_scenario():
    """The kernel evaluates the scenario's sinusoid itself; a reference put in its place (as
    a recovery's approach is) is evaluated in Python from that tick on, and a sinusoid again
    by the kernel: x̃ and x̃̇ stay numpy's throughout."""
    scenario = make_scenario("paper-fr3-contact")
    cores = [LoopCore(scenario, make_strategy("naive", scenario), compiled=compiled)
             for compiled in (False, True)]
    approach = Approach(scenario.reference)
    approach.anchor(0.0, *cores[0].dynamics.pose(scenario.q0 + 0.05))
    shifted = replace(scenario.reference, position=scenario.reference.position + 0.01)
    for k, state in enumerate(random_states(scenario, 30, seed=7)):
        for core in cores:
            if k in (10, 20):
                core.scenario = replace(core.scenario,
                                        reference=approach if k == 10 else shifted)
            core.prepare(state)
        assert (cores[1].ref is None) == (k < 10 or k >= 20)  # None: the kernel evaluates it
        for field in ("x_err", "xd_err"):
            np.testing.assert_allclose(getattr(cores[1].state, field),
                                       getattr(cores[0].state, field), rtol=1e-10,
                                       atol=1e-10, err_msg=f"{field} at tick {k}")


def test_the_kernel_evaluates_the_stiffness_schedule_in_force():
    """A sinusoidal K_ref(t) is evaluated by the kernel (one ω and φ, or one per entry), any
    other schedule in Python, as the store's entry in force changes (schedules added, one
    dropped): K_ref, v_ref and H stay numpy's throughout."""
    scenario = make_scenario("paper-fr3-contact")
    m = scenario.task.m
    cores = [LoopCore(scenario, make_strategy("naive", scenario),
                      kref=TimedSchedule(scenario.schedule), compiled=compiled)
             for compiled in (False, True)]
    assert scenario.schedule.argument is not None  # the scenario's: one ω and φ
    offset = np.diag([800.0, 900.0, 1000.0, 40.0, 50.0, 60.0])
    per_entry = Sinusoid(offset=offset, amplitude=np.diag([300.0, 200.0, 100.0, 5.0, 6.0, 7.0]),
                         omega=np.linspace(1.0, 3.0, m * m).reshape(m, m), phase=0.3)
    assert per_entry.argument is None
    table = Table(times=[0.0, 0.1], values=[offset, 2 * offset])
    for core in cores:
        table_id = core.kref.add(0.13, table)
        core.kref.add(0.26, per_entry)
    kernel = cores[1].kernel
    in_kernel = []
    for k, state in enumerate(random_states(scenario, 30, seed=8)):
        if k == 25:  # the per-entry sinusoid dropped: the table is in force again
            for core in cores:
                core.kref.drop(3 - table_id)
        for core in cores:
            core.prepare(state)
        in_kernel.append(bool(kernel.context.kref_sinusoid))
        np.testing.assert_allclose(cores[1].K_ref, cores[0].K_ref, rtol=1e-13,
                                   err_msg=f"K_ref at tick {k}")
        np.testing.assert_allclose(cores[1].modes.v, cores[0].modes.v, rtol=1e-10)
        np.testing.assert_allclose(cores[1].modes.H, cores[0].modes.H, rtol=1e-9, atol=1e-10)
    # t = 0.013 k: the scenario's sinusoid to 0.13 s, the table to 0.26 s, the per-entry
    # sinusoid until its drop at tick 25; the first tick's K_ref is Python's (its first slots)
    assert in_kernel == [False] + [True] * 9 + [False] * 10 + [True] * 5 + [False] * 5
