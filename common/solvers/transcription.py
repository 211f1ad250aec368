"""Pieces of the OCP transcription shared by the CasADi-based backends.

The exact step of eq. 10–11 in task coordinates, y ↦ H_i⁻ᵀ (modal step of H_iᵀ y), written
once in CasADi symbols, and the one packing of a :class:`~vicmpc.common.ocp.Horizon` into
per-step parameter columns that every symbolic function takes.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..ocp import Horizon
from ..oscillator import transition_ca


def step_parameter_count(m: int) -> int:
    """Length of one step's parameter column [vec H_iᵀ; vec H_i⁻ᵀ; f_i; Δt]."""
    return 2 * m * m + m + 1


def split_step_parameters(p, m: int) -> tuple:
    """(H_iᵀ, H_i⁻ᵀ, f_i, Δt) from one symbolic parameter column of :func:`step_parameters`."""
    HT = ca.reshape(p[: m * m], m, m)
    HinvT = ca.reshape(p[m * m : 2 * m * m], m, m)
    return HT, HinvT, p[2 * m * m : 2 * m * m + m], p[2 * m * m + m]


def step_expression(z, v, xi, HT, HinvT, f, dt) -> ca.SX:
    """One exact step in task coordinates: y ↦ H⁻ᵀ(modal step of Hᵀy), same for ẏ."""
    m = v.shape[0]
    y, yd = z[:m], z[m:]
    eta = ca.mtimes(HT, y)
    eta_rate = ca.mtimes(HT, yd)
    pos, rate = [], []
    for k in range(m):
        p11, p12, p21, p22 = transition_ca(v[k], xi[k], dt)
        offset = f[k] / v[k]
        delta = eta[k] - offset
        pos.append(offset + p11 * delta + p12 * eta_rate[k])
        rate.append(p21 * delta + p22 * eta_rate[k])
    return ca.vertcat(ca.mtimes(HinvT, ca.vertcat(*pos)), ca.mtimes(HinvT, ca.vertcat(*rate)))


def step_parameters(horizon: Horizon) -> np.ndarray:
    """Per-step parameters [vec(H_iᵀ); vec(H_i⁻ᵀ); f_i; Δt] as columns (m² + m² + m + 1, N)."""
    H = horizon.H[: horizon.N]
    HinvT = np.linalg.inv(H).transpose(0, 2, 1)
    columns = [
        np.concatenate([h.T.ravel(order="F"), hit.ravel(order="F"), f, [horizon.dt]])
        for h, hit, f in zip(H, HinvT, horizon.modal_force, strict=True)
    ]
    return np.stack(columns, axis=1)
