"""The FR3 through pylibfranka, against the Franka protocol simulator franka-sim.

franka-sim runs as its own process (its own venv) on a loopback address, with its
communication-constraint and motion-limit reflexes on; pylibfranka speaks the robot's protocol
to it exactly as to a real FR3. A Cartesian impedance of eq. 3 (vicmpc's own law) drives it.
Figures (cycles, late cycles, first command, gravity) are printed: run pytest with -s.
"""

from __future__ import annotations

import contextlib
import gc
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from vicmpc.common.diagonalisation import damping, double_diagonalise
from vicmpc.common.dynamics import PoseReference, TaskDynamics
from vicmpc.common.franka import FrankaPlant
from vicmpc.common.franka_types import FRANKA_TORQUE_RATE, GUARD_TORQUE_RATE, FrankaError
from vicmpc.common.impedance import NullSpacePosture, control_torque
from vicmpc.common.observer import MomentumObserver
from vicmpc.common.robot import FR3_TORQUE_RATE_LIMIT as FR3_RATE_LIMIT

#: The most one command may differ from the last at libfranka's rate target, in [Nm].
STEP_MAX = FRANKA_TORQUE_RATE * 1e-3

IS_REALTIME = Path("/sys/kernel/realtime").exists() and (
    Path("/sys/kernel/realtime").read_text().strip() == "1")


def min_jerk(tau: float) -> tuple[float, float, float]:
    """s, ds/dτ, d²s/dτ² of the minimum-jerk blend 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    return (10 * tau**3 - 15 * tau**4 + 6 * tau**5,
            30 * tau**2 - 60 * tau**3 + 30 * tau**4,
            60 * tau - 180 * tau**2 + 120 * tau**3)


class CartesianHold:
    """Eq. 3 about a reference that starts at the measured flange pose (no jump at start).

    ``move`` [m] (3,) is added to the start position along a minimum-jerk path of
    ``duration`` [s] starting at plant time ``start`` [s].
    """

    def __init__(self, robot, q0: np.ndarray, t0: float):
        self.dynamics = TaskDynamics(robot)
        self.position, self.rotation = self.dynamics.pose(q0)
        self.posture = NullSpacePosture(q_nominal=q0.copy())
        self.K = np.diag([500.0, 500.0, 500.0, 30.0, 30.0, 30.0])
        self.t0, self.move, self.start, self.duration = t0, np.zeros(3), 0.0, 1.0

    def reference(self, t: float) -> PoseReference:
        s, ds, dds = min_jerk((t - self.t0 - self.start) / self.duration)
        return PoseReference(
            position=self.position + s * self.move,
            velocity=ds / self.duration * self.move,
            acceleration=dds / self.duration**2 * self.move,
            rotation=self.rotation,
        )

    def torque(self, s, task=None) -> np.ndarray:
        """τ_c [Nm] (7,) at state ``s``; ``task`` is its task dynamics where the caller has
        them already (evaluating them twice per period costs the robot's 1 ms dearly)."""
        ref = self.reference(s.t)
        if task is None:
            task = self.dynamics.evaluate(s.q, s.qd, ref)
        modes = double_diagonalise(task.Lambda, self.K)
        D = damping(modes.H, modes.v, np.full(6, 0.7))
        return control_torque(task, s.q, s.qd, self.K, D,
                              self.dynamics.reference_acceleration(ref), self.posture)


@dataclass
class Run:
    """What a run of ``drive`` saw, one row per period.

    ``sent`` is each command the plant wrote (gravity excluded); ``tau_J_d`` the commanded
    torque the robot reports holding in the state that followed.
    """

    held_at_start: np.ndarray
    t: list = field(default_factory=list)
    sent: list = field(default_factory=list)
    tau_J_d: list = field(default_factory=list)
    position: list = field(default_factory=list)
    fault: object = None

    def rates(self) -> np.ndarray:
        """|Δ command| / 1 ms between consecutive commands sent in [Nm/s] (periods, 7)."""
        return np.abs(np.diff(np.array(self.sent), axis=0)) / 1e-3

    def held_only_what_was_sent(self) -> bool:
        """Every torque the robot reported holding is one of the commands sent (or the one
        it held before them)."""
        sent = np.array([self.held_at_start, *self.sent])
        return all(np.abs(sent - held).max(axis=1).min() < 1e-6 for held in self.tau_J_d)


def drive(plant, law: CartesianHold, seconds: float, extra=None) -> Run:
    """Step ``plant`` under ``law`` for ``seconds`` of robot time (or until a fault).

    ``extra(t)`` [Nm] (7,) is added to the law's torque (a bad gain's step).
    """
    s = plant.state()
    run = Run(held_at_start=s.tau_J_d)
    end = s.t + seconds
    while s.t < end - 1e-9 and s.fault is None:
        tau = law.torque(s)
        if extra is not None:
            tau = tau + extra(s.t)
        s = plant.step(tau)
        if s.fault is None:
            run.sent.append(plant.guard.last.copy())
        run.t.append(s.t)
        run.tau_J_d.append(s.tau_J_d)
        run.position.append(law.dynamics.pose(s.q)[0])
    run.fault = s.fault
    return run


@pytest.fixture
def plant(franka_sim, fr3):
    """A plant on the simulator, driven from this thread as the loop drives it: on the CPU the
    simulator keeps off (``--cpus auto``'s for the loop), at SCHED_FIFO 85 where permitted
    (see ``FrankaSystem`` in test_franka_loop.py), and without the garbage collector's pauses
    (after the rest of the suite this process's heap is large): 20 answers in a row later
    than the robot's next packet are a reflex."""
    before = os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)
    if len(before[2]) > 1:
        os.sched_setaffinity(0, {max(before[2])})
    with contextlib.suppress(PermissionError, OSError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(85))
    gc.collect()
    gc.disable()
    p = FrankaPlant(fr3, franka_sim.host, realtime="ignore")
    p.pause()  # the robot holds itself while the law makes its first calls, then control again
    s = p.state()
    law = CartesianHold(fr3, s.q, s.t)
    for _ in range(50):
        law.torque(s)
    p.resume()
    yield p
    p.close()
    gc.enable()
    os.sched_setscheduler(0, *before[:2])
    os.sched_setaffinity(0, before[2])


