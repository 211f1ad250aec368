"""Task-space dynamics of eq. 2 with Pinocchio, and the task-space error.

Task coordinates. A task space is a selection of end-effector translation axes (world frame)
and, optionally, the orientation. The orientation error is the rotation log of R_refᵀR,

    x̃_o = log₃(R_refᵀ R)  (a rotation vector in the reference frame, in [rad]),

which is valid at the FR3 home pose (where absolute roll-pitch-yaw angles sit on the ±π wrap,
docs/method.md). Its Jacobian is ``J_o = Jlog₃(R_refᵀR) Rᵀ J_ω`` (J_ω: world angular Jacobian),
so that d/dt x̃ = J q̇ − ẋ_ref holds exactly, and eq. 2–4 use this J throughout. The orientation
reference is constant (ẋ_ref has no rotational part).

The paper's 1-DoF example uses the same code with ``TaskSpace(translation_axes=(0,),
orientation=False)``: x = q and J = [1] for a slide along x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from .errors import ModelError
from .robot import RobotModel

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class TaskSpace:
    """Which end-effector coordinates the impedance acts on.

    Attributes:
        translation_axes: world-frame translation axes used, in order (0 = x, 1 = y, 2 = z).
        orientation: whether the three orientation coordinates follow the translations.
    """

    translation_axes: tuple[int, ...] = (0, 1, 2)
    orientation: bool = True

    @property
    def m(self) -> int:
        """Task-space dimension."""
        return len(self.translation_axes) + (3 if self.orientation else 0)

    def axis_names(self) -> list[str]:
        """Names of the task coordinates, e.g. ``['x', 'y', 'z', 'rx', 'ry', 'rz']``."""
        names = [("x", "y", "z")[a] for a in self.translation_axes]
        return names + (["rx", "ry", "rz"] if self.orientation else [])


FULL_TASK = TaskSpace()
SLIDE_X_TASK = TaskSpace(translation_axes=(0,), orientation=False)


@dataclass(frozen=True)
class PoseReference:
    """The reference x_ref(t) at one instant.

    Attributes:
        position: reference position in [m], world frame (3,).
        velocity: its time derivative in [m/s] (3,).
        acceleration: its second time derivative in [m/s²] (3,).
        rotation: constant reference orientation R_ref (3, 3).
    """

    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))


class TaskState(NamedTuple):
    """Everything the impedance law, the observer and the MPC need at one instant.

    Shapes: n joints, m task coordinates. Units SI (m, rad, kg, N, Nm, s). A named tuple, not
    a dataclass: one is made every tick, and a tuple is made in a fraction of the time.
    """

    x_err: np.ndarray  #: x̃ (m,)
    xd_err: np.ndarray  #: x̃̇ (m,)
    J: np.ndarray  #: task Jacobian ∂x̃/∂q (m, n)
    Jdot_qd: np.ndarray  #: J̇ q̇ (m,)
    Lambda: np.ndarray  #: Λ = (J M⁻¹ Jᵀ)⁻¹ (m, m), eq. 2
    mu: np.ndarray  #: μ = Λ (J M⁻¹ C − J̇) J# (m, m), eq. 2
    J_pinv_dyn: np.ndarray  #: J# = M⁻¹ Jᵀ Λ (n, m), eq. 2
    M: np.ndarray  #: joint inertia (n, n), armature included
    M_inv: np.ndarray  #: M⁻¹ (n, n)
    C: np.ndarray  #: Coriolis matrix (n, n), Ṁ − 2C skew-symmetric
    coriolis: np.ndarray  #: C q̇ (n,)
    gravity: np.ndarray  #: g(q) (n,)
    position: np.ndarray  #: end-effector position, world (3,)
    rotation: np.ndarray  #: end-effector orientation, world (3, 3)
    orientation_map: np.ndarray  #: A = Jlog₃(R_refᵀR) (3, 3), identity without orientation


class JointTerms(NamedTuple):
    """What Pinocchio computes at (q, q̇) for one tick (arrays Pinocchio allocated for it)."""

    M: np.ndarray  #: joint inertia (n, n)
    M_inv: np.ndarray  #: M⁻¹ (n, n)
    C: np.ndarray  #: Coriolis matrix (n, n)
    gravity: np.ndarray  #: g(q) (n,)
    J6: np.ndarray  #: frame Jacobian, local-world-aligned (6, n)
    dJ6: np.ndarray  #: its time variation (6, n)
    position: np.ndarray  #: frame position, world (3,)
    rotation: np.ndarray  #: frame orientation, world (3, 3)


class TaskDynamics:
    """Evaluates eq. 2 and the task-space error for one robot and task space.

    Args:
        robot: the loaded model.
        task: the task space; defaults to full pose (m = 6).
    """

    def __init__(self, robot: RobotModel, task: TaskSpace = FULL_TASK):
        self.robot = robot
        self.task = task
        self.model = robot.pin_model
        self.data = self.model.createData()
        self.frame = robot.ee_frame
        self._rows = list(task.translation_axes)
        if task.m > self.model.nv:
            raise ModelError(
                f"task space of dimension {task.m} on a {self.model.nv}-DoF robot: "
                "choose fewer task coordinates"
            )

    @property
    def m(self) -> int:
        return self.task.m

    @property
    def n(self) -> int:
        return int(self.model.nv)

    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position (3,) and rotation (3, 3) at joint position q."""
        pin.framesForwardKinematics(self.model, self.data, q)
        placement = self.data.oMf[self.frame]
        return placement.translation.copy(), placement.rotation.copy()

    def update(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Run Pinocchio's algorithms at (q, q̇): its data then holds M, M⁻¹, C, g, the joint
        Jacobians J, J̇, the joint velocities and the frame's placement (:meth:`arrays`)."""
        model, data = self.model, self.data
        # Pinocchio 3+ leaves the full symmetric M from crba and M⁻¹ from computeMinverse
        pin.crba(model, data, q)
        pin.computeMinverse(model, data, q)
        # computeCoriolisMatrix's forward pass leaves the joint Jacobians J, J̇ and the joint
        # placements and velocities that computeJointJacobiansTimeVariation would (the same
        # operations, bit for bit): the frame's Jacobians are read from there
        pin.computeCoriolisMatrix(model, data, q, qd)
        pin.computeGeneralizedGravity(model, data, q)
        pin.updateFramePlacements(model, data)

    def arrays(self) -> dict[str, np.ndarray]:
        """Pinocchio's own arrays that :meth:`update` fills (views of its data, overwritten by
        the next update; the data outlives them only as long as this object):

        ``M``, ``Minv``, ``C`` (n, n), ``g`` (n,), the joint Jacobians ``J`` and ``dJ`` (6, n),
        ``ov``: the frame's parent joint velocity [v; ω] in the world frame (6,), and the
        frame's ``position`` (3,) and ``rotation`` (3, 3).
        """
        data = self.data
        joint = self.model.frames[self.frame].parentJoint
        placement = data.oMf[self.frame]
        n = self.n  # the bindings give a 1-DoF model's J (6, 1) as (6,)
        return {"M": data.M, "Minv": data.Minv, "C": data.C, "g": data.g,
                "J": data.J.reshape(6, n), "dJ": data.dJ.reshape(6, n),
                "ov": data.ov[joint].vector, "position": placement.translation,
                "rotation": placement.rotation}

    def support(self) -> np.ndarray:
        """1 for each joint velocity that moves the frame, else 0 (n,): the columns its
        Jacobian fills."""
        mask = np.zeros(self.n)
        for joint in list(self.model.supports[self.model.frames[self.frame].parentJoint])[1:]:
            start = self.model.joints[joint].idx_v
            mask[start:start + self.model.joints[joint].nv] = 1.0
        return mask

    def terms(self, q: np.ndarray, qd: np.ndarray, copy: bool = True) -> JointTerms:
        """Pinocchio's joint-space terms and the frame's Jacobians and pose at (q, q̇).

        With ``copy=False`` M, M⁻¹, C, g and the pose are Pinocchio's own arrays, overwritten
        by the next call (for a caller that copies them into buffers of its own at once).
        """
        model, data = self.model, self.data
        keep = np.copy if copy else _same
        self.update(q, qd)
        # reshape: for a 1-DoF model the bindings return (6,) instead of (6, 1)
        J6 = pin.getFrameJacobian(model, data, self.frame, _LWA).reshape(6, -1)
        dJ6 = pin.getFrameJacobianTimeVariation(model, data, self.frame, _LWA).reshape(6, -1)
        placement = data.oMf[self.frame]
        return JointTerms(keep(data.M), keep(data.Minv), keep(data.C), keep(data.g), J6, dJ6,
                          keep(placement.translation), keep(placement.rotation))

    def evaluate(self, q: np.ndarray, qd: np.ndarray, ref: PoseReference) -> TaskState:
        """Task-space quantities of eq. 2 and the error x̃, x̃̇ at (q, q̇) against ``ref``.

        Args:
            q: joint positions in [rad] (n,).
            qd: joint velocities in [rad/s] (n,).
            ref: the reference pose at this instant.
        """
        terms = self.terms(q, qd)
        M, M_inv, C, gravity = terms.M, terms.M_inv, terms.C, terms.gravity
        J6, dJ6, p, R = terms.J6, terms.dJ6, terms.position, terms.rotation
        coriolis = C @ qd

        rows = self._rows
        J_parts = [J6[rows]]
        dJ_parts = [dJ6[rows]]
        err_parts = [(p - ref.position)[rows]]
        ref_rate = [ref.velocity[rows]]
        ref_acc = [ref.acceleration[rows]]
        A = np.eye(3)
        if self.task.orientation:
            maps = rotation_maps(terms, ref, qd)
            A, J_body, omega_b = maps.A, maps.J_body, maps.omega_body
            dJ_body = R.T @ dJ6[3:] - pin.skew(omega_b) @ J_body
            J_parts.append(A @ J_body)
            dJ_parts.append(maps.dA @ J_body + A @ dJ_body)
            err_parts.append(maps.error)
            ref_rate.append(np.zeros(3))
            ref_acc.append(np.zeros(3))
        J = np.vstack(J_parts)
        dJ = np.vstack(dJ_parts)
        JMinv = J @ M_inv
        Lambda = np.linalg.inv(JMinv @ J.T)
        Lambda = 0.5 * (Lambda + Lambda.T)
        J_pinv_dyn = JMinv.T @ Lambda
        mu = Lambda @ (JMinv @ C - dJ) @ J_pinv_dyn
        return TaskState(
            x_err=np.concatenate(err_parts),
            xd_err=J @ qd - np.concatenate(ref_rate),
            J=J,
            Jdot_qd=dJ @ qd,
            Lambda=Lambda,
            mu=mu,
            J_pinv_dyn=J_pinv_dyn,
            M=M,
            M_inv=M_inv,
            C=C,
            coriolis=coriolis,
            gravity=gravity,
            position=p,
            rotation=R,
            orientation_map=A,
        )

    def reference_acceleration(self, ref: PoseReference) -> np.ndarray:
        """ẍ_ref in task coordinates (m,)."""
        parts = [ref.acceleration[self._rows]]
        if self.task.orientation:
            parts.append(np.zeros(3))
        return np.concatenate(parts)

    def wrench_to_task(self, state: TaskState, wrench: np.ndarray) -> np.ndarray:
        """Map a world-frame wrench [f; τ] at the end-effector to task coordinates F (m,).

        F is defined by Jᵀ F = J_vᵀ f + J_ωᵀ τ (eq. 1): translations keep f, and the
        orientation part is A⁻ᵀ Rᵀ τ with A = Jlog₃(R_refᵀR).
        """
        parts = [wrench[:3][self._rows]]
        if self.task.orientation:
            parts.append(np.linalg.solve(state.orientation_map.T, state.rotation.T @ wrench[3:]))
        return np.concatenate(parts)


class RotationMaps(NamedTuple):
    """The orientation error's maps at one instant (Pinocchio's log₃ and Jlog₃)."""

    error: np.ndarray  #: x̃_o = log₃(R_refᵀR) (3,)
    A: np.ndarray  #: Jlog₃(R_refᵀR) (3, 3)
    dA: np.ndarray  #: its time derivative (3, 3)
    J_body: np.ndarray  #: Rᵀ J_ω, the body angular Jacobian (3, n)
    omega_body: np.ndarray  #: ω_b = J_body q̇ (3,)


def rotation_maps(terms: JointTerms, ref: PoseReference, qd: np.ndarray) -> RotationMaps:
    """log₃, Jlog₃ and its rate at the frame's orientation against ``ref`` (the loop's compiled
    tick uses these too: Pinocchio's own numbers in both)."""
    R = terms.rotation
    E = ref.rotation.T @ R
    J_body = R.T @ terms.J6[3:]
    omega_b = J_body @ qd
    return RotationMaps(pin.log3(E), pin.Jlog3(E), _orientation_map_rate(E, omega_b), J_body,
                        omega_b)


def _same(array: np.ndarray) -> np.ndarray:
    return array


def _orientation_map_rate(E: np.ndarray, omega_b: np.ndarray) -> np.ndarray:
    """d/dt Jlog₃(E) for Ė = E [ω_b]ₓ, by a central difference along the motion (3, 3)."""
    speed = math.sqrt(omega_b.dot(omega_b))  # what np.linalg.norm computes, without its checks
    if speed < 1e-12:
        return np.zeros((3, 3))
    h = 1e-5 / speed
    plus = pin.Jlog3(E @ pin.exp3(omega_b * h))
    minus = pin.Jlog3(E @ pin.exp3(-omega_b * h))
    return (plus - minus) / (2.0 * h)
