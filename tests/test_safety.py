"""The loop's limits and stop (common/safety.py): plan and gain checks, reflexes, the stop law
on the FR3 emulator."""

from dataclasses import replace

import numpy as np
import pytest

from vicmpc.common.dynamics import FULL_TASK, TaskDynamics
from vicmpc.common.ocp import OcpBounds
from vicmpc.common.plant import MujocoPlant
from vicmpc.common.protocol import ProtocolError
from vicmpc.common.robot import FR3_HOME
from vicmpc.common.safety import (
    REFLEXES,
    GainLimits,
    PlanLimits,
    Reflexes,
    SafetySettings,
    SafetyStop,
    reflex_index,
    stop_torque,
)
from vicmpc.common.sampled_oscillator import sampled_v_max
from vicmpc.common.scenarios import make_scenario

from .support import H


def _limits(bounds=None):
    bounds = bounds or OcpBounds(v_max=sampled_v_max(H, 3.0, 0.1))
    return PlanLimits(N=4, dt=0.25, bounds=bounds, loop_dt=H, margin=0.1)


def test_plan_limits_name_what_is_wrong():
    limits, v_ref = _limits(), np.full((4, 2), 50.0)
    v, xi = v_ref.copy(), np.full((4, 2), 0.7)
    limits.check_plan(4, 0.25, v, xi)
    limits.check_box(v, v_ref)
    cases = [((5, 0.25, v, xi), "horizon"), ((4, 0.2500001, v, xi), "dt"),
             ((4, 0.25, v, xi + 2.4), "xi_bounds"), ((4, 0.25, v, xi - 0.7), "xi_bounds"),
             ((4, 0.25, v * 1e5, xi), "unstable"), ((4, 0.25, v * 2e3, xi + 2.3), "unstable")]
    for args, reason in cases:
        with pytest.raises(ProtocolError) as error:
            limits.check_plan(*args)
        assert error.value.reason == reason
    for factor in (100.01, 0.0099):
        with pytest.raises(ProtocolError) as error:
            limits.check_box(v * factor, v_ref)
        assert error.value.reason == "v_bounds"
    limits.check_box(v * 100.0, v_ref)  # the bounds themselves are in
    limits.check_box(v * 0.01, v_ref)


def test_without_the_optimisers_cap_the_loop_still_refuses_unstable_plans():
    limits = _limits(OcpBounds())  # no v_max: the OCP's box alone admits 100 × v_ref
    v_ref = np.full((4, 2), 1143.3)
    limits.check_box(v_ref * 100.0, v_ref)
    with pytest.raises(ProtocolError, match="unstable"):
        limits.check_plan(4, 0.25, v_ref * 100.0, np.full((4, 2), 3.0))


def test_gain_limits_per_axis_and_never_past_the_true_bound(rng):
    settings = SafetySettings()
    limits = GainLimits.for_task(FULL_TASK, settings)
    K_max = np.array([settings.k_max_translation] * 3 + [settings.k_max_rotation] * 3)
    D_max = np.array([settings.d_max_translation] * 3 + [settings.d_max_rotation] * 3)
    assert limits.exceeded(np.diag(K_max), np.diag(D_max)) == ""
    assert limits.exceeded(np.diag(K_max * [1, 1, 1, 1, 1, 1.01]), np.eye(6)) == "k_max"
    assert limits.exceeded(np.eye(6), np.diag(D_max * [1.01, 1, 1, 1, 1, 1])) == "d_max"
    S = np.diag(1 / np.sqrt(K_max))
    passed = 0
    for _ in range(300):
        A = rng.normal(size=(6, 6))
        K = np.sqrt(K_max)[:, None] * (A @ A.T) * np.sqrt(K_max)[None, :] / rng.uniform(3, 30)
        if limits.exceeded(K, np.zeros((6, 6))) == "":
            passed += 1
            assert np.linalg.eigvalsh(S @ K @ S).max() <= 1.0 + 1e-12
    assert passed > 30  # the bound is not so loose that nothing passes


def test_the_loops_normal_gains_are_well_inside_the_bounds():
    scenario = make_scenario("paper-fr3-contact")
    limits = GainLimits.for_task(scenario.task, scenario.safety)
    K = np.diag([700.0, 700, 700, 80, 80, 80])  # the largest the MPC applies in scenario C
    D = np.diag([146.0, 146, 146, 6.2, 6.2, 6.2])
    assert limits.exceeded(3 * K, 3 * D) == ""


