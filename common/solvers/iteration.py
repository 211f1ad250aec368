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
generated ones are the fallback and the specification.

The notation is that of :mod:`.interior`: w = [x; s] with x the scaled plan (N, 2m) in C
order (which is CasADi's column-major (2m, N)), bounds l ≤ w ≤ u, multipliers z_L, z_U of
the bounds and y of the terminal rows; the objective is Σ weight (x − centre)².
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..horizon import Horizon
from . import native as native_code
from .boundary import ACCEPT, EVALUATE, KKT, NEWTON, SCALARS, STEP, TRIAL, VALUES
from .kernels import bind, compile_functions
from .riccati import final_state_function, modal_data, newton_functions
from .transcription import modal_step_parameter_count

#: the scalars of :attr:`IterationKernel.kkt`, in order (:data:`.boundary.KKT`)
KKT_FIELDS = KKT.fields
#: the scalars of :attr:`IterationKernel.step_info`, in order (:data:`.boundary.STEP`)
STEP_FIELDS = STEP.fields
#: how far a bound multiplier may stray from μ / distance (Ipopt's κ_Σ)
_KAPPA_SIGMA = 1e10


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
_NAMES = ("evaluate", "newton", "again", "trial")


@lru_cache(maxsize=64)
def _compiled(m: int, N: int, compiled: bool, names: tuple[str, ...]) -> tuple[ca.Function, ...]:
    """The functions ``names`` of :func:`_functions`, compiled (only those are built)."""
    functions = dict(zip(_NAMES, _functions(m, N), strict=True))
    return compile_functions([functions[name] for name in names], compiled)


class IterationKernel:
    """The functions of the module docstring for one (m, N), bound to numpy arrays.

    :meth:`load` writes a horizon's data; write the iterate into ``w``, ``y``, ``zl``,
    ``zu`` and call :meth:`evaluate`, then :meth:`newton` (as often as the inertia
    correction needs), :meth:`again` for the same system with another μ or residual (the
    factors are reused), and :meth:`trial` for each trial point written into ``w_trial``.
    The directions (``dw``, ``dy``, ``dzl``, ``dzu``) are overwritten by every
    :meth:`newton`; :meth:`accept` moves the iterate along them to ``w_trial``.

    With ``compiled`` and a C compiler every function runs as the hand-written
    :mod:`.native` (``native``, the default) instead of CasADi's generated code, and
    :meth:`accept` in C too.
    """

    def __init__(self, m: int, N: int, compiled: bool = True, native: bool = True):
        self.m, self.N = m, N
        n, nx = 2 * m, 2 * m * N
        nw = nx + n
        #: whether the hand-written ``iteration.c`` runs (else CasADi's generated functions)
        self.native = compiled and native and native_code.available(m)
        self.zeta0, self.M = np.zeros(n), np.zeros((m, m))
        self.params = np.zeros((N, modal_step_parameter_count(m)))
        self.scale = np.ones((N, n))
        self.lower, self.upper = np.zeros(nw), np.zeros(nw)
        self.weight, self.centre = np.zeros(nx), np.zeros(nx)
        self.target, self.eps = np.zeros(n), np.ones(n)
        data = (self.zeta0, self.params, self.scale, self.M, self.lower, self.upper,
                self.weight, self.centre, self.target, self.eps)
        # per-step blocks (Φ, Bψ, Huu, Huz) as CasADi nonzeros (2×2 per mode), and the
        # Riccati factors (kept as attributes: the bound buffers hold raw pointers)
        self.blocks = blocks = tuple(np.zeros(4 * m * N) for _ in range(4))
        self.factors = factors = (np.zeros((N, n, n)), np.zeros((N, n, n)))
        self.w, self.y = np.zeros(nw), np.zeros(n)
        self.zl, self.zu = np.ones(nw), np.ones(nw)
        state = (self.w, self.y, self.zl, self.zu)
        self.c = np.zeros(n)  #: terminal residual at the evaluated iterate
        self.c_again = np.zeros(n)  #: residual for :meth:`again`
        self.kkt = np.zeros(KKT.size)
        self.mu, self.delta, self.tau = np.zeros(1), np.zeros(1), np.zeros(1)
        self.dw, self.dy = np.zeros(nw), np.zeros(n)
        self.dzl, self.dzu = np.zeros(nw), np.zeros(nw)
        self.step_info = np.zeros(STEP.size)
        self.pivots = np.zeros(N)  #: each step's pivot (:func:`.unrolled.cholesky`)
        moves = (self.dw, self.dy, self.dzl, self.dzu)
        #: the directions and step scalars of :meth:`again` (the Newton step's stay intact)
        self.correction = tuple(np.zeros_like(move) for move in moves)
        self.correction_info = np.zeros(STEP.size)
        scalars = (self.mu, self.delta, self.tau)
        #: α, α_dual, μ, κ_Σ of :meth:`accept` (:data:`.boundary.SCALARS`)
        self.accept_scalars = np.array(SCALARS.pack(alpha=0.0, alpha_dual=0.0, mu=0.0,
                                                    kappa=_KAPPA_SIGMA))
        self.w_trial = np.zeros(nw)
        #: φ_μ, θ, the objective and the barrier −Σ log(distances) at the last trial point
        #: (φ_μ = objective + μ · barrier; both barrier and φ_μ are inf outside the bounds)
        self.trial_values = np.zeros(VALUES.size)
        self.c_trial = np.zeros(n)  #: terminal residual at the last trial point
        trial_arrays = data + (self.w_trial, self.mu)
        trial_results = (self.trial_values, self.c_trial)
        if self.native:
            self._bind_native()
        else:
            evaluate, newton, again, trial = _compiled(m, N, compiled, _NAMES)
            self._bindings = (
                bind(evaluate, data + state, (*blocks, self.c, self.kkt)),
                bind(newton, data + state + (*blocks, self.c) + scalars,
                     moves + (*factors, self.pivots, self.step_info)),
                bind(again, data + state + (*blocks, self.c_again) + scalars + factors,
                     self.correction + (self.correction_info,)),
                bind(trial, trial_arrays, trial_results))
            self._evaluate, self._newton, self._again, self._trial = (
                call for _, call in self._bindings)
            self._accept = self._solve = None

    def _bind_native(self) -> None:
        """The hand-written functions on the kernel's arrays, by the names of their
        arguments in :mod:`.boundary`."""
        m, N = self.m, self.N
        named = {name: getattr(self, name) for name in (
            "zeta0", "params", "scale", "M", "lower", "upper", "weight", "centre", "target",
            "eps", "w", "y", "zl", "zu", "c", "kkt", "mu", "delta", "tau", "pivots", "dw", "dy",
            "dzl", "dzu", "step_info", "w_trial", "c_trial")}
        named.update(zip(("Phi", "B", "Huu", "Huz"), self.blocks, strict=True))
        named.update(factor_L=self.factors[0], factor_W=self.factors[1],
                     values=self.trial_values, scalars=self.accept_scalars)
        again = {**named, "c": self.c_again, "step_info": self.correction_info,
                 **dict(zip(("dw", "dy", "dzl", "dzu"), self.correction, strict=True))}
        self._evaluate = native_code.Evaluate(m, N, native_code.ordered(EVALUATE, named))
        self._newton = native_code.NewtonStep(m, N, native_code.ordered(NEWTON, named),
                                              factor=True)
        self._again = native_code.NewtonStep(m, N, native_code.ordered(NEWTON, again),
                                             factor=False)
        self._trial = native_code.Trial(m, N, native_code.ordered(TRIAL, named))
        self._accept = native_code.AcceptStep(m, N, native_code.ordered(ACCEPT, named))
        self._solve = native_code.Solve(m, (self._evaluate, self._newton, self._again,
                                            self._trial, self._accept))

    def load(self, horizon: Horizon, scale: np.ndarray, lower: np.ndarray, upper: np.ndarray,
             weight: np.ndarray, centre: np.ndarray) -> None:
        """A horizon's data: z_0, the steps and the variable scale (N, 2m), and the bounds
        and cost of the scaled problem (flat, in the order of w)."""
        self.zeta0[:], self.params[:], self.M[:] = modal_data(horizon)
        self.scale[:] = scale
        self.lower[:], self.upper[:] = lower, upper
        self.weight[:], self.centre[:] = weight, centre
        self.target[:], self.eps[:] = horizon.target, horizon.problem.eps

    def evaluate(self) -> None:
        """Derivative blocks, ``c`` and ``kkt`` at (``w``, ``y``, ``zl``, ``zu``)."""
        self._evaluate()

    def newton(self, mu: float, delta: float, tau: float) -> float:
        """Factor and solve the Newton system with barrier parameter μ and regularisation δ
        at the last evaluated iterate; the step scalars use the fraction to the boundary τ.

        Returns the least pivot if every pivot is positive (the system is convex), else the
        least pivot of the first step the backward recursion failed at (≤ 0 or NaN; the
        steps before it were factored from that one's floored factor, so theirs mean
        nothing). Adding δ' ≥ −pivot to δ raises that pivot above 0 (a Schur complement
        of H + δ'I is ⪰ that of H plus δ'I)."""
        self.mu[0], self.delta[0], self.tau[0] = mu, delta, tau
        self._newton()
        pivot = float(self.step_info[STEP.pivot])
        if self.native:  # iteration.c reports the failure itself
            return pivot
        failed = np.flatnonzero(~(self.pivots > 0.0))
        return pivot if failed.size == 0 else float(self.pivots[failed[-1]])

    def again(self, mu: float, tau: float, c: np.ndarray) -> None:
        """Solve the last factored system again for another μ or terminal residual ``c``
        (O(N (2m)²)) into :attr:`correction` and :attr:`correction_info`; δ stays that of
        the last :meth:`newton`."""
        self.mu[0], self.tau[0] = mu, tau
        self.c_again[:] = c
        self._again()

    def trial(self, mu: float) -> tuple[float, float]:
        """(φ_μ, θ) at ``w_trial``; φ_μ = inf outside the bounds."""
        self.mu[0] = mu
        self._trial()
        return float(self.trial_values[VALUES.phi]), float(self.trial_values[VALUES.theta])

    def accept(self, alpha: float, alpha_dual: float, mu: float) -> None:
        """Move the iterate to the trial point: w ← ``w_trial``, y ← y + α·dy, and the bound
        multipliers z ← z + α_dual·dz, each kept within a factor κ_Σ = 1e10 of μ / distance
        (Ipopt's safeguard), with the directions of the last :meth:`newton`."""
        if self._accept is not None:
            scalars = self.accept_scalars
            scalars[SCALARS.alpha], scalars[SCALARS.alpha_dual], scalars[SCALARS.mu] = (
                alpha, alpha_dual, mu)
            self._accept()
            return
        self.w[:] = self.w_trial
        self.y += alpha * self.dy
        for z, dz, distance in ((self.zl, self.dzl, self.w - self.lower),
                                (self.zu, self.dzu, self.upper - self.w)):
            central = mu / distance
            z += alpha_dual * dz
            np.maximum(z, central / _KAPPA_SIGMA, out=z)
            np.minimum(z, _KAPPA_SIGMA * central, out=z)

    def solve(self, mu: float, max_iter: int, wall_s: float, tol: float,
              max_corrections: int) -> tuple[str, int, float]:
        """The whole iteration of :meth:`.interior.InteriorPointSolver._iterate` in C (only
        with :attr:`native`), from the iterate in ``w``, ``y``, ``zl``, ``zu`` and barrier
        parameter μ, at most ``max_iter`` iterations within ``wall_s`` seconds; returns
        (status, iterations, last μ) and leaves the last iterate in the arrays."""
        if self._solve is None:
            raise RuntimeError("the iteration in C needs the native kernel (a C compiler)")
        return self._solve(mu, max_iter, wall_s, tol, max_corrections)

    def terminal_residual(self, x: np.ndarray) -> np.ndarray:
        """(z_N − target) / ε of the scaled plan ``x`` (N, 2m) by the exact modal rollout
        (a :meth:`trial` with zero slacks; a view, overwritten by the next trial)."""
        nx = self.weight.size
        self.w_trial[:nx] = x.ravel()
        self.w_trial[nx:] = 0.0
        self.mu[0] = 0.0
        self._trial()
        return self.c_trial


@lru_cache(maxsize=16)
def iteration_kernel(m: int, N: int, compiled: bool = True,
                     native: bool = True) -> IterationKernel:
    """The (cached) iteration kernel for task dimension m and N steps."""
    return IterationKernel(m, N, compiled, native)
