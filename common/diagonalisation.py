"""Double diagonalisation (eq. 6, 8, 9, 14) with a continuous mode order.

For SPD Λ and K_ref: Λ = L Lᵀ (Cholesky), L⁻¹ K_ref L⁻ᵀ = Q diag(v_ref) Qᵀ, H = L Q, so that
Λ = H Hᵀ and K_ref = H diag(v_ref) Hᵀ. For positive v and damping ratios ξ the gains are

    K(v)    = H diag(v) Hᵀ                 (eq. 8, applied as K_d in eq. 14)
    D(ξ, v) = 2 H diag(ξ ⊙ √v) Hᵀ          (eq. 9, applied as D_d in eq. 14)

Mode order ("slots"). ``numpy.linalg.eigh`` sorts eigenvalues ascending, so its order swaps
whenever two eigenvalues cross. vicmpc keeps a fixed slot per mode instead:

1. the first time (no previous basis), slot k holds the mode whose shape (column k of H⁻ᵀ,
   normalised) is most aligned with task axis k — a best one-to-one assignment;
2. afterwards, each new mode goes to the slot of the previous mode it overlaps most in the
   Λ⁻¹ inner product (in which the columns of H are orthonormal), and its sign is chosen to
   keep the overlap positive.

The weights ``w[k]`` of eq. 12 and the plan's ``v[:, k]``, ``xi[:, k]`` refer to slot k: the
mode that started aligned with task axis k, followed by continuity. The loop's tracker and the
MPC's horizon share this rule and the MPC starts from the loop's basis, so both name the same
mode by the same slot.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from .errors import GainError

if TYPE_CHECKING:
    from .safety import GainLimits


@dataclass(frozen=True)
class Modes:
    """A double diagonalisation in slot order.

    Attributes:
        H: transformation with Λ = H Hᵀ, columns in slot order (m, m).
        v: transformed eigenvalues of K_ref in slot order (m,), i.e. v_ref.
    """

    H: np.ndarray
    v: np.ndarray

    def gains(self, v: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """K(v) and D(ξ, v) in this basis (eq. 8, 9), new arrays (m, m)."""
        return stiffness(self.H, v), damping(self.H, v, xi)

    def bounded_gains(self, v: np.ndarray, xi: np.ndarray,
                      limits: GainLimits) -> tuple[np.ndarray, np.ndarray, str]:
        """:meth:`gains` and the bound of ``limits`` they are not shown to hold
        (:meth:`.safety.GainLimits.exceeded`: ``"k_max"``, ``"d_max"`` or ``""``)."""
        K, D = self.gains(v, xi)
        return K, D, limits.exceeded(K, D)


def _inertia_factor(Lambda: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """L and L⁻¹ with Λ = LLᵀ."""
    try:
        L = np.linalg.cholesky(Lambda)
    except np.linalg.LinAlgError as exc:
        raise GainError("Λ is not positive definite: the robot is at a singularity") from exc
    return L, np.linalg.inv(L)


def _decompose(Lambda: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, ...]:
    """L, L⁻¹ (Λ = LLᵀ), v and Q (L⁻¹KL⁻ᵀ = Q diag(v) Qᵀ) in eigh order."""
    L, L_inv = _inertia_factor(Lambda)
    S = L_inv @ K @ L_inv.T
    v, Q = np.linalg.eigh(0.5 * (S + S.T))
    if not v[0] > 0.0:
        raise GainError(f"K is not positive definite (transformed eigenvalues {v})")
    return L, L_inv, v, Q


def double_diagonalise(Lambda: np.ndarray, K: np.ndarray) -> Modes:
    """Eq. 6 in ``eigh`` order: H = L Q with L⁻¹ K L⁻ᵀ = Q diag(v) Qᵀ.

    Args:
        Lambda: SPD task-space inertia Λ (m, m).
        K: SPD stiffness (m, m).

    Raises:
        GainError: if Λ or K is not symmetric positive definite.
    """
    L, _, v, Q = _decompose(Lambda, K)
    return Modes(H=L @ Q, v=v)


def stiffness(H: np.ndarray, v: np.ndarray) -> np.ndarray:
    """K(v) = H diag(v) Hᵀ (eq. 8)."""
    return (H * v) @ H.T


def damping(H: np.ndarray, v: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """D(ξ, v) = 2 H diag(ξ ⊙ √v) Hᵀ (eq. 9)."""
    return (H * (2.0 * xi * np.sqrt(v))) @ H.T


@lru_cache(maxsize=8)
def _permutations(m: int) -> np.ndarray:
    return np.array(list(itertools.permutations(range(m))), dtype=int)


def _best_assignment(score: np.ndarray) -> np.ndarray:
    """perm maximising Σ_k score[k, perm[k]] (slot k gets mode perm[k])."""
    greedy = np.argmax(score, axis=1)
    if np.bincount(greedy, minlength=score.shape[1]).max() == 1:
        return greedy  # every slot's best mode is a different one: that is the optimum
    perms = _permutations(score.shape[0])
    totals = score[np.arange(score.shape[0]), perms].sum(axis=1)
    return perms[int(np.argmax(totals))]


def order_by_axes(modes: Modes) -> Modes:
    """Slot k gets the mode whose shape is most aligned with task axis k."""
    shapes = np.linalg.inv(modes.H).T
    shapes = shapes / np.linalg.norm(shapes, axis=0)
    perm = _best_assignment(shapes**2)
    H = modes.H[:, perm]
    signs = np.sign(np.diag(np.linalg.inv(H).T))
    signs[signs == 0] = 1.0
    return Modes(H=H * signs, v=modes.v[perm])


def match_modes(previous_H: np.ndarray, modes: Modes, Lambda: np.ndarray) -> Modes:
    """Reorder ``modes`` so slot k continues the previous basis' column k.

    Args:
        previous_H: the slot-ordered H of the previous instant (m, m).
        modes: the new diagonalisation, any order.
        Lambda: the Λ that ``modes`` diagonalises (m, m).
    """
    return _match(previous_H.T @ np.linalg.solve(Lambda, modes.H), modes.H, modes.v)


def _match(overlap: np.ndarray, H: np.ndarray, v: np.ndarray) -> Modes:
    """Slots from the Λ⁻¹ overlap H_prevᵀ Λ⁻¹ H of the previous and the new basis."""
    perm = _best_assignment(np.abs(overlap))
    picked = overlap[np.arange(len(perm)), perm]
    signs = np.where(picked < 0.0, -1.0, 1.0)
    return Modes(H=H[:, perm] * signs, v=v[perm])


class ModeTracker:
    """Double diagonalisation with slots that stay attached to the same mode over time."""

    def __init__(self, initial_H: np.ndarray | None = None):
        self._H = None if initial_H is None else np.array(initial_H, dtype=float)

    @property
    def H(self) -> np.ndarray | None:
        """The last slot-ordered H, or None before the first update."""
        return self._H

    def reset(self, initial_H: np.ndarray | None = None) -> None:
        """Forget the history (the next update orders by task axes) or seed it with H."""
        self._H = None if initial_H is None else np.array(initial_H, dtype=float)

    def update_many(self, Lambda: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`update` for each of a stack K (n, m, m) in order, with one Λ: returns the
        slot-ordered H (n, m, m) and v (n, m). The same numbers as n calls of :meth:`update`
        (each step's decomposition is the same LAPACK call, batched)."""
        Lambda = np.array(Lambda, dtype=float)
        L, L_inv = _inertia_factor(Lambda)
        S = L_inv @ K @ L_inv.T
        values, vectors = np.linalg.eigh(0.5 * (S + np.swapaxes(S, -1, -2)))
        bad = ~(values[:, 0] > 0.0)
        if bad.any():
            raise GainError(f"K is not positive definite (transformed eigenvalues "
                            f"{values[int(np.argmax(bad))]})")
        bases = L @ vectors
        H, v = np.empty_like(bases), np.empty_like(values)
        for i in range(len(K)):
            modes = self._continue(L_inv, bases[i], values[i], vectors[i])
            H[i], v[i] = modes.H, modes.v
        return H, v

    def update(self, Lambda: np.ndarray, K: np.ndarray) -> Modes:
        """Diagonalise (Λ, K) and keep the slots continuous with the previous call."""
        L, L_inv, v, Q = _decompose(Lambda, K)
        return self._continue(L_inv, L @ Q, v, Q)

    def _continue(self, L_inv: np.ndarray, H: np.ndarray, v: np.ndarray,
                  Q: np.ndarray) -> Modes:
        """Slots for the new diagonalisation H = L Q: by task axes at first, else continuing
        the previous basis (H_prevᵀ Λ⁻¹ H = (L⁻¹ H_prev)ᵀ Q)."""
        if self._H is None:
            modes = order_by_axes(Modes(H=H, v=v))
        else:
            modes = _match((L_inv @ self._H).T @ Q, H, v)
        self._H = modes.H
        return modes
