"""The plant interface and the MuJoCo FR3 emulator behind it.

A plant is what the 1 kHz loop talks to: it reports the joint state and takes a torque per
period. The emulator is :class:`MujocoPlant`; a libfranka backend will sit behind the same
:class:`Plant` protocol. Only the emulator can apply an external wrench (``set_wrench``) and
report it (``applied_wrench``): that is a test oracle, never an input of the controller.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import mujoco
import numpy as np

from .errors import ModelError
from .robot import EE_SITE, RobotModel


@dataclass(frozen=True)
class PlantState:
    """What a robot reports each period.

    Attributes:
        t: plant time in [s].
        q: joint positions in [rad] (n,).
        qd: joint velocities in [rad/s] (n,).
        tau: the joint torque commanded over the last period in [Nm] (n,).
    """

    t: float
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray


class Plant(Protocol):
    """A robot, emulated or real, driven one control period at a time."""

    n: int
    dt: float

    def state(self) -> PlantState:
        """The current joint state."""
        ...

    def step(self, tau: np.ndarray) -> PlantState:
        """Apply ``tau`` in [Nm] for one period ``dt`` and return the new state."""
        ...


class MujocoPlant:
    """The MuJoCo emulator of a robot model.

    Args:
        robot: the loaded model (the emulator uses its own copy of the MuJoCo model).
        q0: initial joint positions in [rad] (n,).
        qd0: initial joint velocities in [rad/s] (n,), default zero.
        friction: keep the identified joint damping and frictionloss (True), or make an ideal
            arm without either (False).
    """

    def __init__(
        self,
        robot: RobotModel,
        q0: np.ndarray,
        qd0: np.ndarray | None = None,
        friction: bool = True,
    ):
        self.model = mujoco.MjModel.from_xml_path(str(robot.path))
        if not friction:
            self.model.dof_damping[:] = 0.0
            self.model.dof_frictionloss[:] = 0.0
        if self.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
            raise ModelError(f"{robot.path.name} integrates with RK4, which MuJoCo cannot step "
                             "in two halves (how a wrench is applied): choose implicitfast, "
                             "implicit or Euler")
        self.data = mujoco.MjData(self.model)
        self.n = int(self.model.nv)
        self.dt = float(self.model.opt.timestep)
        self.friction = friction
        self._site = self.model.site(EE_SITE).id
        self._jac = np.zeros((6, self.n))
        self._wrench = np.zeros(6)
        self._wrench_bytes = self._wrench.tobytes()
        self._tau = np.zeros(self.n)
        self._pushed = False  # whether qfrc_applied holds a wrench
        self._pushing = False  # whether the wrench to apply is nonzero
        d = self.data
        # views of the data's arrays, taken once (each attribute read makes a new view)
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._qfrc_applied = d.qfrc_applied
        self._qpos[:] = q0
        self._qvel[:] = np.zeros(self.n) if qd0 is None else qd0
        mujoco.mj_forward(self.model, d)

    def state(self) -> PlantState:
        return PlantState(t=float(self.data.time), q=self._qpos.copy(), qd=self._qvel.copy(),
                          tau=self._tau.copy())

    @property
    def applied_wrench(self) -> np.ndarray:
        """The external wrench [f; τ] in [N, Nm] at the end-effector, world frame (6,)."""
        return self._wrench.copy()

    def set_wrench(self, wrench: np.ndarray) -> None:
        """Apply an external wrench [f; τ] at the end-effector site, world frame, from now on."""
        wrench = np.asarray(wrench, dtype=float)
        if wrench.shape != (6,) or not np.isfinite(wrench).all():
            raise ValueError(f"a wrench is 6 finite numbers [fx fy fz tx ty tz], got {wrench}")
        self._wrench = wrench.copy()
        self._wrench_bytes = self._wrench.tobytes()
        self._pushing = bool(wrench.any())

    def hold_wrench(self, wrench: np.ndarray) -> None:
        """:meth:`set_wrench` unless ``wrench`` (6,) is the one applied: a test that costs a
        fraction of a microsecond, for each period (it compares the float64 bytes)."""
        if wrench.tobytes() != self._wrench_bytes:
            self.set_wrench(wrench)

    def step(self, tau: np.ndarray) -> PlantState:
        m, d = self.model, self.data
        self._tau = tau = np.array(tau, dtype=float)
        self._ctrl[:] = tau
        if self._pushing:
            # the step's first half computes the kinematics at the state stepped from, where
            # the wrench's joint torques Jᵀ w are taken; the second half applies them
            mujoco.mj_step1(m, d)
            mujoco.mj_jacSite(m, d, self._jac[:3], self._jac[3:], self._site)
            np.matmul(self._jac.T, self._wrench, out=self._qfrc_applied)
            mujoco.mj_step2(m, d)
            self._pushed = True
        else:
            if self._pushed:
                self._qfrc_applied[:] = 0.0
                self._pushed = False
            mujoco.mj_step(m, d)
        # τ is a new array each step (never changed in place), so the state may share it
        return PlantState(float(d.time), self._qpos.copy(), self._qvel.copy(), tau)
