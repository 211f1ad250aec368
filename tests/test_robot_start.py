"""Starting torque control on a robot, the loop's side (services/loop/robot_start.py)."""

from __future__ import annotations

import numpy as np

from vicmpc.common.loopcore import LoopCore, make_strategy
from vicmpc.common.plant import PlantState
from vicmpc.common.scenarios import make_scenario
from vicmpc.services.loop.robot_start import CachedStats, restart_core


def test_restarting_the_core_continues_from_the_held_torque(fr3):
    scenario = make_scenario("paper-fr3-contact")
    core = LoopCore(scenario, make_strategy("constant", scenario))
    held = core.dynamics.evaluate(scenario.q0, np.zeros(7), scenario.reference.at(0.0)).gravity
    held = held + np.linspace(-3.0, 3.0, 7)  # a robot holding more than gravity
    restart_core(core, held)
    state = PlantState(t=0.0, q=scenario.q0, qd=np.zeros(7), tau=held)
    core.prepare(state)
    tau = core.act(state).tau
    assert np.abs(tau - held).max() <= fr3.tau_rate_max * fr3.dt + 1e-9


def test_cached_percentiles_change_only_at_a_refresh():
    stats = CachedStats(size=64)
    assert stats.summary() == {"count": 0}
    for value in np.linspace(1e-4, 2e-4, 50):
        stats.add(value)
    first = stats.summary()  # computed now: the ring was empty at the last look
    assert first["count"] == 50 and np.isclose(first["max"], 200.0)
    stats.add(1e-3)
    assert stats.summary() == first  # nothing computed between refreshes
    stats.refresh()
    assert stats.summary()["count"] == 51 and np.isclose(stats.summary()["max"], 1000.0)
