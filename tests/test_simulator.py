"""The in-process closed loop in simulated time."""

from dataclasses import replace

import numpy as np
import pytest

from vicmpc.common.errors import ScenarioError
from vicmpc.common.loopcore import SOURCES
from vicmpc.common.metrics import envelope, stiffness_deviation
from vicmpc.common.scenarios import Push, make_scenario
from vicmpc.common.simulator import run
from vicmpc.common.trace import check_trace


def test_runs_are_deterministic():
    scenario = make_scenario("paper-fr3")
    a = run(scenario, "mpc", duration=0.3).trace
    b = run(scenario, "mpc", duration=0.3).trace
    check_trace(a)
    for key in ("x_err", "K_d", "tau", "F_ext_hat", "v"):
        assert np.array_equal(a[key], b[key]), key
    assert len(a["solve_t"]) == 4  # t = 0, 0.08, 0.16, 0.24


@pytest.mark.slow
def test_scenario_a_naive_diverges_and_mpc_converges():
    scenario = make_scenario("paper-1dof")
    naive = run(scenario, "naive", duration=40.0).trace
    grows = envelope(naive, 10.0)
    assert grows[-1] > 1.8 * grows[0]
    mpc = run(scenario, "mpc", duration=40.0).trace
    late = mpc["t"] > 25.0
    assert np.abs(mpc["x_err"][late]).max() < 1e-2
    # the fast solver misses at most a few of the 801 solves of the first transient (the loop
    # keeps following the last plan meanwhile)
    assert np.mean(mpc["solve_found"]) >= 0.995
    # K_d rejoins K_ref on average after the transient
    assert stiffness_deviation(mpc, 25.0, 40.0)["rel_diag_mean"] < 0.15


@pytest.mark.slow
def test_scenario_b_mpc_settles_within_limits():
    scenario = make_scenario("paper-fr3")
    result = run(scenario, "mpc", duration=4.0)
    trace = result.trace
    late = trace["t"] > 3.0
    assert np.linalg.norm(trace["x_err"][late, :3], axis=1).max() < 5e-3
    assert np.all(np.abs(trace["tau"]) <= scenario.robot.tau_max + 1e-9)
    assert np.abs(np.diff(trace["tau"], axis=0)).max() <= 1.0 + 1e-9  # 1000 Nm/s at 1 ms
    assert result.info["terminated"] is None
    # the guards let the torques above through unchanged except for the initial rate ramp
    assert result.info["guard"]["saturated"] == 0 and result.info["guard"]["non_finite"] == 0
    assert result.info["guard"]["rate_limited"] < 100
    assert set(np.unique(trace["gain_source"])) == {SOURCES.index("plan")}


@pytest.mark.slow
def test_scenario_c_push_without_friction_matches_k_inverse_f():
    scenario = replace(make_scenario("paper-fr3-contact", friction=False),
                       pushes=(Push(0.5, 3.0, np.array([15.0, 0, 0, 0, 0, 0])),))
    trace = run(scenario, "mpc", duration=3.5).trace
    held = (trace["t"] > 2.5) & (trace["t"] < 3.49)
    expected = np.linalg.solve(trace["K_ref"][held], trace["F_ext"][held][..., None])[..., 0]
    displacement = trace["x_err"][held, 0].mean()
    assert displacement == pytest.approx(expected[:, 0].mean(), rel=0.05)
    assert trace["F_ext_hat"][held, 0].mean() == pytest.approx(15.0, rel=0.05)
    K = trace["K_d"][trace["t"] > 1.0]
    off = np.abs(K * (1 - np.eye(6))).max()
    assert off < 0.1 * np.abs(np.diagonal(K, axis1=1, axis2=2)).max()


def test_modelled_latency_delays_the_plan():
    scenario = make_scenario("paper-fr3")
    trace = run(scenario, "mpc", duration=0.1, latency=0.02).trace
    source = trace["gain_source"]
    assert np.all(source[:20] == SOURCES.index("initial"))
    assert np.all(source[20:] == SOURCES.index("plan"))


def test_unknown_strategy():
    with pytest.raises(ScenarioError, match="unknown strategy"):
        run(make_scenario("paper-1dof"), "no-such-strategy", duration=0.01)


@pytest.mark.slow
def test_scenario_b_with_the_fast_solver_tracks_like_the_reference():
    """The same closed loop with ``--solver reference``: every fast solve found, the same
    error."""
    reference = run(make_scenario("paper-fr3", solver="reference"), "mpc", duration=3.0).trace
    fast = run(make_scenario("paper-fr3"), "mpc", duration=3.0).trace
    assert np.all(fast["solve_found"]) and np.all(reference["solve_found"])
    late = fast["t"] > 2.0
    error = np.linalg.norm(fast["x_err"][late, :3], axis=1)
    assert error.max() < 5e-3
    assert np.abs(error - np.linalg.norm(reference["x_err"][late, :3], axis=1)).max() < 1e-3
