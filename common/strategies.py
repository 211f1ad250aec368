"""Gain strategies: what K_d and D_d the impedance law applies at each tick.

Every strategy answers ``gains(t, modes, K_ref) -> Gains`` from the loop's current double
diagonalisation (``modes``: slot-ordered H and v_ref of Λ(q(t)) and K_ref(t)). Strategies:

- ``constant``: K_ref(0) held, damping per the scenario;
- ``naive``: K_ref(t) applied directly ("naive VIC"), damping per the scenario;
- ``mpc``: the optimiser's plan through eq. 14, K_d = H_t diag(v*) H_tᵀ,
  D_d = 2 H_t diag(ξ* ⊙ √v*) H_tᵀ, with a watchdog (:class:`MpcStrategy`).

The baselines (:mod:`.baselines`: filtered gains, energy tank, stability condition) implement
the same protocol.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np

from .diagonalisation import Modes, double_diagonalise
from .solution import Solution

if TYPE_CHECKING:
    from .safety import GainLimits


class Gains(NamedTuple):
    """The gains for one tick (a named tuple, not a dataclass: one or two are made every
    tick, and a tuple is made in a fraction of the time).

    Attributes:
        K: stiffness K_d (m, m).
        D: damping D_d (m, m).
        v: applied transformed eigenvalues per slot (m,), NaN when not expressed in v.
        xi: applied damping ratios per slot (m,), NaN when not expressed in ξ.
        source: ``"reference"``, ``"constant"``, ``"plan"`` or ``"hold"``.
    """

    K: np.ndarray
    D: np.ndarray
    v: np.ndarray
    xi: np.ndarray
    source: str


@dataclass(frozen=True)
class Plan:
    """A plan received from the optimiser (the fields of a Solution the loop needs).

    Attributes:
        t0: the sample time t_j it was solved for, loop clock [s].
        dt: its step Δt [s].
        v: transformed eigenvalues per step and slot (N, m), positive.
        xi: damping ratios per step and slot (N, m).
        found: only found plans are applied.
        verify: ``verify(i)`` is None where element i may be applied, else the reason it may
            not (asked once per element, before it first applies; None: nothing to ask).
        sender: the optimiser that sent it (only its own later plan for the same t_j
            replaces it).
    """

    t0: float
    dt: float
    v: np.ndarray
    xi: np.ndarray
    found: bool = True
    verify: Callable[[int], str | None] | None = field(default=None, compare=False)
    sender: str = ""

    @property
    def N(self) -> int:
        return self.v.shape[0]


@dataclass(frozen=True)
class DampingRule:
    """How constant and naive strategies damp.

    Attributes:
        matrix: a fixed damping matrix D_d (m, m), as in the paper's scenarios A and B; or
        ratio: damping ratios ξ, D_d = D(ξ, v) of the applied stiffness (eq. 9).
    """

    matrix: np.ndarray | None = None
    ratio: np.ndarray | None = None

    def damping_for(self, modes: Modes, K: np.ndarray, K_is_reference: bool) -> np.ndarray:
        """D_d for stiffness K; ``modes`` diagonalise (Λ, K_ref) and are reused if K = K_ref."""
        if self.matrix is not None:
            return self.matrix
        if not K_is_reference:
            modes = double_diagonalise(modes.H @ modes.H.T, K)
        ratio = self.ratio if self.ratio.shape == modes.v.shape else \
            np.broadcast_to(self.ratio, modes.v.shape)
        return modes.gains(modes.v, ratio)[1]


class Strategy(Protocol):
    name: str

    def gains(self, t: float, modes: Modes, K_ref: np.ndarray) -> Gains:
        """Gains at loop time t in [s]."""
        ...


@lru_cache(maxsize=8)
def _nan(m: int) -> np.ndarray:
    """m NaNs (one read-only array per m: gains are never changed in place)."""
    nan = np.full(m, np.nan)
    nan.flags.writeable = False
    return nan


class ConstantStrategy:
    """K_d = K_ref at the first tick, held for the whole run."""

    name = "constant"

    def __init__(self, rule: DampingRule):
        self.rule = rule
        self._K: np.ndarray | None = None

    def gains(self, t: float, modes: Modes, K_ref: np.ndarray) -> Gains:
        if self._K is None:
            self._K = K_ref.copy()
        m = len(modes.v)
        D = self.rule.damping_for(modes, self._K, K_is_reference=False)
        return Gains(self._K, D, _nan(m), _nan(m), "constant")


class NaiveStrategy:
    """K_d = K_ref(t) applied directly (can pump energy in: V̇ in docs/method.md)."""

    name = "naive"

    def __init__(self, rule: DampingRule):
        self.rule = rule

    def gains(self, t: float, modes: Modes, K_ref: np.ndarray) -> Gains:
        m = len(modes.v)
        D = self.rule.damping_for(modes, K_ref, K_is_reference=True)
        return Gains(K_ref, D, modes.v, _nan(m), "reference")


class MpcStrategy:
    """Follows the optimiser's plan in time (eq. 14), with a loop-side watchdog.

    At time t in the plan's span [t_j, t_j + NΔt) the gains are the element of the current
    interval, i = ⌊(t − t_j)/Δt⌋ (``hold_first=True``: the paper's v*_0, ξ*_0 until the next
    plan), for as long as the plan is at most ``max_age`` old. When there is no plan, the plan
    has run out or is too old, the watchdog holds the last applied K_d and D_d constant (a
    constant impedance is passive; the stiffness is never raised without the optimiser).
    Before the first plan it holds K_ref with the reference damping ratios.

    With ``limits``, the gains of every tick that follows a plan are checked
    (:class:`.safety.GainLimits`: the same element's K_d moves with Λ from tick to tick), and a
    received plan's element by its own :attr:`Plan.verify` at the first tick it applies; an
    element failing either drops the plan, counted in :attr:`rejections`, and the watchdog
    holds the gains of the tick before.

    Args:
        xi_ref: damping ratios used before the first plan (m,).
        hold_first: apply only the plan's first element (the paper's behaviour).
        max_age: a plan older than this in [s] (since its t_j) is not followed.
        limits: absolute bounds on K_d and D_d, or None for none.
    """

    name = "mpc"

    def __init__(self, xi_ref: np.ndarray, hold_first: bool = False, max_age: float = np.inf,
                 limits: GainLimits | None = None):
        self.xi_ref = np.asarray(xi_ref, dtype=float)
        self.hold_first = hold_first
        self.max_age = float(max_age)
        self.limits = limits
        self.plan: Plan | Solution | None = None
        self.state = "initial"  #: watchdog state: initial | plan | hold
        self.transitions: list[tuple[float, str]] = []
        self.rejections: collections.Counter = collections.Counter()  #: ``gains:<reason>``
        self._held: Gains | None = None
        self._accepted = False  # whether any plan was taken
        self._checked: tuple[object, int] = (None, -1)  # the plan (by identity) and element
        self._prepared: object = None  # the plan whose later elements :meth:`prepare` checked

    def accept(self, plan: Plan | Solution) -> bool:
        """Take a newly solved plan: a found one for a later sample instant than the current
        plan's, or for the same instant from the same optimiser (which may follow a solve's
        first plan with a cheaper one); an earlier instant, or another sender's plan for the
        same one, is refused."""
        if not plan.found or plan is self.plan or refusal(plan.t0, _sender(plan), self.plan):
            return False
        self.plan, self._accepted = plan, True
        return True

    def prepare(self, t: float) -> None:
        """Between ticks, before the one at loop time ``t`` [s]: where that tick applies a
        held plan's element i ≥ 1 for the first time, call its :attr:`Plan.verify` now, so
        that its first call for a later element (eq. 6 over the horizon) does not fall in
        the tick; the tick's own call then only compares."""
        plan = self.plan
        verify = getattr(plan, "verify", None)
        if verify is None or self.hold_first or self._prepared is plan:
            return
        index = element_index(plan, t)
        if 1 <= index < plan.N:
            verify(index)
            self._prepared = plan

    def _set_state(self, t: float, state: str) -> None:
        if state != self.state:
            self.state = state
            self.transitions.append((t, state))

    def _element(self, t: float, modes: Modes) -> Gains | None:
        """The gains of the plan's current element, or None where it is not to be applied."""
        plan = self.plan
        age = t - plan.t0
        index = 0 if self.hold_first else element_index(plan, t)
        if not (0.0 <= age <= self.max_age and index < plan.N):
            return None
        index = max(index, 0)
        v, xi = plan.v[index], plan.xi[index]
        reason = None
        if self._checked[0] is not plan or self._checked[1] != index:
            verify = getattr(plan, "verify", None)  # a Solution has none: solved here
            reason = verify(index) if verify is not None else None
        if not reason and self.limits is not None:  # every tick: H moves with Λ
            K, D, reason = modes.bounded_gains(v, xi, self.limits)
        elif not reason:
            K, D = modes.gains(v, xi)
        if reason:
            self.rejections[f"gains:{reason}"] += 1
            self.plan = None
            return None
        self._checked = (plan, index)
        return Gains(K, D, v, xi, "plan")

    def gains(self, t: float, modes: Modes, K_ref: np.ndarray) -> Gains:
        if self.plan is not None:
            g = self._element(t, modes)
            if g is not None:
                self._set_state(t, "plan")
                self._held = g
                return g
        if self._held is None:
            xi = np.broadcast_to(self.xi_ref, modes.v.shape)
            self._held = Gains(*modes.gains(modes.v, xi), modes.v, xi, "hold")
        if self._accepted:
            self._set_state(t, "hold")
        h = self._held
        return Gains(h.K, h.D, h.v, h.xi, "hold" if self._accepted else "initial")


def element_index(plan: Plan | Solution, t: float) -> int:
    """The element of ``plan`` whose interval holds loop time ``t`` [s]: ⌊(t − t_j)/Δt⌋, an
    instant within 1e-9 of an interval's start counted in it (negative before t_j)."""
    return int(np.floor((t - plan.t0) / plan.dt + 1e-9))


def refusal(t0: float, sender: str, current: Plan | Solution | None) -> str | None:
    """Why a plan for sample instant ``t0`` [s] from ``sender`` may not replace ``current``:
    ``"older"`` (an earlier instant), ``"other_sender"`` (another optimiser's plan for the
    same instant), or None (it may)."""
    if current is None or t0 > current.t0:
        return None
    if t0 < current.t0:
        return "older"
    return None if sender == _sender(current) else "other_sender"


def _sender(plan: Plan | Solution) -> str:
    """Who sent a plan ("" for one solved in this process)."""
    return getattr(plan, "sender", "")