def test_no_robot_at_the_address_is_a_clear_error(fr3):
    pytest.importorskip("pylibfranka", reason="needs vicmpc[franka] (CPython 3.10-3.12)")
    nobody = "127.{}.{}.{}".format(*random.Random().sample(range(2, 254), 3))
    with pytest.raises(FrankaError, match=f"cannot reach a Franka at {nobody}"):
        FrankaPlant(fr3, nobody, realtime="ignore")


@pytest.mark.integration
@pytest.mark.robot_timing
@pytest.mark.skipif(IS_REALTIME, reason="this kernel is realtime: 'enforce' is accepted")
def test_enforced_realtime_without_a_realtime_kernel_says_what_to_do(franka_sim, fr3):
    with pytest.raises(FrankaError, match="realtime 'ignore'"):
        FrankaPlant(fr3, franka_sim.host, realtime="enforce")


@pytest.mark.integration
@pytest.mark.robot_timing
def test_connecting_leaves_the_callers_scheduling_as_it_was(franka_sim, fr3):
    """libfranka's Robot raises its caller to SCHED_FIFO 99; the plant puts it back (a test
    process left at 99 starved the simulator of the next module's system)."""
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    p = FrankaPlant(fr3, franka_sim.host, realtime="ignore")
    try:
        during = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    finally:
        p.close()
    assert during == before, f"scheduling (policy, priority) {before} became {during}"


@pytest.mark.integration
@pytest.mark.robot_timing
def test_our_gravity_is_the_robots(plant, fr3):
    """Our g(q) against libfranka's Model (built from the URDF the simulator serves)."""
    rng = np.random.default_rng(11)
    lo, hi = fr3.pin_model.lowerPositionLimit, fr3.pin_model.upperPositionLimit
    configurations = [plant.state().q] + [rng.uniform(lo, hi) for _ in range(20)]
    diffs = [np.abs(plant.gravity(q) - plant.robot_gravity(q)).max() for q in configurations]
    scale = max(np.abs(plant.gravity(q)).max() for q in configurations)
    print(f"gravity: max |g_ours - g_robot| = {max(diffs):.2e} Nm over {len(diffs)} "
          f"configurations (|g| up to {scale:.1f} Nm)")
    assert plant.state().fault is None
    assert max(diffs) < 1e-3 * scale


