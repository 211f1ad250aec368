"""``condition``: the stability condition holds at every tick,
D_k − αΛ_k ≻ 0 and (K_k − K_k−1) + α(D_k − D_k−1) − 2αΔt K_k−1 ≼ 0, and it binds."""

import numpy as np
import pytest

from vicmpc.common.baselines.condition import ConditionStrategy
from vicmpc.common.loopcore import LoopCore, make_strategy
from vicmpc.common.scenarios import make_scenario

from .support.closed_loop import ClosedLoop


@pytest.mark.slow
@pytest.mark.parametrize("name, duration, binds", [("stiffen-while-pushed", 3.0, True),
                                                   ("paper-1dof", 3.0, True),
                                                   ("paper-fr3", 1.0, False)])
def test_condition_holds_at_every_tick(name, duration, binds):
    scenario = make_scenario(name)
    strategy = ConditionStrategy(scenario.mpc.xi_ref, scenario.robot.dt)
    core = LoopCore(scenario, strategy)
    ticks = []
    ClosedLoop(core, scenario).run(duration, lambda c, t: ticks.append(
        (t.gains.K, t.gains.D, c.state.Lambda.copy())))
    alpha, dt = strategy.alpha, scenario.robot.dt
    assert alpha > 0
    for (K0, D0, _), (K1, D1, Lambda) in zip(ticks[:-1], ticks[1:], strict=True):
        assert np.linalg.eigvalsh(D1 - alpha * Lambda)[0] > 0.0
        growth = (K1 - K0) + alpha * (D1 - D0) - 2.0 * alpha * dt * K0
        assert np.linalg.eigvalsh(growth)[-1] <= 1e-9 * np.abs(K0).max()
    assert (strategy.limited_ticks > 0) == binds  # where it bound the stiffness's growth


@pytest.mark.slow
def test_it_reaches_the_reference_once_allowed():
    scenario = make_scenario("stiffen-while-pushed")
    core = LoopCore(scenario, make_strategy("condition", scenario))
    seen = []
    ClosedLoop(core, scenario).run(3.5, lambda c, t: seen.append(t.gains.K[0, 0]))
    growth = 2.0 * core.strategy.alpha  # at most e^{2αt}: 200 → 2000 N/m takes ln(10)/2α
    assert seen[2100] < 200.0 * np.exp(growth * 0.1) * 1.01  # naive would be at 2000
    assert seen[-1] == pytest.approx(2000.0, rel=1e-6)
