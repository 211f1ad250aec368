"""The paper's three scenarios (docs/method.md, "Scenarios") as data.

- ``paper-1dof`` (A): the unstable 1-DoF example after Ferraguti et al. 2013.
- ``paper-fr3`` (B): FR3 in simulation, x_ref,1(t) = 0.3 + 0.1 sin(2πt), no joint friction.
- ``paper-fr3-contact`` (C): FR3 physical interaction on the emulator with joint friction,
  K_ref(t) = diag(600, 600 + 100 sin t, 600, 80, 80, 80) and three held pushes.

And one of ours, which separates the gain strategies (``vicmpc compare``):

- ``stiffen-while-pushed``: FR3 held at home and pushed with 15 N along x from 0.5 s to
  6.5 s while the x stiffness rises tenfold in 0.1 s (200 → 2000 N/m at 2.0–2.1 s) and falls
  back at 4.0–4.1 s; no joint friction, so the push displaces the arm by K_ref⁻¹F.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .dynamics import FULL_TASK, SLIDE_X_TASK, TaskDynamics, TaskSpace
from .errors import ScenarioError
from .impedance import NullSpacePosture
from .inverse_kinematics import solve_ik
from .mpc import MpcSettings
from .ocp import OcpBounds
from .references import SinusoidalPose
from .robot import FR3_HOME, RobotModel, load_robot
from .safety import SafetySettings
from .sampled_oscillator import sampled_v_max
from .schedules import Schedule, Sinusoid, Table, as_matrix
from .strategies import DampingRule


@dataclass(frozen=True)
class Push:
    """An external wrench held on the end-effector.

    Attributes:
        start: time it starts in [s].
        duration: how long it is held in [s].
        wrench: [fx fy fz tx ty tz] in [N, Nm], world frame (6,).
    """

    start: float
    duration: float
    wrench: np.ndarray

    def active(self, t: float) -> bool:
        return self.start <= t < self.start + self.duration


@dataclass(frozen=True)
class Scenario:
    """Everything a closed-loop run needs besides the strategy.

    Attributes:
        name: scenario name.
        robot: loaded robot model.
        task: task space.
        q0, qd0: initial joint state in [rad], [rad/s].
        reference: x_ref(t).
        schedule: K_ref(t).
        duration: default run length in [s].
        mpc: optimiser settings.
        naive_damping: damping of the constant and naive strategies.
        friction: joint damping and friction on in the emulator.
        pushes: external wrenches applied by the emulator.
        posture: null-space posture term (None when n = m).
        observer_gain: momentum-observer bandwidth in [1/s].
        safety: the loop's own limits (:mod:`.safety`).
    """

    name: str
    robot: RobotModel
    task: TaskSpace
    q0: np.ndarray
    qd0: np.ndarray
    reference: SinusoidalPose
    schedule: Schedule
    duration: float
    mpc: MpcSettings
    naive_damping: DampingRule
    friction: bool
    pushes: tuple[Push, ...] = field(default_factory=tuple)
    posture: NullSpacePosture | None = None
    observer_gain: float = 100.0
    safety: SafetySettings = field(default_factory=SafetySettings)

    def wrench_at(self, t: float) -> np.ndarray:
        """Sum of the pushes active at t, [f; τ] world frame (6,)."""
        total = np.zeros(6)
        for push in self.pushes:
            if push.active(t):
                total += push.wrench
        return total

    def run_info(self) -> dict:
        """The scenario's part of a run's ``info`` (plain data): its name, the plant's period
        [s] and friction, the torque limits [Nm] and rate limit [Nm/s], the task's axis names
        and the pushes (start and duration [s], wrench [N, Nm])."""
        return {
            "scenario": self.name, "dt": self.robot.dt, "friction": self.friction,
            "tau_max": self.robot.tau_max.tolist(), "tau_rate_max": self.robot.tau_rate_max,
            "axis_names": self.task.axis_names(),
            "pushes": [{"start": p.start, "duration": p.duration, "wrench": p.wrench.tolist()}
                       for p in self.pushes],
        }


SCENARIOS = ("paper-1dof", "paper-fr3", "paper-fr3-contact", "stiffen-while-pushed")


def _bounds(robot: RobotModel, safety: SafetySettings) -> OcpBounds:
    """The OCP's bounds with v capped where the loop's sampled oscillator keeps its margin."""
    xi_max = OcpBounds().xi_max
    return OcpBounds(v_max=sampled_v_max(robot.dt, xi_max, safety.stability_margin))


def _paper_1dof() -> Scenario:
    robot = load_robot("mass1d")
    safety = SafetySettings(flange_speed_max=np.inf)  # a point mass starting at 9 m/s
    xi_ref = 0.5 * 1.0 / np.sqrt(10.0 * 12.0)
    return Scenario(
        name="paper-1dof",
        robot=robot,
        task=SLIDE_X_TASK,
        q0=np.array([4.0]),
        qd0=np.array([9.0]),
        reference=SinusoidalPose(
            position=np.zeros(3), amplitude=np.array([10.0, 0, 0]), omega=np.array([0.1, 0, 0])
        ),
        schedule=Sinusoid(offset=[[12.0]], amplitude=[[10.0]], omega=[[1.0]], phase=[[0.0]]),
        duration=60.0,
        mpc=MpcSettings(
            T=10.0, N=100, period=0.05, w=np.array([1.0]), eta=20.0,
            xi_ref=np.array([xi_ref]), eps=1e-3 * np.ones(2), bounds=_bounds(robot, safety),
        ),
        naive_damping=DampingRule(matrix=np.array([[1.0]])),
        friction=False,
        safety=safety,
    )


def _fr3_settings(robot: RobotModel, N: int) -> MpcSettings:
    return MpcSettings(
        T=1.0, N=N, period=0.08, w=np.array([0.01, 0.1, 0.1, 1.0, 1.0, 1.0]), eta=1400.0,
        xi_ref=np.full(6, np.sqrt(2.0) / 2.0), eps=1e-3 * np.ones(12),
        bounds=_bounds(robot, SafetySettings()),
    )


def _paper_fr3() -> Scenario:
    robot = load_robot("fr3")
    dynamics = TaskDynamics(robot)
    p_home, R_home = dynamics.pose(FR3_HOME)
    p0 = p_home.copy()
    p0[0] = 0.3
    q0 = solve_ik(dynamics, FR3_HOME, p0, R_home)
    return Scenario(
        name="paper-fr3",
        robot=robot,
        task=FULL_TASK,
        q0=q0,
        qd0=np.zeros(robot.n),
        reference=SinusoidalPose(
            position=p0, rotation=R_home,
            amplitude=np.array([0.1, 0, 0]), omega=np.array([2 * np.pi, 0, 0]),
        ),
        schedule=Sinusoid(
            offset=as_matrix([100.0, 200, 200, 50, 50, 50], 6),
            amplitude=as_matrix([75.0, 0, 0, 0, 0, 0], 6),
            omega=np.full((6, 6), 2.0),
            phase=np.zeros((6, 6)),
        ),
        duration=30.0,
        mpc=_fr3_settings(robot, 26),
        naive_damping=DampingRule(matrix=np.eye(6)),
        friction=False,
        posture=NullSpacePosture(q_nominal=q0),
    )


def _fr3_at_home(name: str, schedule: Schedule, duration: float, friction: bool,
                 pushes: tuple[Push, ...]) -> Scenario:
    """The FR3 holding its home pose (full 6-D task, null-space posture at home, the MPC's
    N = 30 settings), under ``schedule`` and ``pushes``."""
    robot = load_robot("fr3")
    p_home, R_home = TaskDynamics(robot).pose(FR3_HOME)
    settings = _fr3_settings(robot, 30)
    return Scenario(
        name=name,
        robot=robot,
        task=FULL_TASK,
        q0=FR3_HOME.copy(),
        qd0=np.zeros(robot.n),
        reference=SinusoidalPose(position=p_home, rotation=R_home),
        schedule=schedule,
        duration=duration,
        mpc=settings,
        naive_damping=DampingRule(ratio=settings.xi_ref),
        friction=friction,
        pushes=pushes,
        posture=NullSpacePosture(q_nominal=FR3_HOME.copy()),
    )


def _paper_fr3_contact() -> Scenario:
    schedule = Sinusoid(
        offset=as_matrix([600.0, 600, 600, 80, 80, 80], 6),
        amplitude=as_matrix([0.0, 100, 0, 0, 0, 0], 6),
        omega=np.full((6, 6), 1.0),
        phase=np.zeros((6, 6)),
    )
    pushes = (
        Push(1.0, 9.0, np.array([15.0, 0, 0, 0, 0, 0])),
        Push(19.0, 9.0, np.array([0, -15.0, 0, 0, 0, 0])),
        Push(40.0, 9.0, np.array([0, 0, 10.0, 0.5, 0, 0])),
    )
    return _fr3_at_home("paper-fr3-contact", schedule, 50.0, True, pushes)


def _stiffen_while_pushed() -> Scenario:
    low, high = np.diag([200.0, 600, 600, 80, 80, 80]), np.diag([2000.0, 600, 600, 80, 80, 80])
    schedule = Table(times=[2.0, 2.1, 4.0, 4.1], values=[low, high, high, low])
    pushes = (Push(0.5, 6.0, np.array([15.0, 0, 0, 0, 0, 0])),)
    return _fr3_at_home("stiffen-while-pushed", schedule, 8.0, False, pushes)


_BUILDERS = {
    "paper-1dof": _paper_1dof,
    "paper-fr3": _paper_fr3,
    "paper-fr3-contact": _paper_fr3_contact,
    "stiffen-while-pushed": _stiffen_while_pushed,
}


def make_scenario(name: str, *, friction: bool | None = None, **mpc_overrides) -> Scenario:
    """A scenario by name, optionally with friction and MPC settings overridden.

    Args:
        name: one of :data:`SCENARIOS`.
        friction: override the scenario's default (B off, C on).
        **mpc_overrides: fields of :class:`MpcSettings` to replace (e.g. ``solver="reference"``).
    """
    if name not in _BUILDERS:
        raise ScenarioError(f"unknown scenario {name!r}: choose one of {', '.join(SCENARIOS)}")
    scenario = _BUILDERS[name]()
    if friction is not None:
        scenario = replace(scenario, friction=friction)
    if mpc_overrides:
        unknown = set(mpc_overrides) - set(MpcSettings.__dataclass_fields__)
        if unknown:
            raise ScenarioError(f"unknown MPC settings {sorted(unknown)}")
        scenario = replace(scenario, mpc=replace(scenario.mpc, **mpc_overrides))
    return scenario
