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
  near-critically damped) instead of evaluating all three (:func:`_switched_stage_functions`,
  equal to the three-branch :func:`_stage_functions`);
- factor: (params, Φ, Bψ, Huu, Huz, R, r, 𝓜, P_N, p_N) ↦ (δX, δz_N, pivots, L, W): per step the
  Cholesky factor L_k of the reduced Hessian and W_k = L_k⁻¹ Ruz_k; ``pivots`` holds each
  step's pivot (:func:`cholesky`), one ≤ 0 means the system is not convex (the factor then
  uses a floor) and the caller must regularise;
- resolve: the same solve for new r, p_N with the stored L, W, in O(N (2m)²).

:mod:`.iteration` composes them with the interior point's vector work and binds them to
numpy arrays (:func:`modal_data` gives a horizon's inputs). Where a C compiler is present
the iteration runs the same recursion hand-written (:mod:`.native`), around the per-mode
functions of :func:`mode_derivative_functions`; these stay the specification it is tested
against and the fallback.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..horizon import Horizon
from ..oscillator import REGIMES, regime_index_ca, transition_regime_ca
from .transcription import (
    inverse_bases,
    modal_step_expression,
    modal_step_parameter_count,
    modal_step_parameters,
    split_modal_step_parameters,
)

#: floor of a Cholesky pivot (relative to the largest diagonal entry) so the factor stays finite
PIVOT_FLOOR = 1e-14


def cholesky(M: ca.SX) -> tuple[list[list], ca.SX]:
    """Unrolled Cholesky factor L (lower, as nested lists of SX) of symmetric M, and a
    pivot: the smallest if all are positive, else the first that is not (≤ 0 or NaN: M is
    not positive definite). A failed pivot is floored so the factor stays finite; the
    pivots after it mean nothing, the first one says how far M is from definite."""
    n = M.shape[0]
    floor = PIVOT_FLOOR * ca.mmax(ca.fabs(ca.diag(M))) + 1e-300
    L = [[ca.SX(0)] * n for _ in range(n)]
    pivots = []
    for j in range(n):
        d = M[j, j] - sum((L[j][k] * L[j][k] for k in range(j)), ca.SX(0))
        pivots.append(d)
        L[j][j] = ca.sqrt(ca.fmax(d, floor))
        for i in range(j + 1, n):
            L[i][j] = (M[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) / L[j][j]
    first_failed, failed = ca.SX(0), ca.SX(0)
    for d in pivots:
        bad = ca.logic_not(d > 0)
        first_failed = ca.if_else(failed, first_failed, ca.if_else(bad, d, 0))
        failed = ca.logic_or(failed, bad)
    return L, ca.if_else(failed, first_failed, ca.mmin(ca.vertcat(*pivots)))


def forward_substitution(L, rhs: ca.SX) -> ca.SX:
    """L⁻¹ rhs for a lower-triangular L (nested lists or an SX matrix)."""
    n = rhs.shape[0]
    columns = []
    for c in range(rhs.shape[1]):
        y = []
        for i in range(n):
            y.append((rhs[i, c] - sum((L[i][k] * y[k] for k in range(i)), ca.SX(0))) / L[i][i])
        columns.append(ca.vertcat(*y))
    return ca.horzcat(*columns)


def backward_substitution(L, rhs: ca.SX) -> ca.SX:
    """L⁻ᵀ rhs for a lower-triangular L."""
    n = rhs.shape[0]
    columns = []
    for c in range(rhs.shape[1]):
        x = [None] * n
        for i in reversed(range(n)):
            x[i] = (rhs[i, c] - sum((L[k][i] * x[k] for k in range(i + 1, n)), ca.SX(0))) \
                / L[i][i]
        columns.append(ca.vertcat(*x))
    return ca.horzcat(*columns)


def symmetric_product(A: ca.SX, B: ca.SX) -> ca.SX:
    """AᵀB for a product known to be symmetric: the upper triangle, mirrored."""
    n = A.shape[1]
    out = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(i, n):
            out[i, j] = ca.dot(A[:, i], B[:, j])
            out[j, i] = out[i, j]
    return out


def _lower_matrix(L) -> ca.SX:
    n = len(L)
    out = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(i + 1):
            out[i, j] = L[i][j]
    return out


def _modal_step(m: int):
    """Symbols of one step in scaled variables: ψ(ζ, x) before the basis change T."""
    n = 2 * m
    zeta, x = ca.SX.sym("zeta", n), ca.SX.sym("x", n)
    p, scale = ca.SX.sym("p", modal_step_parameter_count(m)), ca.SX.sym("scale", n)
    T, f, dt = split_modal_step_parameters(p, m)
    u = x * scale
    pos, rate = modal_step_expression(zeta[:m], zeta[m:], u[:m], u[m:], f, dt)
    return zeta, x, p, scale, T, ca.vertcat(pos, rate)


def _carry(T, vector):
    """𝒯 ζ with 𝒯 = diag(T, T): positions and rates into the next step's coordinates."""
    m = T.shape[0]
    return ca.vertcat(ca.mtimes(T, vector[:m]), ca.mtimes(T, vector[m:]))


def _carry_back(T, vector):
    """𝒯ᵀ λ."""
    m = T.shape[0]
    return ca.vertcat(ca.mtimes(T.T, vector[:m]), ca.mtimes(T.T, vector[m:]))


@lru_cache(maxsize=16)
def _stage_functions(m: int) -> tuple[ca.Function, ca.Function]:
    """(ζ, x, p, scale) ↦ (ζ′, Φ, Bψ) and (ζ, x, p, scale, λ′) ↦ (Huu, Huz, g), sparse."""
    zeta, x, p, scale, T, psi = _modal_step(m)
    forward = ca.Function(f"vicmpc_nstep_{m}", [zeta, x, p, scale],
                          [_carry(T, psi), ca.jacobian(psi, zeta), ca.jacobian(psi, x)])
    lam_next = ca.SX.sym("lam_next", 2 * m)
    g = ca.gradient(ca.dot(_carry_back(T, lam_next), psi), x)
    second = ca.Function(f"vicmpc_nhess_{m}", [zeta, x, p, scale, lam_next],
                         [ca.jacobian(g, x), ca.jacobian(g, zeta), g])
    return forward, second


#: the inputs of one mode's step, in order (modal position and rate, scaled plan entries,
#: modal force, step length, the plan entries' scale)
_MODE_INPUTS = ("eta", "eta_rate", "xv", "xxi", "f", "dt", "sv", "sxi")


@lru_cache(maxsize=4)
def _mode_steps() -> tuple[ca.Function, ...]:
    """One mode's exact step, one function per regime (in :data:`REGIMES` order):
    (η, η̇, x_v, x_ξ, f, Δt, s_v, s_ξ) ↦ ψ (2), with v = x_v s_v, ξ = x_ξ s_ξ (eq. 10)."""
    eta, eta_rate, xv, xxi, f, dt, sv, sxi = inputs = [ca.SX.sym(n) for n in _MODE_INPUTS]
    steps = []
    for regime in REGIMES:
        p11, p12, p21, p22 = transition_regime_ca(xv * sv, xxi * sxi, dt, regime)
        offset = f / (xv * sv)
        psi = ca.vertcat(offset + p11 * (eta - offset) + p12 * eta_rate,
                         p21 * (eta - offset) + p22 * eta_rate)
        steps.append(ca.Function(f"vicmpc_mode_step_{regime}", inputs, [psi]))
    return tuple(steps)


def _mode_symbols():
    """Fresh symbols of one mode's inputs, ζ = (η, η̇) and x = (x_v, x_ξ)."""
    inputs = [ca.SX.sym(name) for name in _MODE_INPUTS]
    return inputs, ca.vertcat(*inputs[:2]), ca.vertcat(*inputs[2:4])


def _vec(expression):
    return ca.vec(ca.densify(expression))


@lru_cache(maxsize=4)
def _mode_functions() -> tuple[ca.Function, ca.Function, ca.Function]:
    """One mode's step and its derivatives, as switches over the transition's regimes.

    Each switch evaluates the formula of one regime only (:func:`transition_regime_ca`),
    chosen at run time by its first argument (:func:`regime_index_ca`), instead of all three
    as :func:`transition_ca` does: a third of the arithmetic of :func:`_stage_functions`.
    step: (η, η̇, x_v, x_ξ, f, Δt, s_v, s_ξ) ↦ ψ (2) (:func:`_mode_steps`);
    forward: the same ↦ (ψ (2), vec Φ_i (4), vec Bψ_i (4));
    second: (…, λ_pos, λ_rate) ↦ (vec Huu_i (4), vec Huz_i (4), g_i (2)).
    """
    inputs, zeta, x = _mode_symbols()
    lam_pos, lam_rate = ca.SX.sym("lam_pos"), ca.SX.sym("lam_rate")
    steps, forwards, seconds = _mode_steps(), [], []
    for regime, step in zip(REGIMES, steps, strict=True):
        psi = step(*inputs)
        g = ca.gradient(lam_pos * psi[0] + lam_rate * psi[1], x)
        forwards.append(ca.Function(f"vicmpc_mode_fwd_{regime}", inputs,
                                    [psi, _vec(ca.jacobian(psi, zeta)),
                                     _vec(ca.jacobian(psi, x))]))
        seconds.append(ca.Function(f"vicmpc_mode_hess_{regime}",
                                   inputs + [lam_pos, lam_rate],
                                   [_vec(ca.jacobian(g, x)), _vec(ca.jacobian(g, zeta)), g]))
    return tuple(ca.Function.conditional(f"vicmpc_mode_{kind}", list(functions[:2]),
                                         functions[2])
                 for kind, functions in (("step", steps), ("fwd", forwards),
                                         ("hess", seconds)))


#: the 26 outputs of one mode's :func:`mode_derivative_functions`, in order (2×2 blocks as
#: column-major vec: rows ψ_pos, ψ_rate or x = (x_v, x_ξ); columns ζ = (η, η̇) or x)
MODE_DERIVATIVES = (("psi", 2), ("Phi", 4), ("B", 4), ("hess_pos", 4), ("hess_rate", 4),
                    ("cross_pos", 4), ("cross_rate", 4))


@lru_cache(maxsize=4)
def mode_derivative_functions() -> tuple[tuple[ca.Function, ...], tuple[ca.Function, ...]]:
    """Per regime (in :data:`REGIMES` order), one mode's step with every derivative the
    Newton step needs, and its value alone (for the hand-written :mod:`.native` iteration).

    derivatives: (η, η̇, x_v, x_ξ, f, Δt, s_v, s_ξ) ↦ [ψ; vec Φ_i; vec Bψ_i; vec ∂²ψ_pos/∂x²;
    vec ∂²ψ_rate/∂x²; vec ∂²ψ_pos/∂x∂ζ; vec ∂²ψ_rate/∂x∂ζ] (26, :data:`MODE_DERIVATIVES`):
    with the costate λ = (λ_pos, λ_rate) of the mode, Huu_i = λ_pos ∂²ψ_pos/∂x² + λ_rate
    ∂²ψ_rate/∂x², Huz_i likewise, g_i = Bψ_iᵀ λ (what :func:`_mode_functions`' ``hess``
    gives, from one evaluation of the transcendental parts instead of two);
    values: the same inputs ↦ ψ (2), the functions of :func:`_mode_steps`.
    """
    inputs, zeta, x = _mode_symbols()
    derivatives = []
    for regime, step in zip(REGIMES, _mode_steps(), strict=True):
        psi = step(*inputs)
        out = ca.vertcat(psi, _vec(ca.jacobian(psi, zeta)), _vec(ca.jacobian(psi, x)),
                         _vec(ca.hessian(psi[0], x)[0]), _vec(ca.hessian(psi[1], x)[0]),
                         _vec(ca.jacobian(ca.gradient(psi[0], x), zeta)),
                         _vec(ca.jacobian(ca.gradient(psi[1], x), zeta)))
        derivatives.append(ca.Function(f"vicmpc_mode_derivatives_{regime}", inputs, [out]))
    return tuple(derivatives), _mode_steps()


def _gather(sparsity: ca.Sparsity, m: int) -> list[int]:
    """For each nonzero of a per-step block with 2×2 blocks per mode (rows and columns
    [mode quantities 0..m−1; second quantities 0..m−1]), its index in the modes' stacked
    column-major 2×2 blocks."""
    rows, cols = sparsity.get_triplet()
    return [4 * (r % m) + 2 * (c // m) + r // m for r, c in zip(rows, cols, strict=True)]


@lru_cache(maxsize=16)
def _switched_stage_functions(m: int) -> tuple[ca.Function, ca.Function]:
    """:func:`_stage_functions` (same inputs, outputs and sparsity) with each mode's regime
    chosen at run time (:func:`_mode_functions`)."""
    n = 2 * m
    reference_forward, reference_second = _stage_functions(m)
    _, mode_forward, mode_second = _mode_functions()
    zeta, x = ca.MX.sym("zeta", n), ca.MX.sym("x", n)
    p, scale = ca.MX.sym("p", modal_step_parameter_count(m)), ca.MX.sym("scale", n)
    lam_next = ca.MX.sym("lam_next", n)
    T, f, dt = split_modal_step_parameters(p, m)
    lam = _carry_back(T, lam_next)
    psi, Phi, Bpsi, Huu, Huz, g = ([] for _ in range(6))
    for i in range(m):
        args = [zeta[i], zeta[m + i], x[i], x[m + i], f[i], dt, scale[i], scale[m + i]]
        regime = regime_index_ca(x[i] * scale[i], x[m + i] * scale[m + i], dt)
        psi_i, Phi_i, B_i = mode_forward(regime, *args)
        Huu_i, Huz_i, g_i = mode_second(regime, *args, lam[i], lam[m + i])
        for out, value in zip((psi, Phi, Bpsi, Huu, Huz, g), (psi_i, Phi_i, B_i, Huu_i, Huz_i,
                                                              g_i), strict=True):
            out.append(value)

    def block(parts, sparsity):
        return ca.MX(sparsity, ca.vertcat(*parts)[_gather(sparsity, m)])

    def halves(parts):  # [first quantity of each mode; second quantity of each mode]
        return ca.vertcat(*[q[0] for q in parts], *[q[1] for q in parts])

    forward = ca.Function(
        f"vicmpc_nstep_switched_{m}", [zeta, x, p, scale],
        [_carry(T, halves(psi)), block(Phi, reference_forward.sparsity_out(1)),
         block(Bpsi, reference_forward.sparsity_out(2))])
    second = ca.Function(
        f"vicmpc_nhess_switched_{m}", [zeta, x, p, scale, lam_next],
        [block(Huu, reference_second.sparsity_out(0)),
         block(Huz, reference_second.sparsity_out(1)), halves(g)])
    return forward, second


def _reverse_blocks(matrix, width: int):
    return ca.horzcat(*ca.horzsplit(matrix, width)[::-1])


def _terminal_map(M):
    """𝓜 = diag(H_N⁻ᵀ, H_N⁻ᵀ): z_N = 𝓜 ζ_N (task coordinates from the last modal ones)."""
    return ca.diagcat(M, M)


@lru_cache(maxsize=16)
def _derivatives(m: int, N: int) -> ca.Function:
    n = 2 * m
    forward, second = _switched_stage_functions(m)
    lam, p_sym = ca.SX.sym("lam", n), ca.SX.sym("p", modal_step_parameter_count(m))
    Phi_sym = ca.SX.sym("Phi", forward.sparsity_out(1))
    T = split_modal_step_parameters(p_sym, m)[0]
    costate = ca.Function(f"vicmpc_costate_{m}", [lam, p_sym, Phi_sym],
                          [ca.mtimes(Phi_sym.T, _carry_back(T, lam))])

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
    forward, second = _stage_functions(m)
    P, pv = ca.SX.sym("P", n, n), ca.SX.sym("p", n)
    step_p = ca.SX.sym("step", modal_step_parameter_count(m))
    T = split_modal_step_parameters(step_p, m)[0]
    Phi, Bpsi = ca.SX.sym("Phi", forward.sparsity_out(1)), ca.SX.sym("B", forward.sparsity_out(2))
    Huu, Huz = ca.SX.sym("Huu", second.sparsity_out(0)), ca.SX.sym("Huz", second.sparsity_out(1))
    R, r = ca.SX.sym("R", n), ca.SX.sym("r", n)
    P_t = _transformed_cost_to_go(T, P)
    p_t = _carry_back(T, pv)
    PB = ca.mtimes(P_t, Bpsi)
    Ruu = ca.densify(Huu) + ca.diag(R) + symmetric_product(Bpsi, PB)
    Ruz = ca.densify(Huz) + ca.mtimes(PB.T, Phi)
    L, pivot = cholesky(Ruu)
    W = forward_substitution(L, Ruz)  # L⁻¹ Ruz
    w = forward_substitution(L, r + ca.mtimes(Bpsi.T, p_t))  # L⁻¹ ru
    P_prev = symmetric_product(Phi, ca.mtimes(P_t, Phi)) - symmetric_product(W, W)
    p_prev = ca.mtimes(Phi.T, p_t) - ca.mtimes(W.T, w)
    factor = ca.Function(f"vicmpc_rback_{m}", [P, pv, step_p, Phi, Bpsi, Huu, Huz, R, r],
                         [P_prev, p_prev, _lower_matrix(L), W, w, pivot])
    L_sym, W_sym = ca.SX.sym("L", n, n), ca.SX.sym("W", n, n)
    L_rows = [[L_sym[i, j] for j in range(n)] for i in range(n)]
    w_re = forward_substitution(L_rows, r + ca.mtimes(Bpsi.T, p_t))
    resolve = ca.Function(f"vicmpc_rresolve_{m}", [pv, step_p, Phi, Bpsi, L_sym, W_sym, r],
                          [ca.mtimes(Phi.T, p_t) - ca.mtimes(W_sym.T, w_re), w_re])
    dz, w_in = ca.SX.sym("dz", n), ca.SX.sym("w", n)
    du = -backward_substitution(L_rows, ca.mtimes(W_sym, dz) + w_in)
    forward_step = ca.Function(
        f"vicmpc_rfwd_{m}", [dz, step_p, Phi, Bpsi, L_sym, W_sym, w_in],
        [_carry(T, ca.mtimes(Phi, dz) + ca.mtimes(Bpsi, du)), du])
    return factor, resolve, forward_step


@lru_cache(maxsize=16)
def _riccati(m: int, N: int) -> tuple[ca.Function, ca.Function]:
    """(factor-and-solve, re-solve with the stored factors) over the horizon."""
    n = 2 * m
    forward, second = _stage_functions(m)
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
    mode_step = _mode_functions()[0]
    zeta, x = ca.MX.sym("zeta", n), ca.MX.sym("x", n)
    p, scale = ca.MX.sym("p", modal_step_parameter_count(m)), ca.MX.sym("scale", n)
    T, f, dt = split_modal_step_parameters(p, m)
    psi = [mode_step(regime_index_ca(x[i] * scale[i], x[m + i] * scale[m + i], dt),
                     zeta[i], zeta[m + i], x[i], x[m + i], f[i], dt, scale[i], scale[m + i])
           for i in range(m)]
    next_zeta = _carry(T, ca.vertcat(*[q[0] for q in psi], *[q[1] for q in psi]))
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
