"""Compiled kernels of the fast solver: how they are built, cached and bound; the rollout.

One exact step of eq. 11 in task coordinates is a small CasADi SX function; ``mapaccum``
chains it over the N steps of a plan (:class:`RolloutKernel`: the exact z_N that every plan's
terminal box is checked with). Kernels (these and those of :mod:`.riccati` and
:mod:`.iteration`) are generated as C and compiled once with the system's C compiler (a few
seconds), cached per content hash under ``$VICMPC_CACHE`` (default ``~/.cache/vicmpc``), and
called through CasADi's zero-copy buffer interface on preallocated numpy arrays. Without a
compiler, or if compiling fails, the same functions run in CasADi's virtual machine (slower,
same numbers). The loop's own kernel (:mod:`..tick`) is built with :func:`build_library` too,
when the loop starts, never inside a tick.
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

from ..horizon import Horizon
from .transcription import (
    inverse_bases,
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


#: compiler flags of CasADi-generated code: portable (no -march=native); -O3 on the generated
#: Newton-step kernel took 51 s instead of 15 s to build for N = 100 and left the closed loop's
#: median within noise (:mod:`.native` compiles its hand-written C with its own flags)
_FLAGS = ("-O2", "-shared", "-fPIC")


def cache_dir() -> Path:
    """Where compiled kernels are kept."""
    return Path(os.environ.get("VICMPC_CACHE", Path.home() / ".cache" / "vicmpc"))


def build_library(name: str, key: str, write_source, flags=_FLAGS,
                  then: str = "using CasADi's virtual machine") -> Path | None:
    """A shared library built from C source (cached under :func:`cache_dir` by ``key``, a
    string that determines the source), or None without a compiler or if compiling fails.

    ``write_source(directory)`` writes the source into a temporary directory and returns the
    file's path; the library is built next to the cache entry and renamed into place, so a
    concurrent build never leaves a partial file. A failure is reported on stderr with
    ``then``, what the caller does instead.
    """
    compiler = shutil.which(os.environ.get("CC", "gcc"))
    if compiler is None:
        return None
    digest = hashlib.sha256((ca.__version__ + " ".join(flags) + key).encode()).hexdigest()[:16]
    library = cache_dir() / f"{name}_{digest}.so"
    if library.exists():
        return library
    try:
        library.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            source = write_source(tmp)
            partial = library.with_suffix(f".{os.getpid()}.tmp")
            subprocess.run([compiler, *flags, "-o", str(partial), str(source), "-lm"],
                           check=True, capture_output=True, timeout=600)
            os.replace(partial, library)
    except (OSError, subprocess.SubprocessError) as exc:
        print(f"vicmpc: compiling {name} failed ({exc}); {then}", file=sys.stderr)
        return None
    return library


def compile_function(function: ca.Function) -> ca.Function | None:
    """The function compiled to a shared library (cached), or None without a compiler."""

    def write_source(directory: str) -> str:
        source = f"{function.name()}.c"
        generator = ca.CodeGenerator(source, {"with_header": False})
        generator.add(function)
        generator.generate(directory + os.sep)
        return os.path.join(directory, source)

    library = build_library(function.name(), function.serialize(), write_source)
    return None if library is None else ca.external(function.name(), str(library))


def compile_functions(functions, compiled: bool = True) -> tuple[ca.Function, ...]:
    """Each function compiled (:func:`compile_function`, falling back to itself), or all as
    they are when ``compiled`` is false."""
    if not compiled:
        return tuple(functions)
    return tuple(compile_function(f) or f for f in functions)


@lru_cache(maxsize=16)
def _final_function(m: int, N: int, compiled: bool) -> ca.Function:
    """(z_0, U, params) ↦ z_N: the N exact steps chained by ``mapaccum``."""
    z, u, p, z_next = _step_symbols(m)
    forward = ca.Function(f"vicmpc_fwd0_{m}", [z, u, p], [z_next]).mapaccum(
        f"vicmpc_final_{m}_{N}", N)
    z0 = ca.MX.sym("z0", 2 * m)
    U = ca.MX.sym("U", 2 * m, N)
    params = ca.MX.sym("params", step_parameter_count(m), N)
    final = ca.Function(f"vicmpc_final_{m}_{N}_mx", [z0, U, params],
                        [forward(z0, U, params)[:, -1]])
    return compile_functions([final], compiled)[0]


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
    """z_N of a plan for one (m, N), evaluated in place on preallocated arrays.

    Layout (numpy, C order): ``u`` is (N, 2m) with row i = [v_i, ξ_i].
    """

    def __init__(self, m: int, N: int, compiled: bool = True):
        self.m, self.N = m, N
        n2 = 2 * m
        self.z0 = np.zeros(n2)
        self.u = np.zeros((N, n2))
        self.params = np.zeros((N, step_parameter_count(m)))
        self.z_final = np.zeros(n2)
        self._loaded: Horizon | None = None
        self._final = bind(_final_function(m, N, compiled), (self.z0, self.u, self.params),
                           (self.z_final,))

    def load(self, horizon: Horizon) -> None:
        """Copy a horizon's z_0 and per-step parameters into the kernel's inputs (nothing to
        do if this horizon is the one loaded last: horizons are immutable)."""
        if self._loaded is horizon:
            return
        self._loaded = horizon
        self.z0[:] = horizon.problem.z0
        self.params[:] = step_parameters(
            horizon, inverse_bases(horizon, horizon.H[: horizon.N])).T

    def final(self, u: np.ndarray) -> np.ndarray:
        """z_N for the plan ``u`` (N, 2m) (a view, overwritten by the next call)."""
        self.u[:] = u
        self._final[1]()
        return self.z_final

    def plan_final(self, v: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """z_N for the plan (v, ξ), each (N, m), as a new array (for the exact check of
        :func:`..solution.make_solution`; the kernel must be loaded with the plan's horizon)."""
        return self.final(np.hstack([v, xi])).copy()


@lru_cache(maxsize=16)
def rollout_kernel(m: int, N: int, compiled: bool = True) -> RolloutKernel:
    """The (cached) kernel for task dimension m and N steps."""
    return RolloutKernel(m, N, compiled)
