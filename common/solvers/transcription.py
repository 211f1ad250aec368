"""Pieces of the OCP transcription shared by the CasADi-based backends.

The exact step of eq. 10–11, written once in CasADi symbols: in modal coordinates (m
independent oscillators) and in task coordinates, y ↦ H_i⁻ᵀ (modal step of H_iᵀ y); and the
packings of a :class:`~vicmpc.common.horizon.Horizon` into per-step parameter columns that the
symbolic functions take (task coordinates, and modal coordinates with the basis change
T_i = H_{i+1}ᵀ H_i⁻ᵀ).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..horizon import Horizon
from ..oscillator import transition_ca


def step_parameter_count(m: int) -> int:
    """Length of one step's parameter column [vec H_iᵀ; vec H_i⁻ᵀ; f_i; Δt]."""
    return 2 * m * m + m + 1


def split_step_parameters(p, m: int) -> tuple:
    """(H_iᵀ, H_i⁻ᵀ, f_i, Δt) from one symbolic parameter column of :func:`step_parameters`."""
    HT = ca.reshape(p[: m * m], m, m)
    HinvT = ca.reshape(p[m * m : 2 * m * m], m, m)
    return HT, HinvT, p[2 * m * m : 2 * m * m + m], p[2 * m * m + m]


def modal_step_expression(eta, eta_rate, v, xi, f, dt) -> tuple[ca.SX, ca.SX]:
    """One exact step of the m decoupled modal oscillators (eq. 10): (η, η̇) ↦ (η′, η̇′)."""
    pos, rate = [], []
    for k in range(v.shape[0]):
        p11, p12, p21, p22 = transition_ca(v[k], xi[k], dt)
        offset = f[k] / v[k]
        delta = eta[k] - offset
        pos.append(offset + p11 * delta + p12 * eta_rate[k])
        rate.append(p21 * delta + p22 * eta_rate[k])
    return ca.vertcat(*pos), ca.vertcat(*rate)


def step_expression(z, v, xi, HT, HinvT, f, dt) -> ca.SX:
    """One exact step in task coordinates: y ↦ H⁻ᵀ(modal step of Hᵀy), same for ẏ."""
    m = v.shape[0]
    pos, rate = modal_step_expression(ca.mtimes(HT, z[:m]), ca.mtimes(HT, z[m:]), v, xi, f, dt)
    return ca.vertcat(ca.mtimes(HinvT, pos), ca.mtimes(HinvT, rate))


def inverse_bases(horizon: Horizon, H: np.ndarray) -> np.ndarray:
    """H_i⁻¹ for a stack of the horizon's bases (…, m, m): Λ = H_i H_iᵀ gives H_i⁻¹ = H_iᵀ Λ⁻¹,
    one inverse of Λ instead of one per step."""
    return np.swapaxes(H, -1, -2) @ np.linalg.inv(horizon.problem.Lambda)


def step_parameters(horizon: Horizon, inverses: np.ndarray | None = None) -> np.ndarray:
    """Per-step parameters [vec(H_iᵀ); vec(H_i⁻ᵀ); f_i; Δt] as columns (m² + m² + m + 1, N).

    ``inverses``: the H_i⁻¹ (N, m, m) if already known (e.g. :func:`inverse_bases`), else
    each is inverted."""
    N, m = horizon.N, horizon.m
    H = horizon.H[:N]
    out = np.empty((N, step_parameter_count(m)))
    # vec(·) is column-major: vec(Hᵀ) lists H in C order, vec(H⁻ᵀ) lists H⁻¹ in C order
    out[:, : m * m] = H.reshape(N, m * m)
    out[:, m * m : 2 * m * m] = (np.linalg.inv(H) if inverses is None
                                 else inverses).reshape(N, m * m)
    out[:, 2 * m * m : 2 * m * m + m] = horizon.modal_force
    out[:, -1] = horizon.dt
    return out.T


def modal_step_parameter_count(m: int) -> int:
    """Length of one step's parameter column in modal coordinates [vec T_i; f_i; Δt]."""
    return m * m + m + 1


def split_modal_step_parameters(p, m: int) -> tuple:
    """(T_i, f_i, Δt) from one symbolic column of :func:`modal_step_parameters`."""
    return ca.reshape(p[: m * m], m, m), p[m * m : m * m + m], p[m * m + m]


def modal_step_parameters(horizon: Horizon, inverses: np.ndarray | None = None) -> np.ndarray:
    """Per-step parameters in modal coordinates as columns (m² + m + 1, N).

    The state of step i is ζ_i = [H_iᵀ y_i; H_iᵀ ẏ_i]; after the modal step it is carried
    into the next step's coordinates by T_i = H_{i+1}ᵀ H_i⁻ᵀ (the only coupling of the modes).
    ``inverses``: H_0⁻¹ … H_{N−1}⁻¹ if already known (:func:`inverse_bases`).
    """
    N, m = horizon.N, horizon.m
    H = horizon.H
    if inverses is None:
        inverses = inverse_bases(horizon, H[:N])
    out = np.empty((N, modal_step_parameter_count(m)))
    # vec(T_i) (column-major) lists T_iᵀ = H_i⁻¹ H_{i+1} in C order
    out[:, : m * m] = (inverses[:N] @ H[1:]).reshape(N, m * m)
    out[:, m * m : m * m + m] = horizon.modal_force
    out[:, -1] = horizon.dt
    return out.T


def plan_parameter_symbols(m: int, N: int) -> tuple[ca.SX, ...]:
    """The symbols of a plan's parameters, all but the initial state: (steps, v_ref, ξ_ref,
    w², η), the step columns (``step_parameter_count(m)``, N) of :func:`step_parameters` and
    the cost's references (m, N) and weights (m; 1) of eq. 12."""
    return (ca.SX.sym("steps", step_parameter_count(m), N), ca.SX.sym("v_ref", m, N),
            ca.SX.sym("xi_ref", m, N), ca.SX.sym("w2", m), ca.SX.sym("eta"))


def plan_parameter_vector(steps, v_ref, xi_ref, w2, eta) -> ca.SX:
    """The symbols of :func:`plan_parameter_symbols` as one column, in the order of
    :func:`plan_parameters`."""
    return ca.vertcat(ca.vec(steps), ca.vec(v_ref), ca.vec(xi_ref), w2, eta)


def plan_parameters(horizon: Horizon) -> np.ndarray:
    """The values of :func:`plan_parameter_vector` for ``horizon``: its step columns, v_ref,
    ξ_ref, w² and η."""
    p = horizon.problem
    return np.concatenate([step_parameters(horizon).ravel(order="F"), horizon.v_ref.ravel(),
                           p.xi_ref.ravel(), p.w**2, [p.eta]])
