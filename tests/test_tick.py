"""The compiled tick (common/tick.c) against the numpy modules it mirrors, its generated
boundary, and the per-tick outputs recorded before it existed (tests/data/tick_traces.npz)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from vicmpc.common import tick, tick_layout
from vicmpc.common.diagonalisation import damping, stiffness
from vicmpc.common.dynamics import PoseReference, rotation_maps
from vicmpc.common.errors import GainError
from vicmpc.common.loopcore import LoopCore, make_strategy
from vicmpc.common.passivity import PASSIVITY_FIELDS
from vicmpc.common.plant import MujocoPlant, PlantState
from vicmpc.common.safety import GainLimits, Reflexes, SafetySettings
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.simulator import run

from .support.closed_loop import NonFiniteStrategy, random_states

pytestmark = pytest.mark.skipif(not tick.available(), reason="no C compiler for the tick kernel")

RECORDED = Path(__file__).parent / "data" / "tick_traces.npz"


def test_kernel_arrays_have_the_declared_shapes():
    kernel = tick.TickKernel(7, 6)
    kinds = set()
    for name, kind, shape in tick_layout.FIELDS:
        if kind in tick_layout.ARRAY_TYPES:
            array = getattr(kernel, name)
            expected = tuple({"n": 7, "m": 6}.get(d, d) for d in shape)
            assert array.shape == expected and array.dtype == tick_layout.ARRAY_TYPES[kind]
            kinds.add(kind)
    assert kinds == set(tick_layout.ARRAY_TYPES)  # the sample's bytes and int64 tables too


def test_kernel_refuses_dimensions_it_cannot_hold():
    with pytest.raises(ValueError, match="m ≤ n"):
        tick.TickKernel(3, 6)
    assert tick.tick_kernel(7, 7) is None


@pytest.mark.parametrize("name, strategy", [("paper-fr3-contact", "naive"),
                                            ("paper-fr3", "naive"), ("paper-1dof", "naive"),
                                            ("paper-fr3-contact", "constant")])
def test_compiled_tick_equals_numpy_tick(name, strategy):
    scenario = make_scenario(name)
    numpy_core = LoopCore(scenario, make_strategy(strategy, scenario), compiled=False)
    fast_core = LoopCore(scenario, make_strategy(strategy, scenario), compiled=True)
    assert fast_core.kernel is not None and numpy_core.kernel is None
    for state in random_states(scenario, 60, seed=3):
        a, b = numpy_core.prepare(state), fast_core.prepare(state)
        for field in ("x_err", "xd_err", "J", "Jdot_qd", "Lambda", "mu", "J_pinv_dyn",
                      "coriolis", "position"):
            np.testing.assert_allclose(getattr(b, field), getattr(a, field), rtol=1e-10,
                                       atol=1e-10, err_msg=field)
        np.testing.assert_allclose(fast_core.modes.H, numpy_core.modes.H, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(fast_core.modes.v, numpy_core.modes.v, rtol=1e-10)
        wrench = np.array([15.0, -3.0, 10.0, 0.5, -0.2, 0.1])
        np.testing.assert_allclose(fast_core.task_wrench(wrench),
                                   numpy_core.task_wrench(wrench), rtol=1e-10, atol=1e-12)
        ra, rb = numpy_core.act(state), fast_core.act(state)
        np.testing.assert_allclose(rb.tau, ra.tau, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(rb.F_ext_hat, ra.F_ext_hat, rtol=1e-8, atol=1e-8)
        _assert_same_passivity(fast_core.monitor, numpy_core.monitor)
    assert fast_core.guard.counters == numpy_core.guard.counters
    if np.isfinite(scenario.robot.tau_rate_max):  # random states hit the FR3's rate guard
        assert fast_core.guard.counters.rate_limited > 0


def _assert_same_passivity(compiled, reference) -> None:
    """The kernel's passivity terms are the monitor's to round-off (relative to the field's
    scale: a step of K_d that does not change is 0 in both)."""
    fields = compiled.fields()
    assert list(fields) == list(PASSIVITY_FIELDS)
    for name in (*PASSIVITY_FIELDS, "step"):
        got, expected = getattr(compiled, name), getattr(reference, name)
        assert got == pytest.approx(expected, rel=1e-9, abs=1e-12), name
        if name != "step":
            assert fields[name] == got


def test_compiled_passivity_books_a_switch_as_the_monitor_does():
    """A strategy switch's first step goes to ``switch_energy`` in both, and only that one."""
    scenario = make_scenario("paper-fr3-contact")
    cores = [LoopCore(scenario, make_strategy("constant", scenario), compiled=compiled)
             for compiled in (False, True)]
    for k, state in enumerate(random_states(scenario, 12, seed=5)):
        if k == 6:
            for core in cores:
                core.switch(make_strategy("naive", scenario))
        for core in cores:
            core.prepare(state)
            core.act(state)
        _assert_same_passivity(cores[1].monitor, cores[0].monitor)
        if k == 6:
            switched = cores[1].monitor.switch_energy
            assert switched != 0.0 and switched == pytest.approx(cores[1].monitor.step)
    assert cores[1].monitor.switch_energy == switched  # the later steps are not a switch's