def _reflexes():
    scenario = make_scenario("paper-fr3-contact")
    return Reflexes.for_scenario(scenario), scenario


def test_each_reflex_trips_on_its_own_limit():
    reflexes, scenario = _reflexes()
    robot, s = scenario.robot, scenario.safety
    J = TaskDynamics(robot, scenario.task).evaluate(
        FR3_HOME, np.zeros(7), scenario.reference.at(0.0)).J
    still = np.zeros(3)

    def check(q, qd, reflexes=reflexes, ref_velocity=still):
        return reflexes.check(q, qd, J @ qd - np.r_[ref_velocity, np.zeros(3)], ref_velocity)

    q, qd = FR3_HOME.copy(), np.zeros(7)
    assert check(q, qd) == ("", "")
    fast = qd.copy()
    fast[6] = -1.01 * s.velocity_fraction * robot.qd_max[6]
    assert check(q, fast)[0] == "joint_velocity"
    assert check(q, np.full(7, np.nan))[0] == "joint_velocity"  # a state gone non-finite
    out = q.copy()
    out[3] = robot.q_max[3] - 0.5 * s.position_margin
    assert check(out, qd)[0] == ""  # past the margin, at rest: may come back
    towards = qd.copy()
    towards[3] = -0.1
    assert check(out, towards)[0] == ""  # and moving back in
    towards[3] = 0.5 * s.creep_speed
    assert check(out, towards)[0] == ""  # settling on its end stop
    towards[3] = 2.0 * s.creep_speed
    kind, detail = check(out, towards)
    assert kind == "joint_position" and "joint 4" in detail
    slow = replace(reflexes, speed_max=0.5)  # at home 1.5 m/s needs joints past their limits
    speed = np.linalg.lstsq(J[:3], [0.5 * 1.05, 0, 0], rcond=None)[0]
    assert np.abs(speed).max() < s.velocity_fraction * robot.qd_max.min()
    assert check(q, speed, slow)[0] == "flange_speed"
    assert check(q, speed * 0.9, slow)[0] == ""
    # the flange's speed is x̃̇ + ẋ_ref: a reference moving with the flange does not hide it
    assert check(q, speed, slow, ref_velocity=np.array([0.4, 0, 0]))[0] == "flange_speed"


def test_the_1dof_scenario_has_no_flange_speed_limit():
    reflexes = Reflexes.for_scenario(make_scenario("paper-1dof"))
    assert reflexes.check(np.array([4.0]), np.array([9.0]), np.array([9.0]),
                          np.zeros(3)) == ("", "")


def test_the_stop_law_damps_every_joint_at_one_rate_without_gravity_sag(fr3):
    scenario = make_scenario("paper-fr3-contact")
    dynamics = TaskDynamics(fr3, FULL_TASK)
    qd0 = np.array([0.4, -0.3, 0.5, 0.4, -1.0, 0.8, 1.5])
    plant = MujocoPlant(fr3, FR3_HOME, qd0, friction=False)
    rate, state = scenario.safety.stop_damping, plant.state()
    energy = []
    for _ in range(200):  # 0.2 s
        terms = dynamics.terms(state.q, state.qd)
        state = plant.step(stop_torque(terms.gravity, terms.M, state.qd, rate))
        energy.append(0.5 * state.qd @ terms.M @ state.qd)
    assert np.all(np.diff(energy) < 0)
    assert energy[-1] == pytest.approx(energy[0] * np.exp(-2 * rate * 0.199), rel=0.15)
    assert np.abs(state.qd).max() < np.abs(qd0).max() * np.exp(-rate * 0.2) * 1.5


def test_the_latch_keeps_its_first_reason_until_cleared():
    stop = SafetyStop(non_finite_ticks=3)
    assert [stop.torque(False) for _ in range(3)] == [0, 0, 3]
    assert stop.torque(True) == 0
    assert stop.latch("joint_velocity", "joint 7", 1.25)
    assert not stop.latch("error", "later", 1.3)
    assert stop.reason.startswith("joint_velocity: ") and stop.t == 1.25
    assert stop.kind == REFLEXES.index("joint_velocity") == reflex_index(stop.reason)
    assert stop.clear().startswith("joint_velocity") and stop.kind == 0 and stop.reason == ""
    assert stop.counts == {"joint_velocity": 1}
    assert reflex_index("") == 0 and reflex_index("new_kind: x") == REFLEXES.index("error")
