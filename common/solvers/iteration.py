"""One interior-point iteration of :mod:`.interior` as four compiled functions.

The interior-point backend spends most of an iteration on a few dozen operations on vectors
of length 2mN + 2m (the scaled plan and the terminal slacks): the KKT error, the barrier
terms of the Newton system, the step of every multiplier, the fraction to the boundary, the
barrier function at a trial point. Done one numpy call at a time they cost more than the
Riccati recursion itself, so they are written once in CasADi symbols, composed with the
Newton kernels of :mod:`.riccati` and compiled like them (:func:`.kernels.compile_functions`):

- ``evaluate``: (w, y, z_L, z_U) ↦ the per-step derivative blocks, the terminal residual
  c = (z_N − target)/ε − s and the scalars of the KKT error;
- ``newton``: (μ, δ, τ) ↦ the primal–dual Newton step (d_w, d_y, d_zL, d_zU) by the Riccati
  recursion, its pivots, the slope ∇φ_μ·d_w and the largest primal and dual steps allowed by
  the fraction to the boundary τ;
- ``again``: the same from the stored factors for another μ or terminal residual (the
  second-order corrections), O(N (2m)²);
- ``trial``: a trial point w ↦ (φ_μ(w), θ(w) = ‖c(w)‖₁, the objective and the barrier
  term of φ_μ, c(w)) with the exact rollout.

With a C compiler the same functions run as hand-written C (:mod:`.native`,
``iteration.c``, tested equal to these and faster, see the README's profile); these
generated ones are the fallback and the specification. :mod:`.iteration_kernel` binds either
to numpy arrays.

The notation is that of :mod:`.interior`: w = [x; s] with x the scaled plan (N, 2m) in C
order (which is CasADi's column-major (2m, N)), bounds l ≤ w ≤ u, multipliers z_L, z_U of
the bounds and y of the terminal rows; the objective is Σ weight (x − centre)².
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from .boundary import KKT, STEP, VALUES
from .kernels import compile_functions
from .riccati import final_state_function, newton_functions
from .transcription import modal_step_parameter_count


def _fraction_to_boundary(distance, step, tau):
    """Largest α ≤ 1 with distance + α·step ≥ (1 − τ)·distance (distance > 0)."""
    fastest = ca.mmax(-ca.fmin(step, 0) / distance)
    return ca.if_else(fastest <= tau, 1.0, tau / fastest)


class _Symbols:
    """The inputs shared by the three functions, for one (m, N)."""

    def __init__(self, m: int, N: int):
        n = 2 * m
        self.m, self.N, self.n, self.nx = m, N, n, n * N
        nw = self.nx + n
        self.zeta0 = ca.MX.sym("zeta0", n)
        self.params = ca.MX.sym("params", modal_step_parameter_count(m), N)
        self.scales = ca.MX.sym("scales", n, N)
        self.M = ca.MX.sym("M", m, m)
        self.lower, self.upper = ca.MX.sym("lower", nw), ca.MX.sym("upper", nw)
        self.weight, self.centre = ca.MX.sym("weight", self.nx), ca.MX.sym("centre", self.nx)
        self.target, self.eps = ca.MX.sym("target", n), ca.MX.sym("eps", n)
        self.w, self.y = ca.MX.sym("w", nw), ca.MX.sym("y", n)
        self.zl, self.zu = ca.MX.sym("zl", nw), ca.MX.sym("zu", nw)
        # expressions of them that several functions use
        self.d_lower, self.d_upper = self.w - self.lower, self.upper - self.w
        self.grad_cost = 2.0 * self.weight * (self.w[: self.nx] - self.centre)
        self.state = [self.w, self.y, self.zl, self.zu]

    def data(self) -> list:
        """The per-solve data, in the order every function takes them."""
        return [self.zeta0, self.params, self.scales, self.M, self.lower, self.upper,
                self.weight, self.centre, self.target, self.eps]

    def plan(self, w):
        return ca.reshape(w[: self.nx], self.n, self.N)

    def objective(self, w):
        d = w[: self.nx] - self.centre
        return ca.dot(d, self.weight * d)


@lru_cache(maxsize=16)
def _functions(m: int, N: int) -> tuple[ca.Function, ...]:
    S = _Symbols(m, N)
    derivatives, factor, resolve = newton_functions(m, N)
    evaluate, blocks = _evaluate_function(S, derivatives)
    newton, again = _newton_functions(S, factor, resolve, blocks)
    return evaluate, newton, again, _trial_function(S)


def _evaluate_function(S: _Symbols, derivatives) -> tuple[ca.Function, list]:
    """``evaluate``: derivatives at (x, λ_N = y/ε), residual and KKT scalars; and the
    derivative blocks' outputs (whose sparsity ``newton`` takes)."""
    s = S.w[S.nx:]
    z_N, Phi, Bpsi, Huu, Huz, G = derivatives(S.zeta0, S.plan(S.w), S.params, S.scales, S.M,
                                              S.y / S.eps)
    c = (z_N - S.target) / S.eps - s
    dual_residual = S.zu - S.zl + ca.vertcat(S.grad_cost + ca.vec(G), -S.y)
    lower_products, upper_products = S.zl * S.d_lower, S.zu * S.d_upper
    kkt = ca.vertcat(*KKT.pack(
        stationarity=ca.mmax(ca.fabs(dual_residual)), feasibility=ca.mmax(ca.fabs(c)),
        theta=ca.sum1(ca.fabs(c)),
        product_min=ca.fmin(ca.mmin(lower_products), ca.mmin(upper_products)),
        product_max=ca.fmax(ca.mmax(lower_products), ca.mmax(upper_products)),
        multiplier_sum=ca.sum1(S.zl) + ca.sum1(S.zu) + ca.sum1(ca.fabs(S.y)),
        objective=S.objective(S.w)))
    evaluate = ca.Function(f"vicmpc_ip_evaluate_{S.m}_{S.N}", S.data() + S.state,
                           [Phi, Bpsi, Huu, Huz, c, kkt])
    return evaluate, [Phi, Bpsi, Huu, Huz]


