"""``filtered``: its gains equal franka_ros's first-order filter of K_ref(t), applied one
cycle late, computed here independently (scipy's lfilter)."""

import numpy as np
import pytest
from scipy.signal import lfilter

from vicmpc.common.baselines.filtered import FRANKA_FILTER, filter_gain
from vicmpc.common.loopcore import LoopCore, make_strategy
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.simulator import run

from .support.closed_loop import ClosedLoop


def test_filter_constant_is_franka_ros_at_1_khz_and_keeps_its_time_constant():
    assert filter_gain(1e-3) == pytest.approx(FRANKA_FILTER, rel=1e-12)
    # two 0.5 ms ticks decay as much as one 1 ms cycle
    assert (1.0 - filter_gain(5e-4)) ** 2 == pytest.approx(1.0 - FRANKA_FILTER, rel=1e-12)


def _reference(targets: np.ndarray, a: float) -> np.ndarray:
    """y_k = a x_k + (1 − a) y_k−1 from y_−1 = x_0, entry by entry; applied_k = y_k−1."""
    flat = targets.reshape(len(targets), -1)
    y, _ = lfilter([a], [1.0, -(1.0 - a)], flat, axis=0, zi=(1.0 - a) * flat[:1])
    applied = np.vstack([flat[:1], y[:-1]])
    return applied.reshape(targets.shape)


@pytest.mark.slow
def test_gains_equal_the_filter_of_the_reference():
    trace = run(make_scenario("stiffen-while-pushed"), "filtered", duration=2.6).trace
    a = filter_gain(1e-3)
    expected = _reference(trace["K_ref"], a)
    np.testing.assert_allclose(trace["K_d"], expected, rtol=1e-10, atol=1e-9)
    assert np.abs(trace["K_d"] - trace["K_ref"]).max() > 100.0  # the step was filtered
    assert np.all(trace["gain_source"] == trace["gain_source"][0])


def test_fixed_damping_stays_fixed_and_the_filter_starts_from_the_applied_gains():
    scenario = make_scenario("paper-fr3")
    core = LoopCore(scenario, make_strategy("naive", scenario))
    loop = ClosedLoop(core, scenario)
    loop.run(0.3)
    applied = core.gains
    core.switch(make_strategy("filtered", scenario, current=applied))
    seen = []
    loop.run(0.01, lambda c, t: seen.append((t.gains.K, t.gains.D, t.K_ref)))
    assert np.array_equal(seen[0][0], applied.K)  # no jump at the switch
    K_expected = applied.K + filter_gain(1e-3) * (seen[0][2] - applied.K)
    np.testing.assert_allclose(seen[1][0], K_expected, rtol=1e-12)
    assert all(np.array_equal(D, scenario.naive_damping.matrix) for _, D, _ in seen)
