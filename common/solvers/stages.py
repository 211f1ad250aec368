"""One step of the condensed problem as CasADi functions: the exact modal step, its derivatives.

In the notation of :mod:`.riccati`, one step is ζ_{k+1} = 𝒯_k ψ_k(ζ_k, x_k) with ψ_k the m
independent exact oscillator steps (eq. 10–11) in the scaled plan x_k and 𝒯_k = diag(T_k, T_k)
the basis change. :func:`stage_functions` gives a step's value, its sparse first derivatives
Φ_k, Bψ_k (2×2 blocks per mode) and, with the next costate, its second derivatives Huu_k, Huz_k
and gradient g_k. Each mode's exact step has one formula per regime of the transition (under-,
over- or near-critically damped): :func:`mode_functions` evaluates only the one its regime
needs, chosen at run time, and :func:`switched_stage_functions` builds the step of all modes
from them (equal to the three-branch :func:`stage_functions`);
:func:`mode_derivative_functions` gives one mode's step with every derivative at once, for the
hand-written :mod:`.native` iteration.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from ..oscillator import REGIMES, regime_index_ca, transition_regime_ca
from .transcription import (
    modal_step_expression,
    modal_step_parameter_count,
    split_modal_step_parameters,
)


def _modal_step(m: int):
    """Symbols of one step in scaled variables: ψ(ζ, x) before the basis change T."""
    n = 2 * m
    zeta, x = ca.SX.sym("zeta", n), ca.SX.sym("x", n)
    p, scale = ca.SX.sym("p", modal_step_parameter_count(m)), ca.SX.sym("scale", n)
    T, f, dt = split_modal_step_parameters(p, m)
    u = x * scale
    pos, rate = modal_step_expression(zeta[:m], zeta[m:], u[:m], u[m:], f, dt)
    return zeta, x, p, scale, T, ca.vertcat(pos, rate)


def carry(T, vector):
    """𝒯 ζ with 𝒯 = diag(T, T): positions and rates into the next step's coordinates."""
    m = T.shape[0]
    return ca.vertcat(ca.mtimes(T, vector[:m]), ca.mtimes(T, vector[m:]))


def carry_back(T, vector):
    """𝒯ᵀ λ."""
    m = T.shape[0]
    return ca.vertcat(ca.mtimes(T.T, vector[:m]), ca.mtimes(T.T, vector[m:]))


@lru_cache(maxsize=16)
def stage_functions(m: int) -> tuple[ca.Function, ca.Function]:
    """(ζ, x, p, scale) ↦ (ζ′, Φ, Bψ) and (ζ, x, p, scale, λ′) ↦ (Huu, Huz, g), sparse."""
    zeta, x, p, scale, T, psi = _modal_step(m)
    forward = ca.Function(f"vicmpc_nstep_{m}", [zeta, x, p, scale],
                          [carry(T, psi), ca.jacobian(psi, zeta), ca.jacobian(psi, x)])
    lam_next = ca.SX.sym("lam_next", 2 * m)
    g = ca.gradient(ca.dot(carry_back(T, lam_next), psi), x)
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
def mode_functions() -> tuple[ca.Function, ca.Function, ca.Function]:
    """One mode's step and its derivatives, as switches over the transition's regimes.

    Each switch evaluates the formula of one regime only (:func:`transition_regime_ca`),
    chosen at run time by its first argument (:func:`regime_index_ca`), instead of all three
    as :func:`transition_ca` does: a third of the arithmetic of :func:`stage_functions`.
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
    ∂²ψ_rate/∂x², Huz_i likewise, g_i = Bψ_iᵀ λ (what :func:`mode_functions`' ``hess``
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
def switched_stage_functions(m: int) -> tuple[ca.Function, ca.Function]:
    """:func:`stage_functions` (same inputs, outputs and sparsity) with each mode's regime
    chosen at run time (:func:`mode_functions`)."""
    n = 2 * m
    reference_forward, reference_second = stage_functions(m)
    _, mode_forward, mode_second = mode_functions()
    zeta, x = ca.MX.sym("zeta", n), ca.MX.sym("x", n)
    p, scale = ca.MX.sym("p", modal_step_parameter_count(m)), ca.MX.sym("scale", n)
    lam_next = ca.MX.sym("lam_next", n)
    T, f, dt = split_modal_step_parameters(p, m)
    lam = carry_back(T, lam_next)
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
        [carry(T, halves(psi)), block(Phi, reference_forward.sparsity_out(1)),
         block(Bpsi, reference_forward.sparsity_out(2))])
    second = ca.Function(
        f"vicmpc_nhess_switched_{m}", [zeta, x, p, scale, lam_next],
        [block(Huu, reference_second.sparsity_out(0)),
         block(Huz, reference_second.sparsity_out(1)), halves(g)])
    return forward, second
