"""The compliance control law of eq. 3.

    τ_c = g + τ_null + Jᵀ Λ (J M⁻¹ C − J̇) q̇ + Jᵀ [ Λ ẍ_ref − μ x̃̇ − D_d x̃̇ − K_d x̃ ]     (eq. 3)

With it the closed loop is Λ x̃̈ + (μ + D_d) x̃̇ + K_d x̃ = F_ext (eq. 4), checked by
``tests/test_impedance.py``. The null-space posture term is dynamically consistent,

    τ_null = (I − Jᵀ J#ᵀ) (−K_n (q − q_nominal) − D_n q̇),

so J M⁻¹ τ_null = 0 and it does not disturb eq. 4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import TaskState


@dataclass(frozen=True)
class NullSpacePosture:
    """Joint-space posture spring in the null space.

    Attributes:
        q_nominal: posture in [rad] (n,).
        stiffness: K_n in [Nm/rad].
        damping: D_n in [Nm s/rad].
    """

    q_nominal: np.ndarray
    stiffness: float = 10.0
    damping: float = 2.0


def control_torque(
    state: TaskState,
    q: np.ndarray,
    qd: np.ndarray,
    K: np.ndarray,
    D: np.ndarray,
    xdd_ref: np.ndarray,
    posture: NullSpacePosture | None = None,
) -> np.ndarray:
    """τ_c of eq. 3 in [Nm] (n,).

    Args:
        state: task state at (q, q̇) (eq. 2 quantities and the error).
        q: joint positions in [rad] (n,).
        qd: joint velocities in [rad/s] (n,).
        K: stiffness K_d (m, m).
        D: damping D_d (m, m).
        xdd_ref: reference acceleration ẍ_ref in task coordinates (m,).
        posture: null-space posture term, or None for τ_null = 0.
    """
    J, Lambda = state.J, state.Lambda
    task_coriolis = Lambda @ (J @ (state.M_inv @ state.coriolis) - state.Jdot_qd)
    task_force = (
        Lambda @ xdd_ref - (state.mu + D) @ state.xd_err - K @ state.x_err + task_coriolis
    )
    tau = state.gravity + J.T @ task_force
    if posture is not None:
        joint = -posture.stiffness * (q - posture.q_nominal) - posture.damping * qd
        tau += joint - J.T @ (state.J_pinv_dyn.T @ joint)
    return tau