@pytest.mark.parametrize("name", ["paper-fr3-contact", "paper-fr3"])
def test_compiled_reflexes_trip_where_the_python_check_does(name):
    """The kernel's test of the reflexes' limits agrees with :meth:`Reflexes.check` on states
    around every limit (positions past the margins moving out or in, joint and flange speeds
    either side of theirs, a non-finite speed), and :meth:`LoopCore.reflex` names the same."""
    scenario = make_scenario(name)
    robot, s = scenario.robot, scenario.safety
    reflexes = replace(Reflexes.for_scenario(scenario), speed_max=0.8)
    cores = [LoopCore(scenario, make_strategy("naive", scenario), compiled=compiled)
             for compiled in (False, True)]
    for core in cores:
        core.watch(reflexes)
    rng = np.random.default_rng(11)
    tripped = set()
    for k in range(400):
        n = robot.n
        q = scenario.q0 + rng.normal(0.0, 0.02, n)
        qd = rng.normal(0.0, 0.3, n)
        joint = k % n
        if k % 4 == 1:  # past a margin, moving either way
            q[joint] = (robot.q_max if k % 8 == 1 else robot.q_min)[joint] - \
                np.sign(k % 8 - 4) * 0.5 * s.position_margin
            qd[joint] = rng.choice([-3.0, -0.5, 0.5, 3.0]) * s.creep_speed
        elif k % 4 == 2:  # about a joint's speed limit
            qd[joint] = rng.choice([0.99, 1.01, -1.01]) * reflexes.qd_max[joint]
        elif k == 3:
            qd[joint] = np.nan
        else:  # faster joints for the flange
            qd *= rng.uniform(1.0, 4.0)
        state = PlantState(t=0.001 * k, q=q, qd=qd, tau=np.zeros(n))
        for core in cores:
            core.prepare(state)
        expected = reflexes.check(q, qd, cores[0].state.xd_err, cores[0].ref.velocity)
        assert cores[1]._past_limit == bool(expected[0]), (k, expected)
        assert cores[1].reflex(state) == cores[0].reflex(state) == expected
        tripped.add(expected[0])
    assert tripped == {"", "joint_position", "joint_velocity", "flange_speed"}


@pytest.mark.parametrize("frame", ["ee", "fr3_link4"])
def test_kernel_reads_pinocchio_s_terms_bit_for_bit(frame):
    """The kernel copies M, M⁻¹, C, g and the pose from Pinocchio's data and makes the frame's
    Jacobians from the joint ones: exactly what Pinocchio's functions return, also for a
    frame that only the first four joints move (its other columns zero)."""
    scenario = make_scenario("paper-fr3-contact")
    robot = replace(scenario.robot, ee_frame=scenario.robot.pin_model.getFrameId(frame))
    core = LoopCore(replace(scenario, robot=robot), make_strategy("naive", scenario))
    k = core.kernel
    for state in random_states(scenario, 30, seed=5):
        core.dynamics.update(state.q, state.qd)
        k.dynamics()  # the terms are read first (a 6-D task at link 4 is singular)
        terms = core.dynamics.terms(state.q, state.qd)
        for got, want in ((k.M, terms.M), (k.Minv, terms.M_inv), (k.Cm, terms.C),
                          (k.gravity, terms.gravity), (k.J6, terms.J6), (k.dJ6, terms.dJ6),
                          (k.position, terms.position), (k.rotation, terms.rotation)):
            np.testing.assert_array_equal(got, want)
    assert (k.J6[:, 4:] == 0.0).all() == (frame == "fr3_link4")


