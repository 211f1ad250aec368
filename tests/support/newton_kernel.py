"""The Newton functions of :mod:`vicmpc.common.solvers.riccati` bound one by one to numpy
arrays in task coordinates: the reference the tests check them and the iteration kernel with.
"""

from functools import lru_cache

import numpy as np

from vicmpc.common.horizon import Horizon
from vicmpc.common.solvers.kernels import bind, compile_functions
from vicmpc.common.solvers.riccati import modal_data, newton_functions
from vicmpc.common.solvers.transcription import modal_step_parameter_count


class NewtonKernel:
    """derivatives, factor and resolve for one (m, N), bound to numpy arrays.

    Write the inputs into the attributes, call, read the outputs from the attributes. Per-step
    vectors are numpy (N, 2m) in C order, which is CasADi's (2m, N); the sparse per-step
    blocks (Φ, Bψ, Huu, Huz) are kept as CasADi's nonzeros and only passed between the two.
    Everything the caller sees is in task coordinates: x, λ_N, P_N, p_N, z_N, δx, δz_N.
    """

    def __init__(self, m: int, N: int, compiled: bool = True):
        self.m, self.N = m, N
        n = 2 * m
        derivatives, riccati, resolve = compile_functions(newton_functions(m, N), compiled)
        self.zeta0 = np.zeros(n)
        self.x = np.zeros((N, n))
        self.params = np.zeros((N, modal_step_parameter_count(m)))
        self.scale = np.ones((N, n))
        self.M = np.zeros((m, m))  # H_N⁻ᵀ, stored column-major (so as its transpose)
        self.lam_N = np.zeros(n)
        self.z_N = np.zeros(n)
        self.blocks = [np.zeros(derivatives.nnz_out(i)) for i in range(1, 5)]
        self.gradient = np.zeros((N, n))  #: g_k = B_kᵀ λ_{k+1} (the terminal term's gradient)
        self.R = np.zeros((N, n))
        self.r = np.zeros((N, n))
        self.P_N = np.zeros(n)
        self.p_N = np.zeros(n)
        self.dx = np.zeros((N, n))
        self.dz_N = np.zeros(n)
        self.pivots = np.zeros(N)
        self.factors = (np.zeros((N, n, n)), np.zeros((N, n, n)))  # L_k, W_k = L_k⁻¹ Ruz_k
        self._derivatives = bind(
            derivatives, (self.zeta0, self.x, self.params, self.scale, self.M, self.lam_N),
            (self.z_N, *self.blocks, self.gradient))
        self._riccati = bind(
            riccati, (self.params, *self.blocks, self.R, self.r, self.M, self.P_N, self.p_N),
            (self.dx, self.dz_N, self.pivots, *self.factors))
        self._resolve = bind(
            resolve, (self.params, *self.blocks[:2], *self.factors, self.r, self.M, self.p_N),
            (self.dx, self.dz_N))

    def load(self, horizon: Horizon, scale: np.ndarray) -> None:
        """Copy a horizon's initial state, per-step parameters and the variable scale (N, 2m)."""
        self.zeta0[:], self.params[:], self.M[:] = modal_data(horizon)
        self.scale[:] = scale

    def derivatives(self) -> None:
        """z_N, the per-step blocks and g at ``x`` with the terminal costate ``lam_N``."""
        self._derivatives[1]()

    def solve(self) -> float:
        """Riccati solve of the Newton system into ``dx``, ``dz_N``; returns the least pivot.

        Uses the blocks of the last :meth:`derivatives` call and ``R``, ``r``, ``P_N``, ``p_N``.
        """
        self._riccati[1]()
        return float(self.pivots.min())

    def resolve(self) -> None:
        """Solve again with new ``r``, ``p_N`` and the factors of the last :meth:`solve`.

        O(N (2m)²): the factorisation is reused (second-order corrections need only this).
        """
        self._resolve[1]()


@lru_cache(maxsize=16)
def newton_kernel(m: int, N: int, compiled: bool = True) -> NewtonKernel:
    """The (cached) Newton kernel for task dimension m and N steps."""
    return NewtonKernel(m, N, compiled)
