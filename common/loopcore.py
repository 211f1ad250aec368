"""One tick of the impedance loop (:class:`LoopCore`), shared by the in-process simulator
and the 1 kHz loop service: eq. 2, eq. 6/14 through the strategy, eq. 3, guards, observer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .baselines import BASELINES, make_baseline
from .diagonalisation import Modes, ModeTracker
from .dynamics import PoseReference, TaskDynamics, TaskState
from .errors import GainError, ScenarioError
from .guards import TorqueGuard
from .impedance import control_torque
from .kernel_inputs import KernelInputs, configure
from .kernel_views import KernelModes, KernelPassivity
from .kref import TimedSchedule
from .observer import MomentumObserver
from .passivity import PassivityMonitor
from .plant import PlantState
from .safety import Reflexes
from .scenarios import Scenario
from .strategies import ConstantStrategy, Gains, MpcStrategy, NaiveStrategy, Strategy
from .tick import tick_kernel
from .tick_layout import CONSTANTS as TICK
from .tick_layout import SINGULAR_INERTIA

STRATEGIES = ("constant", "naive", "mpc", *BASELINES)
SOURCES = ("initial", "constant", "reference", "plan", "hold", "safety", *BASELINES)

_SINGULAR = "the arm reached a singular configuration (Λ diverges)"
#: The kernel's dynamics statuses with the tick's outputs computed.
_DYNAMICS_DONE = (TICK["OK"], TICK["REFLEX"])


def make_strategy(name: str, scenario: Scenario, current: Gains | None = None) -> Strategy:
    """A strategy by name for a scenario; a baseline starts from the ``current`` gains (those
    applied when it is switched in) when given."""
    if name == "constant":
        return ConstantStrategy(scenario.naive_damping)
    if name == "naive":
        return NaiveStrategy(scenario.naive_damping)
    if name == "mpc":
        return MpcStrategy(scenario.mpc.xi_ref, hold_first=scenario.mpc.hold_first)
    if name in BASELINES:
        return make_baseline(name, scenario, current)
    raise ScenarioError(f"unknown strategy {name!r}: choose one of {', '.join(STRATEGIES)}")


@dataclass
class TickResult:
    """What one loop tick computed (for recording and publishing)."""

    tau: np.ndarray
    gains: Gains
    K_ref: np.ndarray
    v_ref: np.ndarray
    F_ext_hat: np.ndarray


class LoopCore:
    """One impedance-loop tick: eq. 2, eq. 6/14 (through the strategy), eq. 3, guards, observer.

    A tick is :meth:`prepare` (task state, K_ref(t), the slot-ordered modes — what an MPC sample
    at this tick is built from) followed by :meth:`act` (gains, torque, guards, observer).
    The linear algebra runs in the compiled kernel of :mod:`.tick` where it builds, else in
    the numpy modules it mirrors (the same numbers to round-off).

    Args:
        scenario: what to control and how.
        strategy: the gain strategy.
        kref: K_ref(t) on the loop clock (default: the scenario's schedule from t = 0).
        compiled: use the compiled kernel when it is available.
    """

    def __init__(self, scenario: Scenario, strategy: Strategy, kref: TimedSchedule | None = None,
                 compiled: bool = True):
        self.scenario = scenario
        self.strategy = strategy
        self.kref = kref if kref is not None else TimedSchedule(scenario.schedule)
        robot = scenario.robot
        self.dynamics = TaskDynamics(robot, scenario.task)
        self.tracker = ModeTracker()
        self.observer = MomentumObserver(robot.n, scenario.observer_gain, robot.dt)
        g0 = self.dynamics.evaluate(
            scenario.q0, np.zeros(robot.n), scenario.reference.at(0.0)
        ).gravity
        self.guard = TorqueGuard(robot.tau_max, robot.tau_rate_max, robot.dt, last=g0)
        self.kernel = tick_kernel(robot.n, scenario.task.m) if compiled else None
        self.inputs = KernelInputs(self.kernel) if self.kernel is not None else None
        if self.kernel is not None:
            configure(self.kernel, scenario, self.dynamics, self.observer, self.guard)
        self.F_ext_hat = np.zeros(scenario.task.m)
        self.state = None
        self.modes = None
        self.K_ref = None
        self.gains: Gains | None = None  #: the gains of the last tick
        self.reflexes: Reflexes | None = None
        self._past_limit = False  # the kernel's test of the reflexes' limits, this tick
        self.monitor = (PassivityMonitor(robot.dt) if self.kernel is None else
                        KernelPassivity(self.kernel, robot.dt))
        self._attach(strategy)

    def prepare(self, plant: PlantState):
        """Task state, K_ref(t) and modes at the plant's state; returns the task state.

        Raises:
            GainError: at a singular configuration or with a non-SPD K_ref.
        """
        state = self.task_dynamics(plant)
        self.reference_modes(plant.t)
        return state

    def act(self, plant: PlantState) -> TickResult:
        """Gains, torque (eq. 3) and guards at the prepared state; updates the observer."""
        gains = self.strategy.gains(plant.t, self.modes, self.K_ref)
        tau = self.command(plant, gains)
        self.observe(plant, tau)
        if self.kernel is None:  # the kernel's observe booked the terms
            state = self.state
            self.monitor.update(state.x_err, state.xd_err, state.Lambda, gains.K, gains.D,
                                self.F_ext_hat)
        self.gains = gains
        return TickResult(tau, gains, self.K_ref, self.modes.v, self.F_ext_hat)

    def watch(self, reflexes: Reflexes) -> None:
        """Test the measured state against ``reflexes`` each tick (:meth:`reflex`); with the
        kernel its dynamics tests the limits, and :meth:`.Reflexes.check` runs only to name
        the one a state is past."""
        self.reflexes = reflexes
        k = self.kernel
        if k is not None:
            k.reflex_q_low[:], k.reflex_q_high[:] = reflexes.q_low, reflexes.q_high
            k.reflex_qd_max[:] = reflexes.qd_max
            c = k.context
            c.reflex_creep, c.reflex_speed_max = reflexes.creep, reflexes.speed_max
            c.reflexes_armed = 1

    def reflex(self, plant: PlantState) -> tuple[str, str]:
        """(kind, detail) of the first reflex limit the prepared state is past, or ("", "")
        (:meth:`.Reflexes.check`; nothing is watched before :meth:`watch`)."""
        if self.reflexes is None or (self.kernel is not None and not self._past_limit):
            return "", ""
        ref = self.ref if self.ref is not None else self.scenario.reference.at(plant.t)
        return self.reflexes.check(plant.q, plant.qd, self.state.xd_err, ref.velocity)

    def switch(self, strategy: Strategy) -> None:
        """Apply ``strategy`` from the next tick on (its first step is booked as a switch)."""
        self.strategy = strategy
        self._attach(strategy)
        self.monitor.mark_switch()

    def _attach(self, strategy: Strategy) -> None:
        """Give a strategy that reads the loop's state (``attach``) this core."""
        attach = getattr(strategy, "attach", None)
        if attach is not None:
            attach(self)

    # -- the steps of a tick, in order ---------------------------------------------------
    def task_dynamics(self, plant: PlantState) -> TaskState:
        """Eq. 2 and the task error at the plant's state against x_ref(t).

        With the kernel, x̃, x̃̇, Λ and the position are copies (they go into MPC problems and
        samples); the other fields are the kernel's arrays, valid until the next tick.

        Raises:
            GainError: at a singular configuration.
        """
        ref = self._reference(plant.t)
        self.ref = ref
        if self.kernel is None:
            state = self.dynamics.evaluate(plant.q, plant.qd, ref)
            if not np.all(np.isfinite(state.x_err)) or np.abs(state.Lambda).max() > \
                    SINGULAR_INERTIA:
                raise GainError(_SINGULAR)
        else:
            state = self._compiled_dynamics(plant, ref)
        self.state = state
        return state

    def _reference(self, t: float) -> PoseReference | None:
        """x_ref(t), or None where the kernel evaluates it (:class:`.KernelInputs`)."""
        if self.kernel is None:
            return self.scenario.reference.at(t)
        return self.inputs.reference(self.scenario.reference, t)

    def warm_caches(self) -> None:
        """Run eq. 2 again on the last tick's state, results unread (the same values land in
        the same arrays): a loop that waits between ticks calls it just before a deadline, so
        that the task dynamics' code and Pinocchio's and the kernel's data are in the caches
        when the tick starts — on a shared host a period's wait evicts them. The tick still
        computes everything from its own state. Without the kernel, or before a first tick,
        it does nothing."""
        k = self.kernel
        if k is None or self.state is None:
            return
        self.dynamics.update(k.q, k.qd)
        k.dynamics()

    def reference_modes(self, t: float) -> Modes:
        """K_ref(t) and its double diagonalisation with Λ (eq. 6), slots continued.

        Raises:
            GainError: with a K_ref that is not SPD.
        """
        k = self.kernel
        if k is None or self.tracker.H is None:  # the first slots come from the task axes
            K_ref = self.kref.at(t)
            modes = self.tracker.update(self.state.Lambda, K_ref)
            if k is not None:  # the kernel continues from these (and holds them for samples)
                k.H[:], k.v[:], k.K_ref[...] = modes.H, modes.v, K_ref
        else:
            self.inputs.stiffness(self.kref, t)
            status = k.modes()
            if status != TICK["OK"]:
                raise GainError(_SINGULAR if status == TICK["SINGULAR"] else
                                "K is not positive definite (its transformed eigenvalues are "
                                "not all > 0)")
            K_ref = k.K_ref.copy()
            modes = KernelModes(H=k.H.copy(), v=k.v.copy(), kernel=k)
        self.K_ref, self.modes = K_ref, modes
        return modes

    def command(self, plant: PlantState, gains: Gains) -> np.ndarray:
        """τ of eq. 3 for the gains, after the guards (n,) [Nm]."""
        k = self.kernel
        if k is None:
            tau = control_torque(self.state, plant.q, plant.qd, gains.K, gains.D,
                                 self.dynamics.reference_acceleration(self.ref),
                                 self.scenario.posture)
            return self.guard(tau)
        k.K_d[...], k.D_d[...] = gains.K, gains.D
        self.guard.account(k.command(), k.tau)
        return self.guard.last.copy()

    def observe(self, plant: PlantState, tau: np.ndarray) -> np.ndarray:
        """Advance the observer over the period with the command τ; returns F̂_ext (m,). The
        kernel also books the tick's passivity terms here (:class:`.KernelPassivity`)."""
        if self.kernel is None:
            residual = self.observer.update(self.state, plant.qd, tau)
            self.F_ext_hat = MomentumObserver.task_wrench(self.state, residual)
        else:
            self.kernel.observe()
            self.F_ext_hat = self.kernel.F_ext_hat.copy()
        return self.F_ext_hat

    def task_wrench(self, wrench: np.ndarray) -> np.ndarray:
        """A world-frame wrench [f; τ] at the end-effector in task coordinates (m,)."""
        k = self.kernel
        if k is None:
            return self.dynamics.wrench_to_task(self.state, wrench)
        k.wrench[:] = wrench
        if k.task_wrench() != TICK["OK"]:
            raise GainError(_SINGULAR)
        return k.F_ext.copy()

    def external_wrench(self, wrench: np.ndarray) -> np.ndarray:
        """A sample's F_ext: ``wrench`` (world frame, (6,)) in task coordinates, zeros for
        none (m,)."""
        if np.count_nonzero(wrench):
            return self.task_wrench(wrench)
        return np.zeros(len(self.state.x_err))

    def _compiled_dynamics(self, plant: PlantState, ref) -> TaskState:
        k = self.kernel
        self.dynamics.update(plant.q, plant.qd)  # the kernel reads Pinocchio's data
        k.q[...], k.qd[...] = plant.q, plant.qd
        if ref is not None:  # else the kernel evaluates the sinusoid (_reference)
            k.ref_position[...], k.ref_velocity[...] = ref.position, ref.velocity
            k.ref_acceleration[...], k.ref_rotation[...] = ref.acceleration, ref.rotation
        status = k.dynamics()
        if status not in _DYNAMICS_DONE:
            raise GainError(_SINGULAR)
        self._past_limit = status == TICK["REFLEX"]
        return TaskState(
            x_err=k.x_err.copy(), xd_err=k.xd_err.copy(), J=k.J, Jdot_qd=k.Jdot_qd,
            Lambda=k.Lambda.copy(), mu=k.mu, J_pinv_dyn=k.J_pinv_dyn, M=k.M, M_inv=k.Minv,
            C=k.Cm, coriolis=k.coriolis, gravity=k.gravity, position=k.position.copy(),
            rotation=k.rotation, orientation_map=k.A)