def test_an_unbound_kernel_refuses_to_run():
    with pytest.raises(RuntimeError, match="bind"):
        tick.TickKernel(7, 6).dynamics()


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1.8e-4, 0.3, 2.0, np.pi - 1e-3, np.pi - 1e-7])
def test_kernel_rotation_maps_are_pinocchio_s(angle):
    """log₃, Jlog₃ and the central-difference Ȧ in C against dynamics.rotation_maps (Pinocchio's
    own functions), at orientation errors from none through the small-angle branches to ~π."""
    scenario = make_scenario("paper-fr3-contact")
    core = LoopCore(scenario, make_strategy("naive", scenario))
    rng = np.random.default_rng(7)
    for _ in range(5):
        axis = rng.normal(size=3)
        state = next(random_states(scenario, 1, seed=int(rng.integers(1000))))
        terms = core.dynamics.terms(state.q, state.qd)
        rotation = terms.rotation @ pin.exp3(angle * axis / np.linalg.norm(axis)).T
        ref = PoseReference(position=terms.position, rotation=rotation)
        core._compiled_dynamics(state, ref)
        expected = rotation_maps(terms, ref, state.qd)
        k = core.kernel
        for got, want in ((k.rotation_error, expected.error), (k.A, expected.A),
                          (k.J_body, expected.J_body), (k.omega_body, expected.omega_body)):
            np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(k.dA, expected.dA, rtol=1e-8, atol=1e-9)


