"""The loop's last line, as pure code: what a plan, the gains and a tick may be, and the stop.

Each check is a counted rejection or a latched stop, never a silent clip:

- **Plans** (:class:`PlanLimits`, when a plan arrives): it must be one the optimiser could
  have returned for the settings the loop runs — N steps of Δt = T/N, every ξ within
  [ξ_min, ξ_max], every v within the OCP's own box (:meth:`.ocp.OcpBounds.v_box`) of the
  v_ref,i the optimiser bounded, and every element stable, with a margin, when sampled at the
  loop's rate (:func:`.sampled_oscillator.sampled_cap`).
- **Gains** (:class:`GainLimits`, at the first tick each plan element applies): K_d and D_d
  under absolute bounds per task axis (:class:`SafetySettings`).
- **Reflexes** (:class:`Reflexes`, every tick): joint positions inside the model's ranges
  less a margin, joint velocities under a fraction of the robot's limits, the flange's speed;
  with a torque that is non-finite k ticks in a row and any error inside a tick they latch a
  :class:`SafetyStop`, whose torque is :func:`stop_torque` (gravity and damping only).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .ocp import OcpBounds
from .protocol import ProtocolError
from .sampled_oscillator import sampled_cap

if TYPE_CHECKING:
    from .dynamics import TaskSpace
    from .scenarios import Scenario

#: What latched a safety stop, as the trace's ``safety`` column indexes it (0: none).
REFLEXES = ("", "joint_position", "joint_velocity", "flange_speed", "non_finite_torque",
            "error")
#: Relative slack of the v box and absolute slack of the ξ box a received plan is allowed
#: (a solver's own tolerance), and the relative slack of its Δt.
V_SLACK, XI_SLACK, DT_SLACK = 1e-6, 1e-6, 1e-9


@dataclass(frozen=True)
class SafetySettings:
    """The loop's own limits, inside the robot's (:mod:`.robot`).

    Attributes:
        position_margin: distance kept from each end of a joint's range [rad] ([m] on a slide).
        creep_speed: a joint past its margin trips when it moves further out faster than this
            [rad/s] (slower is the joint settling on its end stop).
        velocity_fraction: the share of the robot's joint velocity limits a joint may reach.
        flange_speed_max: the flange's largest speed along the task's translation axes [m/s].
        non_finite_ticks: ticks in a row with a non-finite torque that latch a stop.
        stop_damping: α of the stop law τ = g − α M q̇ [1/s] (:func:`stop_torque`).
        k_max_translation: stiffness bound of a translation axis [N/m].
        k_max_rotation: stiffness bound of an orientation axis [Nm/rad].
        d_max_translation: damping bound of a translation axis [N s/m].
        d_max_rotation: damping bound of an orientation axis [Nm s/rad].
        stability_margin: the sampled modal oscillator keeps its roots' real parts at or above
            −(1 − margin) (:func:`.sampled_oscillator.sampled_cap`); 0 < margin < 1.
    """

    position_margin: float = 0.1
    creep_speed: float = 0.05
    velocity_fraction: float = 0.9
    flange_speed_max: float = 1.5
    non_finite_ticks: int = 3
    stop_damping: float = 20.0
    k_max_translation: float = 5000.0
    k_max_rotation: float = 500.0
    d_max_translation: float = 1500.0
    d_max_rotation: float = 50.0
    stability_margin: float = 0.1


# -- plans ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlanLimits:
    """What a received plan must be for the loop's settings.

    Attributes:
        N: the horizon's steps.
        dt: its step Δt = T/N [s].
        bounds: the optimiser's bounds (:class:`.ocp.OcpBounds`).
        loop_dt: the loop's period h [s].
        margin: the sampled oscillator's margin (:func:`.sampled_oscillator.sampled_cap`).
    """

    N: int
    dt: float
    bounds: OcpBounds
    loop_dt: float
    margin: float

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> PlanLimits:
        mpc = scenario.mpc
        return cls(N=mpc.N, dt=mpc.T / mpc.N, bounds=mpc.bounds, loop_dt=scenario.robot.dt,
                   margin=scenario.safety.stability_margin)

    def check_plan(self, N: int, dt: float, v: np.ndarray, xi: np.ndarray) -> None:
        """Raise unless a plan (v, ξ each (N, m), step ``dt`` [s]) has this horizon, ξ in its
        box and every element stable at the loop's rate.

        Raises:
            ProtocolError: ``horizon``, ``dt``, ``xi_bounds`` or ``unstable``.
        """
        if N != self.N:
            raise ProtocolError("horizon", f"N = {N}, the loop's horizon has {self.N} steps")
        if not abs(dt - self.dt) <= DT_SLACK * self.dt:
            raise ProtocolError("dt", f"Δt = {dt} s, the loop's is T/N = {self.dt} s")
        b = self.bounds
        if not ((xi >= b.xi_min - XI_SLACK) & (xi <= b.xi_max + XI_SLACK)).all():
            raise ProtocolError("xi_bounds", f"ξ outside [{b.xi_min}, {b.xi_max}]: "
                                             f"{xi.min()} … {xi.max()}")
        cap = sampled_cap(xi, self.loop_dt, self.margin)
        if not (v <= cap * (1.0 + V_SLACK)).all():
            worst = np.unravel_index(np.argmax(v / cap), v.shape)
            raise ProtocolError("unstable", f"v = {v[worst]:.4g} 1/s² at step {worst[0]}, "
                                            f"slot {worst[1]}: over {cap[worst]:.4g}, the "
                                            f"loop's sampled stability cap at ξ = "
                                            f"{xi[worst]:.3g}")

    def check_box(self, v: np.ndarray, v_ref: np.ndarray) -> None:
        """Raise unless every v (N, m) is in the OCP's box of ``v_ref`` (N, m): the reference
        eigenvalues v_ref,i the optimiser bounded (:func:`.horizon.reference_modes` of Λ(t_j) and
        K_ref(t_j + iΔt), i = 0..N−1).

        Raises:
            ProtocolError: ``v_bounds``.
        """
        lower, upper = self.bounds.v_box(v_ref)
        if not ((v >= lower * (1.0 - V_SLACK)) & (v <= upper * (1.0 + V_SLACK))).all():
            worst = np.unravel_index(np.argmax(np.maximum(v / upper, lower / v)), v.shape)
            raise ProtocolError("v_bounds", f"v = {v[worst]:.4g} 1/s² at step {worst[0]}, "
                                            f"slot {worst[1]}: outside [{lower[worst]:.4g}, "
                                            f"{upper[worst]:.4g}]")


# -- gains ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class GainLimits:
    """K_d ≼ diag(K_max) and D_d ≼ diag(D_max), K_max and D_max per task axis.

    Checked without an eigen-decomposition: with S = diag(K_max)^(−1/2), λ_max(S K_d S) is at
    most the largest row sum of |S K_d S| (Gershgorin), so that sum ≤ 1 suffices (and is
    exact for a diagonal K_d); likewise for D_d. K_d ≽ 0 and D_d ≽ 0 hold by construction
    (v > 0 and ξ ≥ ξ_min ≥ 0, checked with the plan).

    Attributes:
        k_scale: 1/√K_max per task axis (m,) [√(m/N), √(rad/Nm)].
        d_scale: 1/√D_max per task axis (m,).
    """

    k_scale: np.ndarray
    d_scale: np.ndarray

    @classmethod
    def for_task(cls, task: TaskSpace, settings: SafetySettings) -> GainLimits:
        rotations = 3 if task.orientation else 0
        translations = len(task.translation_axes)
        K = np.array([settings.k_max_translation] * translations +
                     [settings.k_max_rotation] * rotations)
        D = np.array([settings.d_max_translation] * translations +
                     [settings.d_max_rotation] * rotations)
        return cls(k_scale=1.0 / np.sqrt(K), d_scale=1.0 / np.sqrt(D))

    @staticmethod
    def _load(A: np.ndarray, scale: np.ndarray) -> float:
        """The largest row sum of |S A S|, S = diag(scale)."""
        return float(((np.abs(A) @ scale) * scale).max())

    def exceeded(self, K: np.ndarray, D: np.ndarray) -> str:
        """``"k_max"`` or ``"d_max"`` where a bound is not shown to hold, else ``""``."""
        return self.judge(self._load(K, self.k_scale), self._load(D, self.d_scale))

    @staticmethod
    def judge(k_load: float, d_load: float) -> str:
        """:meth:`exceeded` from the loads of K and D (the tick kernel computes them with the
        gains, :meth:`.tick.TickKernel.bounded_gains`)."""
        if not k_load <= 1.0:
            return "k_max"
        if not d_load <= 1.0:
            return "d_max"
        return ""


# -- reflexes and the stop ------------------------------------------------------------------
@dataclass(frozen=True)
class Reflexes:
    """The per-tick limits on the measured state.

    Attributes:
        q_low, q_high: joint positions allowed (n,) [rad] ([m] on a slide).
        qd_max: joint speeds allowed (n,) [rad/s] ([m/s] on a slide).
        creep: outward speed allowed past the margin [rad/s].
        speed_max: the flange's speed allowed along the task's translation axes [m/s].
        axes: the task's translation axes (0 = x, 1 = y, 2 = z), the first rows of x̃.
    """

    q_low: np.ndarray
    q_high: np.ndarray
    qd_max: np.ndarray
    creep: float
    speed_max: float
    axes: tuple[int, ...]

    def __post_init__(self):
        # the tick compares a few numbers: Python floats cost less than numpy calls on them
        limits = tuple(zip(self.q_low.tolist(), self.q_high.tolist(), self.qd_max.tolist(),
                           strict=True))
        object.__setattr__(self, "_limits", limits)

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> Reflexes:
        robot, s = scenario.robot, scenario.safety
        return cls(q_low=robot.q_min + s.position_margin, q_high=robot.q_max - s.position_margin,
                   qd_max=s.velocity_fraction * robot.qd_max, creep=s.creep_speed,
                   speed_max=s.flange_speed_max, axes=tuple(scenario.task.translation_axes))

    def check(self, q: np.ndarray, qd: np.ndarray, xd_err: np.ndarray,
              ref_velocity: np.ndarray) -> tuple[str, str]:
        """(kind, detail) of the first limit the state is past, or ("", "").

        A joint past its margin trips only while it moves further out (faster than
        ``creep``): after ``vicmpc recover`` the controller may bring it back. The flange's
        velocity along the task's translation axes is x̃̇ + ẋ_ref there.

        Args:
            q: joint positions [rad] (n,).
            qd: joint velocities [rad/s] (n,).
            xd_err: the task error's rate x̃̇ (m,), translations first [m/s].
            ref_velocity: the reference's velocity ẋ_ref, world frame (3,) [m/s].
        """
        creep = self.creep
        for j, (x, xd, (low, high, fastest)) in enumerate(zip(q.tolist(), qd.tolist(),
                                                                self._limits, strict=True)):
            if (x < low and xd < -creep) or (x > high and xd > creep):
                return "joint_position", (f"joint {j + 1} at {x:.4f} rad moving out, allowed "
                                          f"[{low:.4f}, {high:.4f}]")
            if not -fastest <= xd <= fastest:
                return "joint_velocity", (f"joint {j + 1} at {xd:.3f} rad/s, allowed "
                                          f"{fastest:.3f}")
        rate, reference = xd_err.tolist(), ref_velocity.tolist()
        speed2 = 0.0
        for row, axis in enumerate(self.axes):
            speed2 += (rate[row] + reference[axis]) ** 2
        if speed2 > self.speed_max * self.speed_max:
            return "flange_speed", (f"{speed2 ** 0.5:.3f} m/s, allowed {self.speed_max:.3f}")
        return "", ""


def stop_torque(gravity: np.ndarray, M: np.ndarray, qd: np.ndarray, rate: float) -> np.ndarray:
    """The safety stop's command τ = g(q) − α M(q) q̇ [Nm] (n,): gravity and joint-space
    damping D_j = α M(q), no stiffness.

    With it M q̈ + C q̇ = −α M q̇, and as Ṁ − 2C is skew-symmetric the kinetic energy
    ½ q̇ᵀ M q̇ falls as e^(−2αt): every joint's speed decays at the one rate α [1/s] whatever
    its inertia (sampled: q̇_{k+1} ≈ (1 − αh) q̇_k, stable for αh < 2).
    """
    return gravity - rate * (M @ qd)


class SafetyStop:
    """The latch: the first reason to stop is kept until :meth:`clear` (``vicmpc recover``).

    Attributes:
        reason: ``"<kind>: <detail>"`` while latched, else ``""`` (kind in :data:`REFLEXES`).
        kind: the reason's index in :data:`REFLEXES` (0: not latched).
        t: the loop time it latched at [s], or None.
        counts: stops latched so far, by kind.
        errors: errors inside stopped periods, by type (such a period sends nothing).
    """

    def __init__(self, non_finite_ticks: int):
        self.non_finite_ticks = non_finite_ticks
        self.reason, self.kind, self.t = "", 0, None
        self.counts: collections.Counter = collections.Counter()
        self.errors: collections.Counter = collections.Counter()
        self._run = 0

    def latch(self, kind: str, detail: str, t: float) -> bool:
        """Latch a stop of ``kind`` at loop time t [s]; False if one is latched already."""
        if self.kind:
            return False
        self.reason, self.kind, self.t = f"{kind}: {detail}"[:256], REFLEXES.index(kind), t
        self.counts[kind] += 1
        return True

    def torque(self, finite: bool) -> int:
        """Note whether this tick's computed torque was finite; returns the ticks in a row it
        was not once they reach ``non_finite_ticks`` (a stop to latch), else 0."""
        self._run = 0 if finite else self._run + 1
        return self._run if self._run >= self.non_finite_ticks else 0

    def clear(self) -> str:
        """Unlatch; returns the reason that was latched ("" if none)."""
        was = self.reason
        self.reason, self.kind, self.t, self._run = "", 0, None, 0
        return was


def reflex_index(reason: str) -> int:
    """The :data:`REFLEXES` index of a ``state`` sample's ``safety`` text (0 for none, that of
    ``error`` for a kind this build does not know)."""
    if not reason:
        return 0
    kind = reason.split(":", 1)[0]
    return REFLEXES.index(kind if kind in REFLEXES else "error")
