"""A problem of eq. 12–13 prepared for solving: eq. 6 at every step, the exact prediction.

:func:`prepare` double-diagonalises Λ and every K_ref(t_j + iΔt) of an :class:`.ocp.OcpProblem`
with continuous slots into a :class:`Horizon`; on it every solver backend shares the exact
prediction of eq. 10–11 (:func:`predict`, the step of :mod:`.oscillator`), the cost of eq. 12
and the terminal check of eq. 13.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .diagonalisation import ModeTracker
from .errors import GainError
from .ocp import OcpProblem
from .oscillator import modal_step_np, transition_np
from .tick import TickKernel, tick_kernel
from .tick_layout import CONSTANTS, STEPS_MAX


@lru_cache(maxsize=8)
def _horizon_kernel(m: int) -> TickKernel | None:
    return tick_kernel(m, m)


def horizon_modes(Lambda: np.ndarray, K: np.ndarray,
                  H0: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Eq. 6 for one Λ and each K of a stack (N+1, m, m), slots continuing H0 and then each
    previous step (what :meth:`.diagonalisation.ModeTracker.update_many` computes, to
    round-off): H (N+1, m, m) and v (N+1, m); None where the kernel cannot be built or the
    stack has more than :data:`STEPS_MAX` steps.

    Raises:
        GainError: Λ or a K of the stack is not positive definite (naming the step).
    """
    m, steps = Lambda.shape[0], len(K)
    kernel = _horizon_kernel(m)
    if kernel is None or steps > STEPS_MAX:
        return None
    kernel.Lambda[:] = Lambda
    kernel.H[:] = H0
    kernel.K_stack[:steps] = K
    kernel.context.steps = steps
    status = kernel.modes_stack()
    if status != CONSTANTS["OK"]:
        what = "Λ" if status == CONSTANTS["SINGULAR"] else f"K_ref[{kernel.context.failed_step}]"
        raise GainError(f"{what} is not positive definite")
    return kernel.H_stack[:steps].copy(), kernel.v_stack[:steps].copy()


@dataclass(frozen=True)
class Horizon:
    """A problem prepared for solving: eq. 6 at every step, in slot order.

    Attributes:
        problem: the problem.
        H: slot-ordered H_i for i = 0..N (N+1, m, m).
        v_ref: reference transformed eigenvalues v_ref,i (N, m).
        modal_force: f_i = H_i⁻¹ F_ext (N, m).
        target: [K_ref(T)⁻¹ F_ext; 0] (2m,).
        v_lower, v_upper: bounds on v_i (N, m).
    """

    problem: OcpProblem
    H: np.ndarray
    v_ref: np.ndarray
    modal_force: np.ndarray
    target: np.ndarray
    v_lower: np.ndarray
    v_upper: np.ndarray

    @property
    def m(self) -> int:
        return self.problem.m

    @property
    def N(self) -> int:
        return self.problem.N

    @property
    def dt(self) -> float:
        return self.problem.dt


def reference_modes(Lambda: np.ndarray, K_ref: np.ndarray,
                    H0: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 6 for Λ and each K_ref(t_j + iΔt) of a stack (N+1, m, m), slots continuing H0
    (None: ordered by the task axes): H (N+1, m, m) and v_ref (N+1, m). The loop checks a
    received plan against the bounds of these (:mod:`.safety`), as the optimiser solved it."""
    modes = None if H0 is None else horizon_modes(Lambda, K_ref, H0)
    return modes or ModeTracker(H0).update_many(Lambda, K_ref)


def prepare(problem: OcpProblem) -> Horizon:
    """Double-diagonalise every step of the horizon with continuous slots (eq. 6)."""
    H, v_ref = reference_modes(problem.Lambda, problem.K_ref, problem.H0)
    N, m = problem.N, problem.m
    # H_i⁻¹ F for every step in one batched LAPACK call (the same solves, one at a time)
    force = np.broadcast_to(np.asarray(problem.F_ext, dtype=float), (N, m))[..., None]
    modal_force = np.linalg.solve(H[:N], force)[..., 0]
    target = np.concatenate([np.linalg.solve(problem.K_ref[-1], problem.F_ext), np.zeros(m)])
    v_lower, v_upper = problem.bounds.v_box(v_ref[:-1])
    return Horizon(
        problem=problem,
        H=H,
        v_ref=v_ref[:-1],
        modal_force=modal_force,
        target=target,
        v_lower=v_lower,
        v_upper=v_upper,
    )


def predict(horizon: Horizon, v: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Exact prediction z_0..z_N (N+1, 2m) of eq. 10–11 for the plan (v, ξ), each (N, m)."""
    m, N, dt = horizon.m, horizon.N, horizon.dt
    transitions = transition_np(v, xi, dt)  # all steps at once; the steps are small products
    H = horizon.H[:N]
    H_inv_T = np.linalg.inv(H).transpose(0, 2, 1)
    z = np.empty((N + 1, 2 * m))
    z[0] = horizon.problem.z0
    for i in range(N):
        eta, eta_rate = modal_step_np(
            H[i].T @ z[i, :m], H[i].T @ z[i, m:], v[i], xi[i], horizon.modal_force[i], dt,
            transition=tuple(entry[i] for entry in transitions))
        z[i + 1, :m] = H_inv_T[i] @ eta
        z[i + 1, m:] = H_inv_T[i] @ eta_rate
    return z


def cost(horizon: Horizon, v: np.ndarray, xi: np.ndarray) -> float:
    """Objective of eq. 12."""
    p = horizon.problem
    return float(np.sum((p.w * (v - horizon.v_ref)) ** 2) + p.eta * np.sum((xi - p.xi_ref) ** 2))


def terminal_excess(horizon: Horizon, z_N: np.ndarray) -> np.ndarray:
    """|z_N − target| − ε element-wise (2m,): ≤ 0 where eq. 13 holds."""
    return np.abs(z_N - horizon.target) - horizon.problem.eps