def test_kernel_gains_are_eq_8_and_9_to_round_off():
    kernel = tick.TickKernel(7, 6)
    rng = np.random.default_rng(4)
    for _ in range(20):
        H, v, xi = rng.normal(size=(6, 6)), rng.uniform(1.0, 900.0, 6), rng.uniform(0.1, 2.0, 6)
        K, D = kernel.modal_gains(H, v, xi)
        np.testing.assert_allclose(K, stiffness(H, v), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(D, damping(H, v, xi), rtol=1e-13, atol=1e-12)
        again = kernel.modal_gains(H, v, 2 * xi)
        assert not np.shares_memory(again[1], D)  # new arrays: gains are held across ticks
        np.testing.assert_array_equal(again[0], K)


def test_kernel_gain_loads_are_the_gershgorin_bound_of_the_gain_limits():
    kernel = tick.TickKernel(7, 6)
    rng = np.random.default_rng(5)
    limits = GainLimits.for_task(make_scenario("paper-fr3-contact").task, SafetySettings())
    verdicts = set()
    for _ in range(40):
        H = rng.normal(size=(6, 6)) * rng.uniform(0.02, 0.6)
        v, xi = rng.uniform(1.0, 3000.0, 6), rng.uniform(0.1, 20.0, 6)
        K, D, k_load, d_load = kernel.bounded_gains(H, v, xi, limits.k_scale, limits.d_scale)
        for A, scale, load in ((K, limits.k_scale, k_load), (D, limits.d_scale, d_load)):
            rows = [sum(abs(A[i, j]) * scale[i] * scale[j] for j in range(6)) for i in range(6)]
            assert load == pytest.approx(max(rows), rel=1e-13)
        verdicts.add(GainLimits.judge(k_load, d_load))
        assert GainLimits.judge(k_load, d_load) == limits.exceeded(K, D)
    assert verdicts == {"", "k_max", "d_max"}  # the draws reach each verdict
    v[2] = np.nan
    *_, k_load, d_load = kernel.bounded_gains(H, v, xi, limits.k_scale, limits.d_scale)
    assert np.isnan(k_load) and GainLimits.judge(k_load, d_load) == "k_max"


def test_compiled_guard_replaces_a_non_finite_torque_and_counts_it():
    scenario = make_scenario("paper-fr3-contact")
    core = LoopCore(scenario, make_strategy("naive", scenario))
    state = next(random_states(scenario, 1, seed=1))
    core.prepare(state)
    before = core.guard.last.copy()
    core.strategy = NonFiniteStrategy()
    result = core.act(state)
    np.testing.assert_array_equal(result.tau, before)
    assert core.guard.counters.non_finite == 1


def test_compiled_tick_raises_gain_error_for_a_non_spd_reference():
    scenario = make_scenario("paper-fr3-contact")
    core = LoopCore(scenario, make_strategy("naive", scenario))
    states = random_states(scenario, 2, seed=2)
    core.prepare(next(states))
    core.kref.add(0.0, _negative_schedule())
    with pytest.raises(GainError, match="not positive definite"):
        core.prepare(next(states))


def _negative_schedule():
    from vicmpc.common.schedules import Constant
    return Constant(np.diag([600.0, 600.0, -600.0, 80.0, 80.0, 80.0]))


#: Outputs in SI units; differences are relative to max(largest |value| of the field, 1).
@pytest.mark.slow
@pytest.mark.parametrize("run_key", ["paper-1dof/mpc", "paper-fr3/mpc", "paper-fr3/naive",
                                     "paper-fr3-contact/mpc", "paper-fr3-contact/naive",
                                     "paper-fr3-contact/constant"])
def test_tick_outputs_equal_the_recorded_ones(run_key):
    recorded = np.load(RECORDED)
    scenario, strategy = run_key.split("/")
    trace = run(make_scenario(scenario), strategy, duration=2.0).trace
    for field in ("tau", "x_err", "xd_err", "K_d", "D_d", "F_ext_hat", "v", "xi", "v_ref", "q",
                  "qd"):
        expected = recorded[f"{run_key}/{field}"]
        got = trace[field]
        assert got.shape == expected.shape, field
        np.testing.assert_array_equal(np.isnan(got), np.isnan(expected), err_msg=field)
        got, expected = np.nan_to_num(got), np.nan_to_num(expected)
        scale = max(float(np.max(np.abs(expected))), 1.0)
        worst = float(np.max(np.abs(got - expected))) / scale
        assert worst <= 1e-9, f"{run_key} {field}: {worst:.2e} relative"


def _warm_trace(scenario, ticks: int, warm: bool) -> np.ndarray:
    """Each tick's τ, x̃, Λ, F̂_ext and v of a closed loop, warming before each tick or not."""
    core = LoopCore(scenario, make_strategy("naive", scenario))
    plant = MujocoPlant(scenario.robot, scenario.q0, scenario.qd0, friction=scenario.friction)
    state, rows = plant.state(), []
    for _ in range(ticks):
        if warm:
            core.warm_caches()
        core.prepare(state)
        result = core.act(state)
        rows.append(np.concatenate([result.tau, core.state.x_err, core.state.Lambda.ravel(),
                                    result.F_ext_hat, core.modes.v]))
        state = plant.step(result.tau)
    return np.array(rows)


def test_warming_between_ticks_leaves_every_tick_bit_equal():
    scenario = make_scenario("paper-fr3-contact")
    np.testing.assert_array_equal(_warm_trace(scenario, 300, warm=True),
                                  _warm_trace(scenario, 300, warm=False))


def test_warming_recomputes_the_last_tick_s_terms_from_its_own_state():
    scenario = make_scenario("paper-fr3")
    core = LoopCore(scenario, make_strategy("naive", scenario))
    core.warm_caches()  # before a first tick: nothing to warm, nothing raised
    plant = MujocoPlant(scenario.robot, scenario.q0, scenario.qd0, friction=scenario.friction)
    state = plant.state()
    core.prepare(state)
    core.act(state)
    k = core.kernel
    names = ("M", "Minv", "J", "Jdot_qd", "Lambda", "x_err", "xd_err", "gravity", "position")
    before = {name: getattr(k, name).copy() for name in names}
    # Pinocchio's data at another state and the kernel's outputs wiped: warming must redo both
    core.dynamics.update(state.q + 0.1, state.qd + 0.5)
    for name in names:
        getattr(k, name)[...] = 0.0
    core.warm_caches()
    for name in names:
        np.testing.assert_array_equal(getattr(k, name), before[name], err_msg=name)