@pytest.mark.integration
@pytest.mark.robot_timing
def test_holds_the_start_pose_without_a_reflex(plant, fr3):
    s0 = plant.state()
    law = CartesianHold(fr3, s0.q, s0.t)
    run = drive(plant, law, seconds=3.0)
    first = run.sent[0]
    print(f"hold: {plant.count.cycles} cycles, {plant.count.late} late (robot's success rate "
          f"{plant.state().success_rate:.2f}), longest gap "
          f"{plant.count.longest_gap * 1e3:.0f} ms; tau_J_d at start {s0.tau_J_d.round(3)}, "
          f"first command {first.round(3)}; max rate {run.rates().max():.1f} Nm/s; "
          f"guard {plant.guard.counters.as_dict()}")
    assert run.fault is None
    assert run.t[-1] - s0.t >= 3.0 - 1e-9 and len(run.t) > 2900
    assert np.abs(first - s0.tau_J_d).max() <= STEP_MAX + 1e-9  # continues the robot's last
    assert run.rates().max() <= FR3_RATE_LIMIT
    assert np.all(np.abs(np.array(run.sent)) <= fr3.tau_max) and run.held_only_what_was_sent()
    assert np.linalg.norm(run.position[-1] - law.position) < 1e-3


@pytest.mark.integration
@pytest.mark.robot_timing
def test_follows_a_smooth_reference(plant, fr3):
    s0 = plant.state()
    law = CartesianHold(fr3, s0.q, s0.t)
    law.move, law.start, law.duration = np.array([0.0, 0.03, -0.02]), 0.2, 1.0
    run = drive(plant, law, seconds=2.0)
    error = np.linalg.norm(run.position[-1] - law.reference(run.t[-1]).position)
    print(f"smooth move of 36 mm: final error {error * 1e3:.2f} mm, max rate "
          f"{run.rates().max():.1f} Nm/s, {plant.count.late} late cycles")
    assert run.fault is None
    assert np.linalg.norm(run.position[-1] - law.position) > 0.03  # it moved
    assert error < 0.01  # joint friction against 500 N/m leaves a few mm
    assert run.rates().max() <= FR3_RATE_LIMIT


@pytest.mark.integration
@pytest.mark.robot_timing
def test_a_restarted_clock_starts_at_the_robots_time_after_a_pause(plant):
    plant.pause()
    time.sleep(0.3)  # the robot holds itself, its clock runs on
    assert plant.restart_clock().t == 0.0
    s = plant.resume()
    assert s.fault is None and 0.0 <= s.t < 0.05  # from the reset on, not from the pause


@pytest.mark.integration
@pytest.mark.robot_timing
def test_a_stall_is_a_reflex_fault_and_recovery_runs_again(plant, fr3):
    s0 = plant.state()
    law = CartesianHold(fr3, s0.q, s0.t)
    assert drive(plant, law, seconds=0.3).fault is None
    time.sleep(0.1)  # the controller stalls: no readOnce/writeOnce for 100 ms
    stalled = time.monotonic()
    s = plant.step(law.torque(plant.state()))
    noticed = time.monotonic() - stalled
    assert s.fault is not None and s.fault.kind == "ControlException"
    assert "communication_constraints_violation" in s.fault.errors
    commands = plant.guard.counters.ticks
    for _ in range(20):  # faulted: reading only, nothing is commanded
        s = plant.step(law.torque(s) + 5.0)
    assert plant.guard.counters.ticks == commands and s.fault is not None
    fault = s.fault
    s = plant.recover()
    assert s.fault is None
    law = CartesianHold(fr3, s.q, s.t)  # start again from the current pose
    run = drive(plant, law, seconds=0.5)
    print(f"stall: {fault.describe()} noticed {noticed * 1e3:.1f} ms after the stall; "
          f"after recovery {len(run.t)} cycles, {plant.count.late} late in all")
    assert run.fault is None and run.t[-1] - s.t >= 0.5 - 1e-9


