"""The optimal control problem of eq. 12–13 as data: :class:`OcpProblem` and its bounds.

    minimise   Σ_i ‖w ⊙ (v_i − v_ref,i)‖² + η ‖ξ_i − ξ_ref,i‖²                      (eq. 12)
    over       v_0..v_{N−1}, ξ_0..ξ_{N−1}
    s.t.       z_0 = [x̃(t_j); x̃̇(t_j)],  z_{i+1} = h(z_i, ξ_i, v_i, H_i, F_ext)      (eq. 11)
               |z_N − [K_ref(T)⁻¹ F_ext; 0]| ≤ ε  element-wise                       (eq. 13)
               v_min,i ≤ v_i ≤ v_max,i,  ξ_min ≤ ξ_i ≤ ξ_max

h is the exact step of the prediction model eq. 5/10 (Λ and F_ext held at their values at t_j;
H_i from K_ref(t_j + iΔt), eq. 6), see :mod:`.oscillator`. The problem is JSON-serialisable
(the PROBLEM.json of ``vicmpc solve``). :mod:`.horizon` prepares it for solving (the double
diagonalisation of every step in slot order, the exact prediction, the cost, the terminal
check); :mod:`.solution` holds the result type shared by every solver backend.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ProblemError
from .inputs import number, numeric_array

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
            sampled modal oscillator holds with its margin
            (:func:`.sampled_oscillator.sampled_v_max`);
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