def _newton_functions(S: _Symbols, factor, resolve,
                      blocks: list) -> tuple[ca.Function, ca.Function]:
    """``newton`` (the barrier terms of the Newton system, the Riccati solve, all
    directions) and ``again`` (the same from stored factors)."""
    nx, N = S.nx, S.N
    d_lower, d_upper = S.d_lower, S.d_upper
    Phi_in, B_in, Huu_in, Huz_in = (ca.MX.sym(name, block.sparsity()) for name, block in
                                    zip(("Phi", "B", "Huu", "Huz"), blocks, strict=True))
    L_in, W_in = ca.MX.sym("L", S.n, S.n * N), ca.MX.sym("W", S.n, S.n * N)
    c_in = ca.MX.sym("c", S.n)
    mu, delta, tau = ca.MX.sym("mu"), ca.MX.sym("delta"), ca.MX.sym("tau")
    sigma_lower, sigma_upper = S.zl / d_lower, S.zu / d_upper
    sigma = sigma_lower + sigma_upper
    barrier_gradient = mu / d_upper - mu / d_lower
    sigma_s, r_s = sigma[nx:], barrier_gradient[nx:] - S.y
    r = S.grad_cost + barrier_gradient[:nx]
    R = 2.0 * S.weight + sigma[:nx] + delta
    P_N, p_N = sigma_s / S.eps**2, (S.y + sigma_s * c_in + r_s) / S.eps

    def directions(dX, dz_N):
        """All directions and the step scalars but the pivot from the Riccati solution
        (δX, δz_N)."""
        dw = ca.vertcat(ca.vec(dX), dz_N / S.eps + c_in)
        dzl = mu / d_lower - S.zl - sigma_lower * dw
        dzu = mu / d_upper - S.zu + sigma_upper * dw
        slope = ca.dot(ca.vertcat(r, r_s + S.y), dw)
        alpha_primal = ca.fmin(_fraction_to_boundary(d_lower, dw, tau),
                               _fraction_to_boundary(d_upper, -dw, tau))
        alpha_dual = ca.fmin(_fraction_to_boundary(S.zl, dzl, tau),
                             _fraction_to_boundary(S.zu, dzu, tau))
        return [dw, sigma_s * dw[nx:] + r_s, dzl, dzu], {
            "slope": slope, "alpha_primal": alpha_primal, "alpha_dual": alpha_dual}

    dX, dz_N, pivots, L, W = factor(
        S.params, Phi_in, B_in, Huu_in, Huz_in, ca.reshape(R, S.n, N), ca.reshape(r, S.n, N),
        S.M, P_N, p_N)
    moves, scalars = directions(dX, dz_N)
    system_inputs = S.data() + S.state + [Phi_in, B_in, Huu_in, Huz_in, c_in, mu, delta, tau]
    newton = ca.Function(f"vicmpc_ip_newton_{S.m}_{N}", system_inputs,
                         moves + [L, W, pivots,
                                  ca.vertcat(*STEP.pack(pivot=ca.mmin(pivots), **scalars))])
    dX, dz_N = resolve(S.params, Phi_in, B_in, L_in, W_in, ca.reshape(r, S.n, N), S.M, p_N)
    moves, scalars = directions(dX, dz_N)
    again = ca.Function(f"vicmpc_ip_again_{S.m}_{N}", system_inputs + [L_in, W_in],
                        moves + [ca.vertcat(*STEP.pack(pivot=0.0, **scalars))])
    return newton, again


def _trial_function(S: _Symbols) -> ca.Function:
    """``trial``: barrier function and constraint violation at a trial point."""
    final = final_state_function(S.m, S.N)
    mu = ca.MX.sym("mu")
    product = S.d_lower * S.d_upper  # log d_l + log d_u; ≤ 0 exactly when w is outside
    inside = ca.mmin(product) > 0
    logs = ca.sum1(ca.log(ca.fmax(product, 1e-300)))
    objective = S.objective(S.w)
    phi = ca.if_else(inside, objective - mu * logs, np.inf)
    z_trial = final(S.zeta0, S.plan(S.w), S.params, S.scales, S.M)
    c_trial = (z_trial - S.target) / S.eps - S.w[S.nx:]
    return ca.Function(f"vicmpc_ip_trial_{S.m}_{S.N}", S.data() + [S.w, mu],
                       [ca.vertcat(*VALUES.pack(
                           phi=phi, theta=ca.sum1(ca.fabs(c_trial)), objective=objective,
                           barrier=ca.if_else(inside, -logs, np.inf))), c_trial])


#: the names of :func:`_functions`' results, in order
NAMES = ("evaluate", "newton", "again", "trial")


@lru_cache(maxsize=64)
def iteration_functions(m: int, N: int, compiled: bool,
                        names: tuple[str, ...]) -> tuple[ca.Function, ...]:
    """The functions ``names`` of :func:`_functions`, compiled (only those are built)."""
    functions = dict(zip(NAMES, _functions(m, N), strict=True))
    return compile_functions([functions[name] for name in names], compiled)
