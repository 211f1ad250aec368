"""A real Franka FR3 behind the plant interface, through libfranka's Python bindings.

:class:`FrankaPlant` is driven like :class:`vicmpc.common.plant.MujocoPlant` — ``state()``,
then ``step(τ_c)`` once per period — but the robot is the clock: ``step`` writes one torque
command and blocks in ``readOnce`` until the robot's next state packet (1 kHz). It needs the
optional extra ``vicmpc[franka]`` (``pylibfranka``).

Gravity. The FCI's torque command excludes gravity: the robot adds its own g_robot(q),
computed from its model and the end-effector load configured in Desk. vicmpc's law (eq. 3)
contains our model's g(q) as an added term, so the plant sends

    τ_cmd = τ_c − g(q),   and the joints receive   τ_cmd + g_robot(q) = τ_c − g(q) + g_robot(q).

Our g cancels: the arm's gravity is compensated by the robot's model (which knows the load),
whatever ours says. The observer, fed ``tau`` = τ_cmd + g(q), cancels it too, so its residual
holds τ_ext plus the robot's own compensation error g_robot − g_true (e.g. a wrong load in
Desk). Our FR3 model's inertials are franka_description's, the figures the FCI's ``Model`` is
built from: :meth:`FrankaPlant.robot_gravity` compares the two.

Guard. ``writeOnce`` does not rate-limit. Every command passes a
:class:`~vicmpc.common.guards.TorqueGuard` on τ_cmd (the signal the robot checks as
``tau_J_d``): saturated to the FR3 joint torque limits and rate-limited to half of libfranka's
target 1000 − 10⁻³ Nm/s (:data:`~.franka_types.GUARD_TORQUE_RATE`) from the ``tau_J_d`` of the
state it answers (the torque the robot applied, which is not our last command when that one
came late), so the first command continues the robot's last one and no late answer makes the
next one a step.

Faults. A reflex (``ControlException``) or a lost connection (``NetworkException``) becomes a
:class:`FrankaFault` naming libfranka's errors; the plant stops commanding and ``step`` only
reads the robot (still paced by it) until :meth:`FrankaPlant.recover` runs libfranka's
automatic error recovery and starts torque control again at the current pose.

Pauses. Between motions the robot holds itself (its internal controller): :meth:`pause` ends
the motion, :meth:`resume` starts torque control again, the guard seeded as at connection.

One period in two halves. The robot waits for our answer to its state, nothing else:
:meth:`FrankaPlant.send` writes the command (the answer), :meth:`FrankaPlant.receive` blocks
until the next state. A controller that computes its command, sends it, and only then does
its bookkeeping (publishing, statistics) before receiving keeps that bookkeeping out of the
robot's 1 ms; :meth:`FrankaPlant.step` is the two in a row.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace

import numpy as np
import pinocchio as pin

from .franka_types import (
    FRANKA_DT,
    GUARD_TORQUE_RATE,
    CollisionThresholds,
    CycleCount,
    FrankaError,
    FrankaFault,
    FrankaState,
    load_pylibfranka,
    names_in,
)
from .guards import TorqueGuard
from .robot import RobotModel

#: Exceptions that end a motion: a reflex, a lost connection.
_MOTION_ENDING = ("ControlException", "NetworkException")

#: Exceptions libfranka raises when a command or a recovery is refused.
_REFUSED = ("CommandException", "InvalidOperationException", "RealtimeException")


class FrankaPlant:
    """An FR3 driven in torque control through pylibfranka, one robot period per ``step``.

    Connecting starts torque control at once: the reference of whatever drives the plant
    should start from the pose it reports (``state()``).

    Args:
        robot: vicmpc's FR3 model (its g(q) is what ``step`` removes from τ_c).
        ip: the robot's (or a protocol simulator's) address; libfranka's port is fixed.
        realtime: ``"enforce"`` (needs a realtime kernel, for a real robot) or ``"ignore"``.
        collision: the robot's collision thresholds.

    Raises:
        FrankaError: without pylibfranka, without a realtime kernel under ``"enforce"``, when
            the robot cannot be reached or refuses torque control.
    """

    def __init__(
        self,
        robot: RobotModel,
        ip: str,
        realtime: str = "enforce",
        collision: CollisionThresholds | None = None,
    ):
        if robot.n != 7:
            raise FrankaError(f"the Franka plant drives a 7-joint FR3, not {robot.name!r}")
        if realtime not in ("enforce", "ignore"):
            raise FrankaError(f"realtime is 'enforce' or 'ignore', not {realtime!r}")
        pf = self._pf = load_pylibfranka()
        self._ending = tuple(getattr(pf, n) for n in _MOTION_ENDING)
        self._refused = self._ending + tuple(getattr(pf, n) for n in _REFUSED)
        self.n, self.dt = 7, FRANKA_DT
        self.tau_max = robot.tau_max.copy()
        self._pin_model = robot.pin_model
        self._pin_data = robot.pin_model.createData()
        self.count = CycleCount()
        self.fault: FrankaFault | None = None
        self.applied_wrench = np.zeros(6)  # the plant interface's: a robot applies none
        self.start_tau_J_d = np.zeros(7)  # tau_J_d when torque control last started [Nm]
        self.first_command: np.ndarray | None = None  # the first command sent after it [Nm]
        self.peak_rate = 0.0  # largest |Δ command| / dt sent, any joint [Nm/s]
        self.read_wait = 0.0  # the last step's wait for the robot's next state [s]
        self.received_at = 0.0  # time.perf_counter() when the last state arrived [s]
        self._control = None
        self._answered = False  # a command was sent for the last state received
        self._g = np.zeros(7)  # our g(q) at the last state's q [Nm]
        self._robot = self._connect(ip, realtime)
        c = collision or CollisionThresholds()
        try:
            self._robot.set_collision_behavior(c.torque_lower, c.torque_upper, c.force_lower,
                                               c.force_upper)
            self._model = self._robot.load_model()
            self._t0 = self._robot.read_once().time.to_sec()
            self._start()
        except self._refused as exc:
            raise FrankaError(f"the robot at {ip} refused torque control: {exc}") from exc

    def _connect(self, ip: str, realtime: str):
        """libfranka's ``Robot`` at ``ip``. Constructing one raises the calling thread to
        SCHED_FIFO 99, even under ``"ignore"``: the thread's scheduling is put back, because
        its owner chose it (the loop's ``--rt-priority``; a test's process, whose FIFO 99
        would starve a simulator on the same CPU)."""
        pf = self._pf
        config = pf.RealtimeConfig.kEnforce if realtime == "enforce" else pf.RealtimeConfig.kIgnore
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        try:
            return pf.Robot(ip, config)
        except pf.RealtimeException as exc:
            raise FrankaError(
                f"{exc}: run on a PREEMPT_RT kernel for a real robot, or pass realtime "
                "'ignore' (--realtime-config ignore) for a simulator"
            ) from exc
        except pf.NetworkException as exc:
            raise FrankaError(f"cannot reach a Franka at {ip}: {exc}") from exc
        finally:
            os.sched_setscheduler(0, policy, param)

    def _start(self) -> None:
        """Start torque control at the current pose, the guard seeded with ``tau_J_d``."""
        self._control = None  # libfranka allows one control at a time: release the old one
        self._control = self._robot.start_torque_control()
        rs, _ = self._control.readOnce()
        self.received_at = time.perf_counter()
        self.start_tau_J_d = np.array(rs.tau_J_d)
        self.guard = TorqueGuard(self.tau_max, GUARD_TORQUE_RATE, self.dt,
                                 last=self.start_tau_J_d.copy())
        self.first_command = None
        self.fault = None
        self.count.restart()
        self._answered = False
        self._state = self._convert(rs)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Our model's g(q) in [Nm] (7,): what ``step`` removes from τ_c."""
        return pin.computeGeneralizedGravity(self._pin_model, self._pin_data, q).copy()

    def robot_gravity(self, q: np.ndarray) -> np.ndarray:
        """The robot's own g(q) in [Nm] (7,): libfranka's ``Model`` with the reported load.

        It uses the gravity vector the robot reports, Earth's where it reports none (as
        franka-sim does).
        """
        rs = self._last_raw  # a copy of the last state, only read by this method from now on
        rs.q = list(q)
        if not any(rs.O_ddP_O):
            rs.O_ddP_O = [0.0, 0.0, -9.81]
        return np.array(self._model.gravity(rs))

    def state(self) -> FrankaState:
        """The state of the robot's last period."""
        return self._state

    def step(self, tau: np.ndarray) -> FrankaState:
        """Send τ_c − g(q) in [Nm] (7,), guarded, and wait for the robot's next state.

        After a fault nothing is sent: the call reads the robot's next state instead.
        """
        self.send(tau)
        return self.receive()

    def send(self, tau: np.ndarray) -> None:
        """Answer the last state: τ_c − g(q) in [Nm] (7,), guarded (nothing after a fault, or
        when this state was answered already)."""
        if self._control is None or self._answered:
            return
        # the step is limited from the torque the robot applied for this state, which is not
        # our last command when that one came late (franka_hardware's limitRate does so)
        previous = self._state.tau_J_d
        self.guard.last = previous.copy()
        command = self.guard(np.asarray(tau, dtype=float) - self._g)
        self.peak_rate = max(self.peak_rate, float(np.abs(command - previous).max()) / self.dt)
        if self.first_command is None:
            self.first_command = command
        try:
            self._control.writeOnce(self._pf.Torques(command.tolist()))
        except self._ending as exc:
            self._on_fault(exc)
            return
        self._answered = True

    def receive(self) -> FrankaState:
        """The robot's next state once the last one is answered (blocks in ``readOnce``; the
        last state itself while it is not). Without torque control: the robot's next state."""
        if self._control is None:
            return self._read_idle()
        if not self._answered:
            return self._state
        try:
            waiting = time.perf_counter()
            rs, _ = self._control.readOnce()
            self.received_at = time.perf_counter()
            self.read_wait = self.received_at - waiting
        except self._ending as exc:
            return self._on_fault(exc)
        self._answered = False
        self._state = self._convert(rs)
        return self._state

    def recover(self) -> FrankaState:
        """Clear a fault (libfranka's automatic error recovery) and start again from here.

        If the robot refuses (e.g. its user stop is pressed), the fault names that instead.
        """
        if self._control is None:
            try:
                self._robot.automatic_error_recovery()
                self._start()
            except self._refused as exc:
                self._on_fault(exc)
        return self._state

    @property
    def controlling(self) -> bool:
        """Whether torque control runs (not paused, not faulted)."""
        return self._control is not None

    def pause(self) -> None:
        """End the motion (its last command held one more period); the robot holds itself."""
        if self._control is not None:
            self.receive()  # the motion's last command answers a state of its own
        if self._control is not None:
            last = self._pf.Torques(self.guard.last.tolist())
            last.motion_finished = True
            try:
                self._control.writeOnce(last)
            except self._ending:
                pass  # the motion has ended either way
        self._control = None

    def resume(self) -> FrankaState:
        """Start torque control again after :meth:`pause` (a faulted plant needs
        :meth:`recover`; a running one is left as it is).

        Raises:
            FrankaError: after a fault, or when the robot refuses.
        """
        if self.fault is not None:
            raise FrankaError(f"the robot stopped ({self.fault.describe()}): clear it with "
                              "'vicmpc recover' (cmd/recover) first")
        if self._control is None:
            try:
                self._start()
            except self._refused as exc:
                raise FrankaError(f"the robot refused torque control: {exc}") from exc
        return self._state

    def rehearse(self) -> None:
        """A period's own code once, nothing sent (its first-call costs out of the robot's
        1 ms): the last state's conversion, our g(q), a guard, a command. Only while torque
        control is not running."""
        if self._control is not None:
            return
        state = self._convert(self._last_raw)
        guard = TorqueGuard(self.tau_max, GUARD_TORQUE_RATE, self.dt, last=state.tau_J_d.copy())
        self._pf.Torques(guard(state.tau - self._g).tolist())

    def restart_clock(self) -> FrankaState:
        """Plant time 0 from the robot's current state on (a reset; a paused plant reads a
        fresh one, the last may be long past); the robot's own clock runs on.

        While nobody reads, the states pile up until the socket's buffer is full and the
        newer ones are dropped: the first read returns the newest kept (up to a few hundred ms
        old) and empties the buffer, the second waits for the robot's next state.
        """
        if self._control is None:
            self._read_idle()
            self._read_idle()
        self._t0 = self._state.robot_time
        self._state = replace(self._state, t=0.0)
        return self._state

    def close(self) -> None:
        """End the motion (holding the last command) and release the robot."""
        self.pause()
        self._robot = None

    def _on_fault(self, exc: Exception) -> FrankaState:
        self._control = None
        self.fault = FrankaFault(names_in(str(exc)), type(exc).__name__, str(exc),
                                 self._state.t)
        self._state = replace(self._state, fault=self.fault)
        return self._state

    def _read_idle(self) -> FrankaState:
        try:
            rs = self._robot.read_once()
        except self._ending:
            time.sleep(self.dt)  # no robot, no clock: wait one period rather than spin
            return self._state
        self._state = self._convert(rs)
        return self._state

    def _convert(self, rs) -> FrankaState:
        self._last_raw = rs
        robot_time = rs.time.to_sec()
        if self._control is not None:
            self.count.add(robot_time, rs.control_command_success_rate)
        q, tau_J_d, wrench = np.array(rs.q), np.array(rs.tau_J_d), np.array(rs.O_F_ext_hat_K)
        self._g = self.gravity(q)
        return FrankaState(
            t=robot_time - self._t0, q=q, qd=np.array(rs.dq), tau=tau_J_d + self._g,
            tau_J_d=tau_J_d, tau_J=np.array(rs.tau_J), tau_ext=np.array(rs.tau_ext_hat_filtered),
            F_ext_robot=-wrench if wrench.any() else None, robot_time=robot_time,
            success_rate=rs.control_command_success_rate, fault=self.fault,
        )
