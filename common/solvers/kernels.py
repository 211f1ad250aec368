"""Compiled kernels for the fast solver: the exact rollout and its sensitivities.

One step of eq. 11 with its Jacobians, z_{i+1}, A_i = ∂z_{i+1}/∂z_i and
B_i = ∂z_{i+1}/∂(v_i, ξ_i), is a small CasADi SX function. ``mapaccum`` chains it forward
over the N steps; a second chain runs backward, P_i = P_{i+1} A_i with P_N = I, and gives the
terminal sensitivities ∂z_N/∂(v_i, ξ_i) = P_{i+1} B_i. Both chains are generated as C and
compiled once with the system's C compiler (a few seconds), cached per content hash under
``$VICMPC_CACHE`` (default ``~/.cache/vicmpc``), and called through CasADi's zero-copy
buffer interface on preallocated numpy arrays. Without a compiler, or if compiling fails,
the same functions run in CasADi's virtual machine (slower, same numbers). Compilation never
happens in the loop process: only the MPC's solver asks for kernels.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from ..ocp import Horizon
from .transcription import (
    split_step_parameters,
    step_expression,
    step_parameter_count,
    step_parameters,
)


def _step_symbols(m: int):
    z = ca.SX.sym("z", 2 * m)
    u = ca.SX.sym("u", 2 * m)
    p = ca.SX.sym("p", step_parameter_count(m))
    z_next = step_expression(z, u[:m], u[m:], *split_step_parameters(p, m))
    return z, u, p, z_next


@lru_cache(maxsize=8)
def step_function(m: int) -> ca.Function:
    """(z, u, p) ↦ (z_next, A, B) for one step, u = [v; ξ], p = [vec Hᵀ; vec H⁻ᵀ; f; Δt]."""
    z, u, p, z_next = _step_symbols(m)
    return ca.Function(f"vicmpc_step_{m}", [z, u, p],
                       [z_next, ca.jacobian(z_next, z), ca.jacobian(z_next, u)])


#: compiler flags: portable (no -march=native); -O3 compiled the long-horizon Riccati kernels
#: 6× slower (25 s) for a kernel at most 17 % faster (that was -O3 -march=native)
_FLAGS = ("-O2", "-shared", "-fPIC")


def cache_dir() -> Path:
    """Where compiled kernels are kept."""
    return Path(os.environ.get("VICMPC_CACHE", Path.home() / ".cache" / "vicmpc"))


def compile_function(function: ca.Function) -> ca.Function | None:
    """The function compiled to a shared library (cached), or None without a compiler."""
    compiler = shutil.which(os.environ.get("CC", "gcc"))
    if compiler is None:
        return None
    digest = hashlib.sha256(
        (ca.__version__ + " ".join(_FLAGS) + function.serialize()).encode()).hexdigest()[:16]
    library = cache_dir() / f"{function.name()}_{digest}.so"
    if not library.exists():
        try:
            library.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory() as tmp:
                source = f"{function.name()}.c"
                generator = ca.CodeGenerator(source, {"with_header": False})
                generator.add(function)
                generator.generate(tmp + os.sep)
                partial = library.with_suffix(f".{os.getpid()}.tmp")
                subprocess.run(
                    [compiler, *_FLAGS, "-o", str(partial),
                     os.path.join(tmp, source), "-lm"],
                    check=True, capture_output=True, timeout=600,
                )
                os.replace(partial, library)
        except (OSError, subprocess.SubprocessError) as exc:
            print(f"vicmpc: compiling {function.name()} failed ({exc}); using CasADi's "
                  "virtual machine", file=sys.stderr)
            return None
    return ca.external(function.name(), str(library))


@lru_cache(maxsize=16)
def _functions(m: int, N: int, compiled: bool) -> tuple[ca.Function, ca.Function]:
    n2 = 2 * m
    z, u, p, z_next = _step_symbols(m)
    forward_only = ca.Function(f"vicmpc_fwd0_{m}", [z, u, p], [z_next]).mapaccum(
        f"vicmpc_final_{m}_{N}", N)
    P_sym, A_sym, B_sym = (ca.SX.sym(name, n2, n2) for name in ("P", "A", "B"))
    back = ca.Function(f"vicmpc_back_{m}", [P_sym, A_sym, B_sym],
                       [ca.mtimes(P_sym, A_sym), ca.mtimes(P_sym, B_sym)]).mapaccum(
        f"vicmpc_bwd_{m}_{N}", N)
    z0 = ca.MX.sym("z0", n2)
    U = ca.MX.sym("U", n2, N)
    params = ca.MX.sym("params", step_parameter_count(m), N)
    Z, A, B = step_function(m).mapaccum(f"vicmpc_fwd_{m}_{N}", N)(z0, U, params)
    A_blocks, B_blocks = ca.horzsplit(A, n2), ca.horzsplit(B, n2)
    # backward over i = N-1..0: the k-th backward step multiplies by A_{N-1-k} after using B
    A_backward = ca.horzcat(*[A_blocks[N - 1 - k] for k in range(N)])
    B_backward = ca.horzcat(*[B_blocks[N - 1 - k] for k in range(N)])
    _, G_backward = back(ca.DM.eye(n2), A_backward, B_backward)
    G_blocks = ca.horzsplit(G_backward, n2)
    G = ca.horzcat(*[G_blocks[N - 1 - i] for i in range(N)])
    final = ca.Function(f"vicmpc_final_{m}_{N}_mx", [z0, U, params],
                        [forward_only(z0, U, params)[:, -1]])
    sensitivity = ca.Function(f"vicmpc_sens_{m}_{N}", [z0, U, params], [Z[:, -1], G])
    if compiled:
        final = compile_function(final) or final
        sensitivity = compile_function(sensitivity) or sensitivity
    return final, sensitivity


def bind(function: ca.Function, inputs, outputs) -> tuple:
    """Bind ``function``'s arguments and results to preallocated numpy arrays (zero copy).

    Returns (buffer, evaluate): call ``evaluate()`` after writing the inputs in place; keep
    the buffer alive with it. Each array's memory must be CasADi's column-major layout, and
    the arrays must outlive the buffer (it keeps raw pointers, not references).
    """
    for kind, arrays, count, nnz in (("input", inputs, function.n_in(), function.nnz_in),
                                     ("output", outputs, function.n_out(), function.nnz_out)):
        if len(arrays) != count:
            raise ValueError(f"{function.name()} has {count} {kind}s, {len(arrays)} given")
        for index, array in enumerate(arrays):
            if array.size != nnz(index) or array.dtype != np.float64 \
                    or not array.flags.c_contiguous:
                raise ValueError(f"{function.name()} {kind} {index} needs {nnz(index)} "
                                 f"contiguous float64, got {array.shape} {array.dtype}")
    buffer, evaluate = function.buffer()
    for index, array in enumerate(inputs):
        buffer.set_arg(index, memoryview(array))
    for index, array in enumerate(outputs):
        buffer.set_res(index, memoryview(array))
    return buffer, evaluate


class RolloutKernel:
    """z_N and ∂z_N/∂u for one (m, N), evaluated in place on preallocated arrays.

    Layouts (numpy, C order): ``u`` is (N, 2m) with row i = [v_i, ξ_i]; the sensitivity
    ``G`` is (2m, N·2m) with the columns in the order of ``u.ravel()``.
    """

    def __init__(self, m: int, N: int, compiled: bool = True):
        self.m, self.N = m, N
        n2 = 2 * m
        final, sensitivity = _functions(m, N, compiled)
        self.z0 = np.zeros(n2)
        self.u = np.zeros((N, n2))
        self.params = np.zeros((N, step_parameter_count(m)))
        self.z_final = np.zeros(n2)
        self._G_transposed = np.zeros((N * n2, n2))
        inputs = (self.z0, self.u, self.params)
        self._final = bind(final, inputs, (self.z_final,))
        self._sensitivity = bind(sensitivity, inputs, (self.z_final, self._G_transposed))

    def load(self, horizon: Horizon) -> None:
        """Copy a horizon's z_0 and per-step parameters into the kernel's inputs."""
        self.z0[:] = horizon.problem.z0
        self.params[:] = step_parameters(horizon).T

    def final(self, u: np.ndarray) -> np.ndarray:
        """z_N for the plan ``u`` (N, 2m) (a view, overwritten by the next call)."""
        self.u[:] = u
        self._final[1]()
        return self.z_final

    def plan_final(self, v: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """z_N for the plan (v, ξ), each (N, m), as a new array (for the exact check of
        :func:`..ocp.make_solution`; the kernel must be loaded with the plan's horizon)."""
        return self.final(np.hstack([v, xi])).copy()

    def sensitivity(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(z_N, ∂z_N/∂u) for the plan ``u``; G is (2m, N·2m) (views, overwritten later)."""
        self.u[:] = u
        self._sensitivity[1]()
        return self.z_final, self._G_transposed.T


@lru_cache(maxsize=16)
def rollout_kernel(m: int, N: int, compiled: bool = True) -> RolloutKernel:
    """The (cached) kernel for task dimension m and N steps."""
    return RolloutKernel(m, N, compiled)
