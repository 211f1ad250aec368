"""The optimal control problem of eq. 12–13 and what every solver shares.

    minimise   Σ_i ‖w ⊙ (v_i − v_ref,i)‖² + η ‖ξ_i − ξ_ref,i‖²                      (eq. 12)
    over       v_0..v_{N−1}, ξ_0..ξ_{N−1}
    s.t.       z_0 = [x̃(t_j); x̃̇(t_j)],  z_{i+1} = h(z_i, ξ_i, v_i, H_i, F_ext)      (eq. 11)
               |z_N − [K_ref(T)⁻¹ F_ext; 0]| ≤ ε  element-wise                       (eq. 13)
               v_min,i ≤ v_i ≤ v_max,i,  ξ_min ≤ ξ_i ≤ ξ_max

h is the exact step of the prediction model eq. 5/10 (Λ and F_ext held at their values at t_j;
H_i from K_ref(t_j + iΔt), eq. 6), see :mod:`.oscillator`. This module holds the problem
(:class:`OcpProblem`, JSON-serialisable), its preparation into a :class:`Horizon` (the double
diagonalisation of every step in slot order), the exact prediction, the cost, the terminal
check, and the result type :class:`Solution` shared by every solver backend.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .diagonalisation import ModeTracker, damping, stiffness
from .errors import ProblemError
from .inputs import number, numeric_array
from .oscillator import modal_step_np, transition_np
from .tick import horizon_modes

#: Largest horizon (steps) and task dimension a PROBLEM.json may ask for (the wire protocol's
#: N limit; m: two rigid bodies' task coordinates).
MAX_N, MAX_M = 1000, 12


@dataclass(frozen=True)
class OcpBounds:
    """Box bounds of the decision variables.

    Attributes:
        v_min_ratio: v_i ≥ v_min_ratio · v_ref,i (keeps v > 0, so √v exists).
        v_max_ratio: v_i ≤ v_max_ratio · v_ref,i (no unbounded stiffening).
        xi_min: lower bound on every damping ratio ξ.
        xi_max: upper bound on every damping ratio ξ.
        v_max: an absolute cap on every v_i in [1/s²] (inf: none): the largest v the loop's
            sampled modal oscillator holds with its margin (:func:`.safety.sampled_v_max`);
            where v_max_ratio · v_ref,i exceeds it, v_i ≤ v_max (and the lower bound is
            lowered to it where v_min_ratio · v_ref,i would exceed it too).
    """

    v_min_ratio: float = 0.01
    v_max_ratio: float = 100.0
    xi_min: float = 0.01
    xi_max: float = 3.0
    v_max: float = np.inf

    def __post_init__(self):
        if not (0.0 < self.v_min_ratio < 1.0 < self.v_max_ratio):
            raise ProblemError("bounds need 0 < v_min_ratio < 1 < v_max_ratio")
        if not (0.0 <= self.xi_min < self.xi_max):
            raise ProblemError("bounds need 0 ≤ xi_min < xi_max")
        if not self.v_max > 0.0:
            raise ProblemError("bounds need v_max > 0 (or leave it out: no cap)")

    def ratio_box(self, v_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The bounds of v_i / v_ref,i for reference eigenvalues ``v_ref`` (N, m): each (N, m),
        exactly v_min_ratio and v_max_ratio wherever the cap v_max does not bind."""
        upper = np.minimum(self.v_max_ratio, self.v_max / v_ref)
        return np.minimum(self.v_min_ratio, upper), upper

    def v_box(self, v_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The bounds v_lower,i ≤ v_i ≤ v_upper,i of eq. 12–13 for ``v_ref`` (N, m)."""
        lower, upper = self.ratio_box(v_ref)
        return lower * v_ref, upper * v_ref


def _array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != shape:
        raise ProblemError(f"{name} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ProblemError(f"{name} has non-finite entries")
    return arr


def _spd(name: str, value: np.ndarray) -> None:
    """Raise unless ``value`` (m, m), or each matrix of a stack (…, m, m), is symmetric
    (to 1e-9 relative) and positive definite; a stack's message names the first bad index."""
    stack = value.reshape(-1, *value.shape[-2:])
    transposed = np.swapaxes(stack, -1, -2)
    scale = np.maximum(1.0, np.abs(stack).max(axis=(-2, -1)))[:, None, None]
    asymmetric = np.any(np.abs(stack - transposed) > 1e-9 * scale + 1e-9 * np.abs(transposed),
                        axis=(-2, -1))
    indefinite = np.linalg.eigvalsh(0.5 * (stack + transposed)).min(axis=-1) <= 0.0
    bad = asymmetric | indefinite
    if bad.any():
        first = int(np.argmax(bad))
        where = f"{name}[{first}]" if value.ndim > 2 else name
        what = "symmetric" if asymmetric[first] else "positive definite"
        raise ProblemError(f"{where} is not {what}")


@dataclass(frozen=True)
class OcpProblem:
    """One instance of eq. 12–13, as sampled at t_j.

    Attributes:
        Lambda: task-space inertia Λ(q(t_j)), SPD (m, m), held over the horizon.
        z0: initial error state [x̃; x̃̇] (2m,).
        F_ext: external wrench estimate in task coordinates (m,), held over the horizon.
        K_ref: reference stiffness at t_j + iΔt, i = 0..N, each SPD (N+1, m, m).
        T: horizon length in [s]; Δt = T/N.
        w: eigenvalue weights per slot (m,) (slot k: see :mod:`.diagonalisation`).
        eta: damping-ratio weight η > 0.
        xi_ref: reference damping ratios (N, m).
        eps: terminal box half-widths ε (2m,).
        bounds: decision-variable bounds.
        H0: optional slot-ordered basis at t_j to continue (the loop's); None orders by axes.
        t0: the sample time t_j in [s] (loop clock), carried into the plan.
    """

    Lambda: np.ndarray
    z0: np.ndarray
    F_ext: np.ndarray
    K_ref: np.ndarray
    T: float
    w: np.ndarray
    eta: float
    xi_ref: np.ndarray
    eps: np.ndarray
    bounds: OcpBounds = field(default_factory=OcpBounds)
    H0: np.ndarray | None = None
    t0: float = 0.0

    def __post_init__(self):
        Lambda = np.array(self.Lambda, dtype=float)
        if Lambda.ndim != 2 or Lambda.shape[0] != Lambda.shape[1]:
            raise ProblemError(f"Lambda must be square, got shape {Lambda.shape}")
        m = Lambda.shape[0]
        K_ref = np.array(self.K_ref, dtype=float)
        if K_ref.ndim != 3 or K_ref.shape[1:] != (m, m) or K_ref.shape[0] < 2:
            raise ProblemError(
                f"K_ref must hold N+1 ≥ 2 matrices of {m}×{m}, got shape {K_ref.shape}"
            )
        N = K_ref.shape[0] - 1
        xi_ref = np.array(self.xi_ref, dtype=float)
        if xi_ref.ndim <= 1:
            xi_ref = np.broadcast_to(xi_ref, (m,)) if xi_ref.ndim == 1 else np.full(m, xi_ref)
            xi_ref = np.tile(xi_ref, (N, 1))
        set_ = object.__setattr__
        set_(self, "Lambda", _array("Lambda", Lambda, (m, m)))
        set_(self, "z0", _array("z0", self.z0, (2 * m,)))
        set_(self, "F_ext", _array("F_ext", self.F_ext, (m,)))
        set_(self, "K_ref", _array("K_ref", K_ref, (N + 1, m, m)))
        set_(self, "w", _array("w", self.w, (m,)))
        set_(self, "xi_ref", _array("xi_ref", xi_ref, (N, m)))
        set_(self, "eps", _array("eps", self.eps, (2 * m,)))
        if self.H0 is not None:
            set_(self, "H0", _array("H0", self.H0, (m, m)))
        if not (np.isfinite(self.T) and self.T > 0):
            raise ProblemError(f"T must be a positive horizon in seconds, got {self.T}")
        if not (np.isfinite(self.eta) and self.eta > 0):
            raise ProblemError(f"eta must be positive, got {self.eta}")
        if np.any(self.w < 0) or np.any(self.eps <= 0):
            raise ProblemError("w must be ≥ 0 and eps > 0")
        _spd("Lambda", self.Lambda)
        try:
            _spd("K_ref", self.K_ref)  # all N + 1 at once
        except ProblemError as exc:
            raise ProblemError(f"{exc}: every K_ref(t_j + iΔt) must be SPD") from None

    @property
    def m(self) -> int:
        return self.Lambda.shape[0]

    @property
    def N(self) -> int:
        return self.K_ref.shape[0] - 1

    @property
    def dt(self) -> float:
        """Step length Δt = T/N in [s]."""
        return self.T / self.N

    def to_dict(self) -> dict[str, Any]:
        """The PROBLEM.json layout of ``vicmpc solve`` (plain lists)."""
        out = {
            "Lambda": self.Lambda.tolist(),
            "z0": self.z0.tolist(),
            "F_ext": self.F_ext.tolist(),
            "K_ref": self.K_ref.tolist(),
            "T": self.T,
            "N": self.N,
            "w": self.w.tolist(),
            "eta": self.eta,
            "xi_ref": self.xi_ref.tolist(),
            "eps": self.eps.tolist(),
            "bounds": {
                "v_min_ratio": self.bounds.v_min_ratio,
                "v_max_ratio": self.bounds.v_max_ratio,
                "xi_min": self.bounds.xi_min,
                "xi_max": self.bounds.xi_max,
            },
            "t0": self.t0,
        }
        if np.isfinite(self.bounds.v_max):  # JSON has no infinity: no cap is no key
            out["bounds"]["v_max"] = self.bounds.v_max
        if self.H0 is not None:
            out["H0"] = self.H0.tolist()
        return out

    @classmethod
    def from_dict(cls, data: Any) -> OcpProblem:
        """Build from the PROBLEM.json layout; see the README's "vicmpc solve" section.

        Every field's type and size is checked before any arithmetic: numbers are JSON
        numbers (not strings, booleans or null), arrays nested lists of numbers, at most
        :data:`MAX_N` steps and :data:`MAX_M` task coordinates.

        Raises:
            ProblemError: naming the field and what to give instead.
        """
        required = ["Lambda", "z0", "F_ext", "K_ref", "T", "w", "eta", "xi_ref", "eps"]
        if not isinstance(data, dict):
            raise ProblemError(f"a problem is a JSON object with the keys {required}, got "
                               f"{type(data).__name__}")
        missing = [k for k in required if k not in data]
        if missing:
            raise ProblemError(f"problem is missing {missing}; see the README for the layout")
        known = set(required) | {"N", "bounds", "H0", "t0"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ProblemError(f"unknown problem fields {unknown}")
        arrays = {name: numeric_array(data[name], name, ndim, ProblemError)
                  for name, ndim in (("Lambda", 2), ("z0", 1), ("F_ext", 1), ("K_ref", 3),
                                     ("w", 1), ("xi_ref", 2), ("eps", 1))}
        if data.get("H0") is not None:
            arrays["H0"] = numeric_array(data["H0"], "H0", 2, ProblemError)
        K_ref = arrays["K_ref"]
        if K_ref.ndim != 3 or not 2 <= len(K_ref) <= MAX_N + 1 or K_ref.shape[1] > MAX_M:
            raise ProblemError(f"K_ref must hold N + 1 matrices of m×m with 1 ≤ N ≤ {MAX_N} "
                               f"and m ≤ {MAX_M}, got shape {K_ref.shape}")
        xi_ref, m = arrays["xi_ref"], K_ref.shape[1]
        if xi_ref.ndim == 1 and xi_ref.shape != (m,):
            raise ProblemError(f"xi_ref is a number, {m} numbers or N rows of {m}, got shape "
                               f"{xi_ref.shape}")
        if "N" in data and data["N"] != len(K_ref) - 1:
            raise ProblemError(
                f"N = {data['N']!r} but K_ref holds {len(K_ref)} matrices (needs N+1)")
        return cls(**arrays, T=number(data["T"], "T", ProblemError),
                   eta=number(data["eta"], "eta", ProblemError), bounds=_bounds(data),
                   t0=number(data.get("t0", 0.0), "t0", ProblemError))


def _bounds(data: dict[str, Any]) -> OcpBounds:
    """The ``bounds`` object of a PROBLEM.json (defaults for what it omits)."""
    given = data.get("bounds", {})
    fields = list(OcpBounds.__dataclass_fields__)
    if not isinstance(given, dict) or set(given) - set(fields):
        raise ProblemError(f"bounds is an object with some of the keys {fields}, got {given!r}")
    return OcpBounds(**{k: number(v, f"bounds.{k}", ProblemError) for k, v in given.items()})


@dataclass(frozen=True)
class Horizon:
    """A problem prepared for solving: eq. 6 at every step, in slot order.

    Attributes:
        problem: the problem.
        H: slot-ordered H_i for i = 0..N (N+1, m, m).
        v_ref: reference transformed eigenvalues v_ref,i (N, m).
        modal_force: f_i = H_i⁻¹ F_ext (N, m).
        target: [K_ref(T)⁻¹ F_ext; 0] (2m,).
        v_lower, v_upper: bounds on v_i (N, m).
    """

    problem: OcpProblem
    H: np.ndarray
    v_ref: np.ndarray
    modal_force: np.ndarray
    target: np.ndarray
    v_lower: np.ndarray
    v_upper: np.ndarray

    @property
    def m(self) -> int:
        return self.problem.m

    @property
    def N(self) -> int:
        return self.problem.N

    @property
    def dt(self) -> float:
        return self.problem.dt


def reference_modes(Lambda: np.ndarray, K_ref: np.ndarray,
                    H0: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 6 for Λ and each K_ref(t_j + iΔt) of a stack (N+1, m, m), slots continuing H0
    (None: ordered by the task axes): H (N+1, m, m) and v_ref (N+1, m). The loop checks a
    received plan against the bounds of these (:mod:`.safety`), as the optimiser solved it."""
    modes = None if H0 is None else horizon_modes(Lambda, K_ref, H0)
    return modes or ModeTracker(H0).update_many(Lambda, K_ref)


def prepare(problem: OcpProblem) -> Horizon:
    """Double-diagonalise every step of the horizon with continuous slots (eq. 6)."""
    H, v_ref = reference_modes(problem.Lambda, problem.K_ref, problem.H0)
    N, m = problem.N, problem.m
    # H_i⁻¹ F for every step in one batched LAPACK call (the same solves, one at a time)
    force = np.broadcast_to(np.asarray(problem.F_ext, dtype=float), (N, m))[..., None]
    modal_force = np.linalg.solve(H[:N], force)[..., 0]
    target = np.concatenate([np.linalg.solve(problem.K_ref[-1], problem.F_ext), np.zeros(m)])
    v_lower, v_upper = problem.bounds.v_box(v_ref[:-1])
    return Horizon(
        problem=problem,
        H=H,
        v_ref=v_ref[:-1],
        modal_force=modal_force,
        target=target,
        v_lower=v_lower,
        v_upper=v_upper,
    )


def predict(horizon: Horizon, v: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Exact prediction z_0..z_N (N+1, 2m) of eq. 10–11 for the plan (v, ξ), each (N, m)."""
    m, N, dt = horizon.m, horizon.N, horizon.dt
    transitions = transition_np(v, xi, dt)  # all steps at once; the steps are small products
    H = horizon.H[:N]
    H_inv_T = np.linalg.inv(H).transpose(0, 2, 1)
    z = np.empty((N + 1, 2 * m))
    z[0] = horizon.problem.z0
    for i in range(N):
        eta, eta_rate = modal_step_np(
            H[i].T @ z[i, :m], H[i].T @ z[i, m:], v[i], xi[i], horizon.modal_force[i], dt,
            transition=tuple(entry[i] for entry in transitions))
        z[i + 1, :m] = H_inv_T[i] @ eta
        z[i + 1, m:] = H_inv_T[i] @ eta_rate
    return z


def cost(horizon: Horizon, v: np.ndarray, xi: np.ndarray) -> float:
    """Objective of eq. 12."""
    p = horizon.problem
    return float(np.sum((p.w * (v - horizon.v_ref)) ** 2) + p.eta * np.sum((xi - p.xi_ref) ** 2))


def terminal_excess(horizon: Horizon, z_N: np.ndarray) -> np.ndarray:
    """|z_N − target| − ε element-wise (2m,): ≤ 0 where eq. 13 holds."""
    return np.abs(z_N - horizon.target) - horizon.problem.eps


def terminal_ok(horizon: Horizon, v: np.ndarray, xi: np.ndarray, slack: float = 1e-3) -> bool:
    """Whether the plan meets eq. 13 under the exact dynamics, within ``slack`` · ε."""
    excess = terminal_excess(horizon, predict(horizon, v, xi)[-1])
    return bool(np.all(excess <= slack * horizon.problem.eps))


def plan_shift(horizon: Horizon, warm: Solution) -> int:
    """Whole steps Δt from the previous plan's t_j to this problem's (0 ≤ shift < N)."""
    p = horizon.problem
    shift = int(round((p.t0 - warm.t0) / p.dt)) if warm.dt > 0 else 0
    return min(max(shift, 0), p.N - 1)


def shift_rows(per_step: np.ndarray, shift: int) -> np.ndarray:
    """Per-step rows moved ``shift`` steps earlier, the last row repeated into the tail."""
    return np.concatenate([per_step[shift:], np.repeat(per_step[-1:], shift, axis=0)])


def initial_guess(horizon: Horizon, warm: Solution | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Plan to start a solver from: the previous plan shifted to t_j, else the references.

    The previous plan is shifted by the whole steps between its t_j and this one, its tail
    repeated, and clipped into the bounds.
    """
    p = horizon.problem
    if warm is None or warm.v.shape != (p.N, p.m):
        return horizon.v_ref.copy(), p.xi_ref.copy()
    shift = plan_shift(horizon, warm)
    v = np.clip(shift_rows(warm.v, shift), horizon.v_lower, horizon.v_upper)
    xi = shift_rows(warm.xi, shift)
    xi = np.clip(xi, p.bounds.xi_min, p.bounds.xi_max)
    return v, xi


@dataclass(frozen=True)
class Solution:
    """Result of one solve, in the style of qpsolvers' ``Solution``.

    Attributes:
        found: True only if the solver converged *and* the plan meets the terminal box under
            the exact dynamics. A failed or late solve is never ``found``.
        status: the backend's status string (e.g. Ipopt's ``Solve_Succeeded``).
        solver: backend name.
        v: the whole plan of transformed eigenvalues v_0..v_{N−1} per slot (N, m).
        xi: the whole plan of damping ratios ξ_0..ξ_{N−1} per slot (N, m).
        H: the slot-ordered H_i the plan refers to (N, m, m).
        t0: the sample time t_j the plan starts at, in [s].
        dt: the plan's step Δt in [s].
        cost: objective of eq. 12 at the plan.
        iterations: solver iterations.
        wall_s: solve wall time in [s].
        terminal_excess: |z_N − target| − ε under the exact dynamics (2m,).
    """

    found: bool
    status: str
    solver: str
    v: np.ndarray
    xi: np.ndarray
    H: np.ndarray
    t0: float
    dt: float
    cost: float
    iterations: int
    wall_s: float
    terminal_excess: np.ndarray

    @property
    def N(self) -> int:
        return self.v.shape[0]

    def stiffness_plan(self) -> np.ndarray:
        """K_i = H_i diag(v_i) H_iᵀ (eq. 8) for every step (N, m, m)."""
        return np.stack([stiffness(H, v) for H, v in zip(self.H, self.v, strict=True)])

    def damping_plan(self) -> np.ndarray:
        """D_i = 2 H_i diag(ξ_i ⊙ √v_i) H_iᵀ (eq. 9) for every step (N, m, m)."""
        return np.stack(
            [damping(H, v, xi) for H, v, xi in zip(self.H, self.v, self.xi, strict=True)]
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON printed by ``vicmpc solve``."""
        return {
            "found": self.found,
            "status": self.status,
            "solver": self.solver,
            "v": self.v.tolist(),
            "xi": self.xi.tolist(),
            "cost": self.cost,
            "iterations": self.iterations,
            "wall_s": self.wall_s,
            "t0": self.t0,
            "dt": self.dt,
            "terminal_excess": self.terminal_excess.tolist(),
            "K": self.stiffness_plan().tolist(),
            "D": self.damping_plan().tolist(),
        }


def make_solution(
    horizon: Horizon,
    v: np.ndarray,
    xi: np.ndarray,
    *,
    converged: bool,
    status: str,
    solver: str,
    iterations: int,
    wall_s: float,
    final_state=None,
) -> Solution:
    """Assemble a :class:`Solution`, re-checking eq. 13 with the exact dynamics.

    ``final_state`` is an optional callable (v, ξ) ↦ z_N that replaces :func:`predict` for
    the check, e.g. a solver's compiled exact rollout (tested equal to :func:`predict`).
    """
    finite = bool(np.all(np.isfinite(v)) and np.all(np.isfinite(xi)))
    if finite:
        z_N = final_state(v, xi) if final_state is not None else predict(horizon, v, xi)[-1]
        excess = terminal_excess(horizon, z_N)
        objective = cost(horizon, v, xi)
    else:
        excess = np.full(2 * horizon.m, np.inf)
        objective = float("inf")
    in_bounds = finite and bool(np.all(v > 0))
    found = converged and in_bounds and bool(np.all(excess <= 1e-3 * horizon.problem.eps))
    if converged and not found:
        status = f"{status} (terminal box violated under exact dynamics)"
    return Solution(
        found=found,
        status=status,
        solver=solver,
        v=np.asarray(v, dtype=float),
        xi=np.asarray(xi, dtype=float),
        H=horizon.H[:-1].copy(),
        t0=horizon.problem.t0,
        dt=horizon.dt,
        cost=objective,
        iterations=int(iterations),
        wall_s=float(wall_s),
        terminal_excess=excess,
    )
