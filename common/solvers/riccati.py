"""Compiled Newton kernels of the interior-point backend: second derivatives and a Riccati solve.

The interior-point backend (:mod:`.interior`) takes exact Newton steps on the condensed
problem, whose only variables are the scaled plan x_k = [v_k / v_ref,k; ξ_k] (k = 0..N−1, 2m
each). The state is kept in the modal coordinates of each step, ζ_k = [H_kᵀ y_k; H_kᵀ ẏ_k]:
one step is ζ_{k+1} = 𝒯_k ψ_k(ζ_k, x_k) with ψ_k the m independent exact oscillator steps
(eq. 10–11) and 𝒯_k = diag(T_k, T_k), T_k = H_{k+1}ᵀ H_k⁻ᵀ, the only coupling of the modes.
So Φ_k = ∂ψ_k/∂ζ_k and Bψ_k = ∂ψ_k/∂x_k are sparse (2×2 blocks per mode). Because ψ_k is
affine in ζ_k, the Hessian of a terminal function λ_Nᵀ z_N(x) has no state–state blocks,
only per-step ones taken with the costates λ_k = Φ_kᵀ 𝒯_kᵀ λ_{k+1}:

    Huu_k = ∂²(λ_{k+1}ᵀ 𝒯_k ψ_k)/∂x_k²,   Huz_k = ∂²(λ_{k+1}ᵀ 𝒯_k ψ_k)/∂x_k ∂ζ_k,

and the Newton system is the linear–quadratic problem

    minimise  Σ_k ½ δx_kᵀ (Huu_k + diag R_k) δx_k + δx_kᵀ Huz_k δζ_k + r_kᵀ δx_k
              + ½ δz_Nᵀ diag(P_N) δz_N + p_Nᵀ δz_N
    s.t.      δζ_{k+1} = 𝒯_k (Φ_k δζ_k + Bψ_k δx_k),  δζ_0 = 0,  δz_N = 𝓜 δζ_N,

solved by the Riccati recursion in O(N (2m)³) instead of O((2mN)³); 𝓜 = diag(H_N⁻ᵀ, H_N⁻ᵀ).
R_k, r_k carry the cost and the barriers of the bounds, P_N, p_N the terminal box.

Three CasADi functions per (m, N) (and the rollout :func:`final_state_function`), generated
as C and compiled like :mod:`.kernels` (cached, with the same fallback to CasADi's virtual
machine):

- derivatives: (ζ_0, X, params, scale, 𝓜, λ_N) ↦ (z_N, Φ, Bψ, Huu, Huz, g), g_k = ∂(λ_Nᵀz_N)/∂x_k;
  each mode's exact step switches at run time to the formula of its regime (under-, over- or
  near-critically damped) instead of evaluating all three
  (:func:`.stages.switched_stage_functions`, equal to the three-branch
  :func:`.stages.stage_functions`);
- factor: (params, Φ, Bψ, Huu, Huz, R, r, 𝓜, P_N, p_N) ↦ (δX, δz_N, pivots, L, W): per step the
  Cholesky factor L_k of the reduced Hessian and W_k = L_k⁻¹ Ruz_k; ``pivots`` holds each
  step's pivot (:func:`.unrolled.cholesky`), one ≤ 0 means the system is not convex (the
  factor then uses a floor) and the caller must regularise;
- resolve: the same solve for new r, p_N with the stored L, W, in O(N (2m)²).

:mod:`.iteration` composes them with the interior point's vector work and
:mod:`.iteration_kernel` binds those to numpy arrays (:func:`modal_data` gives a horizon's
inputs). Where a C compiler is present the iteration runs the same recursion hand-written
(:mod:`.native`), around the per-mode functions of :func:`.stages.mode_derivative_functions`;
these stay the specification it is tested against and the fallback.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..horizon import Horizon
from ..oscillator import regime_index_ca
from .stages import carry, carry_back, mode_functions, stage_functions, switched_stage_functions
from .transcription import (
    inverse_bases,
    modal_step_parameter_count,
    modal_step_parameters,
    split_modal_step_parameters,
)
from .unrolled import (
    backward_substitution,
    cholesky,
    forward_substitution,
    lower_matrix,
    symmetric_product,
)


def _reverse_blocks(matrix, width: int):
    return ca.horzcat(*ca.horzsplit(matrix, width)[::-1])


def _terminal_map(M):
    """𝓜 = diag(H_N⁻ᵀ, H_N⁻ᵀ): z_N = 𝓜 ζ_N (task coordinates from the last modal ones)."""
    return ca.diagcat(M, M)


@lru_cache(maxsize=16)
def _derivatives(m: int, N: int) -> ca.Function:
    n = 2 * m
    forward, second = switched_stage_functions(m)
    lam, p_sym = ca.SX.sym("lam", n), ca.SX.sym("p", modal_step_parameter_count(m))
    Phi_sym = ca.SX.sym("Phi", forward.sparsity_out(1))
    T = split_modal_step_parameters(p_sym, m)[0]
    costate = ca.Function(f"vicmpc_costate_{m}", [lam, p_sym, Phi_sym],
                          [ca.mtimes(Phi_sym.T, carry_back(T, lam))])

    zeta0 = ca.MX.sym("zeta0", n)
    X = ca.MX.sym("X", n, N)
    params = ca.MX.sym("params", modal_step_parameter_count(m), N)
    scales = ca.MX.sym("scales", n, N)
    M = ca.MX.sym("M", m, m)
    lam_N = ca.MX.sym("lam_N", n)  # in task coordinates
    terminal = _terminal_map(M)
    Zeta, Phi, Bpsi = forward.mapaccum(f"vicmpc_nfwd_{m}_{N}", N)(zeta0, X, params, scales)
    lam_zeta_N = ca.mtimes(terminal.T, lam_N)
    if N > 1:
        Phi_blocks = ca.horzsplit(Phi, n)
        param_blocks = ca.horzsplit(params, 1)
        backward = costate.mapaccum(f"vicmpc_ncost_{m}_{N}", N - 1)
        lam_back = backward(lam_zeta_N, ca.horzcat(*param_blocks[N - 1:0:-1]),
                            ca.horzcat(*Phi_blocks[N - 1:0:-1]))
        # column j of lam_back is λ_{N−1−j}; step k needs λ_{k+1}
        lam_next = ca.horzcat(_reverse_blocks(lam_back, 1), lam_zeta_N)
        Zeta_prev = ca.horzcat(zeta0, Zeta[:, : N - 1])
    else:
        lam_next, Zeta_prev = lam_zeta_N, zeta0
    Huu, Huz, G = second.map(f"vicmpc_nhmap_{m}_{N}", "serial", N, [], [])(
        Zeta_prev, X, params, scales, lam_next)
    return ca.Function(
        f"vicmpc_newton_derivatives_{m}_{N}", [zeta0, X, params, scales, M, lam_N],
        [ca.mtimes(terminal, Zeta[:, -1]), Phi, Bpsi, Huu, Huz, G])


def _transformed_cost_to_go(T, P):
    """P̃ = 𝒯ᵀ P 𝒯 for symmetric P, block by block (two symmetric blocks, one general)."""
    m = T.shape[0]
    P11, P12, P22 = P[:m, :m], P[:m, m:], P[m:, m:]
    A11 = symmetric_product(T, ca.mtimes(P11, T))
    A22 = symmetric_product(T, ca.mtimes(P22, T))
    A12 = ca.mtimes([T.T, P12, T])
    return ca.vertcat(ca.horzcat(A11, A12), ca.horzcat(A12.T, A22))


@lru_cache(maxsize=16)
def _riccati_steps(m: int) -> tuple[ca.Function, ca.Function, ca.Function]:
    """One backward step that factors, one that only re-solves, and one forward step."""
    n = 2 * m
    forward, second = stage_functions(m)
    P, pv = ca.SX.sym("P", n, n), ca.SX.sym("p", n)
    step_p = ca.SX.sym("step", modal_step_parameter_count(m))
    T = split_modal_step_parameters(step_p, m)[0]
    Phi, Bpsi = ca.SX.sym("Phi", forward.sparsity_out(1)), ca.SX.sym("B", forward.sparsity_out(2))
    Huu, Huz = ca.SX.sym("Huu", second.sparsity_out(0)), ca.SX.sym("Huz", second.sparsity_out(1))
    R, r = ca.SX.sym("R", n), ca.SX.sym("r", n)
    P_t = _transformed_cost_to_go(T, P)
    p_t = carry_back(T, pv)
    PB = ca.mtimes(P_t, Bpsi)
    Ruu = ca.densify(Huu) + ca.diag(R) + symmetric_product(Bpsi, PB)
    Ruz = ca.densify(Huz) + ca.mtimes(PB.T, Phi)
    L, pivot = cholesky(Ruu)
    W = forward_substitution(L, Ruz)  # L⁻¹ Ruz
    w = forward_substitution(L, r + ca.mtimes(Bpsi.T, p_t))  # L⁻¹ ru
    P_prev = symmetric_product(Phi, ca.mtimes(P_t, Phi)) - symmetric_product(W, W)
    p_prev = ca.mtimes(Phi.T, p_t) - ca.mtimes(W.T, w)
    factor = ca.Function(f"vicmpc_rback_{m}", [P, pv, step_p, Phi, Bpsi, Huu, Huz, R, r],
                         [P_prev, p_prev, lower_matrix(L), W, w, pivot])
    L_sym, W_sym = ca.SX.sym("L", n, n), ca.SX.sym("W", n, n)
    L_rows = [[L_sym[i, j] for j in range(n)] for i in range(n)]
    w_re = forward_substitution(L_rows, r + ca.mtimes(Bpsi.T, p_t))
    resolve = ca.Function(f"vicmpc_rresolve_{m}", [pv, step_p, Phi, Bpsi, L_sym, W_sym, r],
                          [ca.mtimes(Phi.T, p_t) - ca.mtimes(W_sym.T, w_re), w_re])
    dz, w_in = ca.SX.sym("dz", n), ca.SX.sym("w", n)
    du = -backward_substitution(L_rows, ca.mtimes(W_sym, dz) + w_in)
    forward_step = ca.Function(
        f"vicmpc_rfwd_{m}", [dz, step_p, Phi, Bpsi, L_sym, W_sym, w_in],
        [carry(T, ca.mtimes(Phi, dz) + ca.mtimes(Bpsi, du)), du])
    return factor, resolve, forward_step


@lru_cache(maxsize=16)
def _riccati(m: int, N: int) -> tuple[ca.Function, ca.Function]:
    """(factor-and-solve, re-solve with the stored factors) over the horizon."""
    n = 2 * m
    forward, second = stage_functions(m)
    factor_step, resolve_step, forward_step = _riccati_steps(m)
    params = ca.MX.sym("params", modal_step_parameter_count(m), N)
    Phis = ca.MX.sym("Phi", ca.repmat(forward.sparsity_out(1), 1, N))
    Bs = ca.MX.sym("B", ca.repmat(forward.sparsity_out(2), 1, N))
    Huus = ca.MX.sym("Huu", ca.repmat(second.sparsity_out(0), 1, N))
    Huzs = ca.MX.sym("Huz", ca.repmat(second.sparsity_out(1), 1, N))
    Rs, rs = ca.MX.sym("R", n, N), ca.MX.sym("r", n, N)
    Ls, Ws = ca.MX.sym("L", n, n * N), ca.MX.sym("W", n, n * N)
    M = ca.MX.sym("M", m, m)
    P_N, p_N = ca.MX.sym("P_N", n), ca.MX.sym("p_N", n)
    terminal = _terminal_map(M)
    rev = _reverse_blocks
    _, _, L_rev, W_rev, w_rev, pivots_rev = factor_step.mapaccum(
        f"vicmpc_rbwd_{m}_{N}", N, 2)(
        ca.mtimes([terminal.T, ca.diag(P_N), terminal]), ca.mtimes(terminal.T, p_N),
        rev(params, 1), rev(Phis, n), rev(Bs, n), rev(Huus, n), rev(Huzs, n), rev(Rs, 1),
        rev(rs, 1))
    L_fwd, W_fwd = rev(L_rev, n), rev(W_rev, n)
    forward_chain = forward_step.mapaccum(f"vicmpc_rfwdN_{m}_{N}", N)
    dZeta, dX = forward_chain(ca.DM.zeros(n), params, Phis, Bs, L_fwd, W_fwd, rev(w_rev, 1))
    factor = ca.Function(
        f"vicmpc_riccati_{m}_{N}", [params, Phis, Bs, Huus, Huzs, Rs, rs, M, P_N, p_N],
        [dX, ca.mtimes(terminal, dZeta[:, -1]), rev(pivots_rev, 1), L_fwd, W_fwd])
    _, w_rev2 = resolve_step.mapaccum(f"vicmpc_rrbwd_{m}_{N}", N, 1)(
        ca.mtimes(terminal.T, p_N), rev(params, 1), rev(Phis, n), rev(Bs, n), rev(Ls, n),
        rev(Ws, n), rev(rs, 1))
    dZeta2, dX2 = forward_chain(ca.DM.zeros(n), params, Phis, Bs, Ls, Ws, rev(w_rev2, 1))
    resolve = ca.Function(
        f"vicmpc_riccati_resolve_{m}_{N}", [params, Phis, Bs, Ls, Ws, rs, M, p_N],
        [dX2, ca.mtimes(terminal, dZeta2[:, -1])])
    return factor, resolve


def newton_functions(m: int, N: int) -> tuple[ca.Function, ca.Function, ca.Function]:
    """The symbolic (derivatives, factor, resolve) functions of the module docstring."""
    return (_derivatives(m, N), *_riccati(m, N))


@lru_cache(maxsize=16)
def final_state_function(m: int, N: int) -> ca.Function:
    """(ζ_0, X, params, scale, 𝓜) ↦ z_N: the exact rollout in modal coordinates, each mode's
    regime chosen at run time."""
    n = 2 * m
    mode_step = mode_functions()[0]
    zeta, x = ca.MX.sym("zeta", n), ca.MX.sym("x", n)
    p, scale = ca.MX.sym("p", modal_step_parameter_count(m)), ca.MX.sym("scale", n)
    T, f, dt = split_modal_step_parameters(p, m)
    psi = [mode_step(regime_index_ca(x[i] * scale[i], x[m + i] * scale[m + i], dt),
                     zeta[i], zeta[m + i], x[i], x[m + i], f[i], dt, scale[i], scale[m + i])
           for i in range(m)]
    next_zeta = carry(T, ca.vertcat(*[q[0] for q in psi], *[q[1] for q in psi]))
    step = ca.Function(f"vicmpc_mstep_{m}", [zeta, x, p, scale], [next_zeta])
    zeta0, X = ca.MX.sym("zeta0", n), ca.MX.sym("X", n, N)
    params = ca.MX.sym("params", modal_step_parameter_count(m), N)
    scales, M = ca.MX.sym("scales", n, N), ca.MX.sym("M", m, m)
    Zeta = step.mapaccum(f"vicmpc_mfinal_{m}_{N}", N)(zeta0, X, params, scales)
    return ca.Function(f"vicmpc_modal_final_{m}_{N}", [zeta0, X, params, scales, M],
                       [ca.mtimes(_terminal_map(M), Zeta[:, -1])])


def modal_data(horizon: Horizon) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ζ_0, per-step parameters (N, m² + m + 1), 𝓜's block H_N⁻ᵀ in CasADi's order) of a
    horizon, as the kernels take them."""
    m = horizon.m
    inverses = inverse_bases(horizon, horizon.H)  # H_0⁻¹ … H_N⁻¹, one inverse of Λ
    zeta0 = (horizon.problem.z0.reshape(2, m) @ horizon.H[0]).ravel()  # [H_0ᵀ y; H_0ᵀ ẏ]
    # (H_N⁻ᵀ)ᵀ = H_N⁻¹ in C order is H_N⁻ᵀ in CasADi's column-major order
    return zeta0, modal_step_parameters(horizon, inverses).T, inverses[-1]
