"""Pieces of the OCP transcription shared by the CasADi-based backends.

The exact step of eq. 10–11 in task coordinates, y ↦ H_i⁻ᵀ (modal step of H_iᵀ y), written
once in CasADi symbols, and the packing of a :class:`~vicmpc.common.ocp.Horizon` into the
numeric parameter vector the symbolic functions take.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..ocp import Horizon
from ..oscillator import transition_ca


@dataclass(frozen=True)
class RolloutSymbols:
    """Symbolic parameters of the prediction over N steps in task dimension m.

    Attributes:
        z0: initial error state (2m).
        dt: step length Δt.
        HT: H_iᵀ per step (N matrices m×m).
        HinvT: H_i⁻ᵀ per step (N matrices m×m).
        f: modal force H_i⁻¹F_ext, one column per step (m×N).
    """

    z0: ca.SX
    dt: ca.SX
    HT: list
    HinvT: list
    f: ca.SX

    @staticmethod
    def make(m: int, N: int) -> RolloutSymbols:
        return RolloutSymbols(
            z0=ca.SX.sym("z0", 2 * m),
            dt=ca.SX.sym("dt"),
            HT=[ca.SX.sym(f"HT{i}", m, m) for i in range(N)],
            HinvT=[ca.SX.sym(f"HinvT{i}", m, m) for i in range(N)],
            f=ca.SX.sym("f", m, N),
        )

    def vector(self) -> ca.SX:
        """All parameters in the order of :func:`pack_rollout`."""
        return ca.vertcat(
            self.z0, self.dt, *[ca.vec(h) for h in self.HT], *[ca.vec(h) for h in self.HinvT],
            ca.vec(self.f),
        )


def exact_step(sym: RolloutSymbols, i: int, z, v, xi) -> ca.SX:
    """z_{i+1} = h(z_i, ξ_i, v_i, H_i, F_ext) (eq. 11) with the exact modal transition."""
    return step_expression(z, v, xi, sym.HT[i], sym.HinvT[i], sym.f[:, i], sym.dt)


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


def pack_rollout(horizon: Horizon) -> np.ndarray:
    """Numeric values of :meth:`RolloutSymbols.vector` for a horizon (column-major blocks)."""
    H = horizon.H[: horizon.N]
    HinvT = np.linalg.inv(H).transpose(0, 2, 1)
    return np.concatenate(
        [
            horizon.problem.z0,
            [horizon.dt],
            *[h.T.ravel(order="F") for h in H],
            *[h.ravel(order="F") for h in HinvT],
            horizon.modal_force.ravel(),
        ]
    )
