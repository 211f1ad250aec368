"""The interior-point iteration bound to numpy arrays: :class:`IterationKernel` for one (m, N).

It runs the four functions of :mod:`.iteration` (``evaluate``, ``newton``, ``again``,
``trial``) on preallocated arrays, as CasADi's functions (compiled, or in its virtual
machine) or, with a C compiler, as the hand-written ``iteration.c`` (:mod:`.native`), and
moves an iterate to the next (:meth:`IterationKernel.accept`). The notation is that of
:mod:`.iteration`.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..horizon import Horizon
from . import native as native_code
from .boundary import ACCEPT, EVALUATE, KKT, NEWTON, SCALARS, STEP, TRIAL, VALUES
from .iteration import NAMES, iteration_functions
from .kernels import bind
from .riccati import modal_data
from .transcription import modal_step_parameter_count

#: how far a bound multiplier may stray from μ / distance (Ipopt's κ_Σ)
_KAPPA_SIGMA = 1e10


class IterationKernel:
    """The functions of :mod:`.iteration` for one (m, N), bound to numpy arrays.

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
            evaluate, newton, again, trial = iteration_functions(m, N, compiled, NAMES)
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
        """The whole iteration of :func:`.interior_loop.iterate` in C (only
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
