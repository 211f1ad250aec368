"""``tank``: the tank never goes below its floor, pays for every stiffness increase the
passivity monitor sees, and injects no more than it held and stored."""

import numpy as np
import pytest

from vicmpc.common.baselines.tank import TankSettings, TankStrategy
from vicmpc.common.errors import ScenarioError
from vicmpc.common.loopcore import LoopCore
from vicmpc.common.scenarios import make_scenario

from .support.closed_loop import ClosedLoop


@pytest.mark.slow
@pytest.mark.parametrize("name, duration", [("stiffen-while-pushed", 3.0), ("paper-1dof", 3.0)])
def test_floor_and_budget_hold_at_every_tick(name, duration):
    scenario = make_scenario(name)
    settings = TankSettings(initial=0.2, maximum=0.5, floor=0.05)
    tank = TankStrategy(scenario.naive_damping, settings)
    core = LoopCore(scenario, tank)
    levels, paid = [], []
    ClosedLoop(core, scenario).run(duration, lambda c, t: (levels.append(tank.energy),
                                                           paid.append(tank.injected)))
    levels = np.array(levels)
    assert levels.min() >= settings.floor - 1e-12 and levels.max() <= settings.maximum + 1e-12
    assert tank.depleted_ticks > 0 and levels.min() == pytest.approx(settings.floor, abs=1e-9)
    # every increase of K_d the monitor saw was paid out of the tank, and no more than it had
    assert core.monitor.stiffness_energy_injected == pytest.approx(tank.injected, rel=1e-9)
    assert tank.injected <= settings.initial - settings.floor + tank.stored + 1e-12
    assert tank.energy == pytest.approx(settings.initial + tank.stored - tank.injected,
                                        abs=1e-9)
    assert np.all(np.diff(paid) >= 0.0)


def test_levels_out_of_order_are_refused():
    with pytest.raises(ScenarioError, match="floor ≤ initial ≤ maximum"):
        TankSettings(initial=2.0, maximum=1.0)