@pytest.mark.integration
@pytest.mark.robot_timing
def test_late_answers_in_a_ramp_are_no_discontinuity(plant, fr3):
    """A torque ramp whose answers come late now and then: the robot applies its own
    reference for the cycles it missed, so the next command is limited against the tau_J_d it
    reports, not against our last command."""
    s = plant.state()
    law = CartesianHold(fr3, s.q, s.t)
    start, late, rates = s.t, 0, []
    while s.t - start < 0.4 and s.fault is None:
        age = s.t - start
        # ±8 Nm on joint 4 swapped every 20 ms: the guard ramps 16 ms of every 20
        square = 8.0 if round(age * 1e3) // 20 % 2 else -8.0
        tau = law.torque(s) + np.eye(7)[3] * (square if 0.05 <= age < 0.35 else 0.0)
        if 0.05 <= age < 0.35 and round(age * 1e3) % 20 == 7:  # mid-ramp, a late answer:
            time.sleep(0.0015)  # one packet missed (20 in a row are a reflex)
            late += 1
        reference = s.tau_J_d
        s = plant.step(tau)
        if s.fault is None:
            rates.append(np.abs(plant.guard.last - reference).max() / plant.dt)
    print(f"late answers {late}: fault {s.fault and s.fault.describe()}, largest step from "
          f"tau_J_d {max(rates):.1f} Nm/s, rate-limited {plant.guard.counters.rate_limited}")
    assert late >= 10 and plant.guard.counters.rate_limited > 0
    assert s.fault is None, s.fault.describe()
    assert max(rates) <= GUARD_TORQUE_RATE + 1e-6


@pytest.mark.integration
@pytest.mark.robot_timing
def test_a_torque_step_never_reaches_the_robot_as_a_step(plant, fr3):
    s0 = plant.state()
    law = CartesianHold(fr3, s0.q, s0.t)

    def bad_gain(t):  # +20 Nm on joint 4 for 30 ms
        return np.eye(7)[3] * (20.0 if 0.1 <= t - s0.t < 0.13 else 0.0)

    run = drive(plant, law, seconds=0.5, extra=bad_gain)
    rate_limited = plant.guard.counters.rate_limited
    plant.guard.rate_max = np.inf  # without the rate limit the same step is a reflex
    t1 = plant.state().t
    unguarded = drive(plant, law, seconds=0.3,
                      extra=lambda t: np.eye(7)[3] * (20.0 if t - t1 >= 0.05 else 0.0))
    # judged only now: a pause between the two runs would itself be a reflex
    print(f"torque step: max rate {run.rates().max():.1f} Nm/s, peak joint 4 "
          f"{np.array(run.tau_J_d)[:, 3].max():.1f} Nm, rate-limited {rate_limited} times; "
          f"unguarded: {unguarded.fault and unguarded.fault.describe()}")
    assert run.fault is None
    assert rate_limited > 0
    assert run.rates().max() <= FR3_RATE_LIMIT and run.held_only_what_was_sent()
    assert np.array(run.tau_J_d)[:, 3].max() > 10.0  # the request did get through, ramped
    assert unguarded.fault is not None
    assert "controller_torque_discontinuity" in unguarded.fault.errors



@pytest.mark.integration
@pytest.mark.robot_timing
def test_a_push_through_the_simulator_is_seen_by_our_observer(plant, fr3, franka_sim):
    """A push on link 7 applied in the simulator's MuJoCo data: the arm yields along it, and
    the momentum observer, fed the torque the plant reports applied, estimates it."""
    s = plant.state()
    law = CartesianHold(fr3, s.q, s.t)
    observer = MomentumObserver(7, 50.0, plant.dt)
    push, estimates, robot_estimates = np.array([0.0, 15.0, 0.0]), [], []
    franka_sim.push(push)
    try:
        while s.t < law.t0 + 1.5 and s.fault is None:
            task = law.dynamics.evaluate(s.q, s.qd, law.reference(s.t))
            next_state = plant.step(law.torque(s, task))
            residual = observer.update(task, s.qd, next_state.tau)
            estimates.append(MomentumObserver.task_wrench(task, residual)[:3])
            robot_estimates.append(next_state.F_ext_robot)
            s = next_state
    finally:
        franka_sim.push(np.zeros(3))
    yielded = law.dynamics.pose(s.q)[0] - law.position
    settled = np.mean(estimates[-200:], axis=0)
    reported = sum(f is not None for f in robot_estimates)
    print(f"push {push} N: yielded {(yielded * 1e3).round(1)} mm, our estimate "
          f"{settled.round(2)} N, robot's estimate reported in {reported} states")
    assert s.fault is None
    assert yielded[1] > 0.01 and abs(yielded[0]) < 0.01 and abs(yielded[2]) < 0.01
    assert np.abs(settled - push).max() < 4.0  # joint friction is in the residual too
