"""The trace format of a closed-loop run (``trace.npz``), shared by ``vicmpc sim`` and,
later, ``vicmpc record``. Arrays, SI units; T ticks, m task coordinates, n joints, S solves.

=================  ===========  ============================================================
key                shape        meaning
=================  ===========  ============================================================
t                  (T,)         loop time [s]
x_err, xd_err      (T, m)       task error x̃ [m, rad] and its rate x̃̇ [m/s, rad/s]
K_d, D_d           (T, m, m)    applied stiffness and damping (eq. 14 or the strategy's)
K_ref              (T, m, m)    reference stiffness K_ref(t)
tau                (T, n)       commanded joint torque after the guards [Nm]
q, qd              (T, n)       joint positions [rad] and velocities [rad/s]
F_ext              (T, m)       true applied wrench in task coordinates (emulator oracle)
F_ext_hat          (T, m)       momentum-observer estimate in task coordinates
wrench             (T, 6)       true applied wrench [f; τ] at the end-effector, world frame
v, xi              (T, m)       applied transformed eigenvalues / damping ratios per slot
                                (NaN where the strategy does not use them)
v_ref              (T, m)       reference transformed eigenvalues per slot
ee_position        (T, 3)       end-effector position, world frame [m]
gain_source        (T,)         index into SOURCES: initial, constant, reference, plan, hold,
                                safety, filtered, tank, condition
storage            (T,)         V = ½ x̃̇ᵀΛx̃̇ + ½ x̃ᵀK_d x̃ [J] (:mod:`.passivity`)
dissipation_power  (T,)         x̃̇ᵀD_d x̃̇ [W]
port_power         (T,)         x̃̇ᵀF̂_ext [W]
stiffness_power    (T,)         ½ x̃ᵀK̇_d x̃ [W], K̇_d the change of K_d at the tick over Δt
dissipated_energy  (T,)         ∫ x̃̇ᵀD_d x̃̇ dt since the start, D_d x̃̇ held over each period [J]
port_energy        (T,)         ∫ x̃̇ᵀF̂_ext dt since the start, F̂_ext held over each period [J]
stiffness_energy   (T,)         Σ ½ x̃ᵀΔK_d x̃ since the start, net [J]
stiffness_energy_injected (T,)  the same, positive steps only [J]
switch_energy      (T,)         the same, at strategy switches only [J]
safety             (T,)         index into safety.REFLEXES of a latched safety stop (0: none)
solve_t            (S,)         sample time t_j of each MPC solve [s]
solve_wall_s       (S,)         its wall time [s]
solve_found        (S,)         whether it was found (converged and terminal box met)
solve_cost         (S,)         cost of eq. 12
solve_iterations   (S,)         solver iterations
solve_status       (S,)         solver status strings
=================  ===========  ============================================================

Orientation coordinates (the last three of m = 6) are the rotation log of R_refᵀR, so their
stiffness is in [Nm/rad] and their wrench part in [Nm] (see :mod:`.dynamics`).
"""

from __future__ import annotations

import numpy as np

from .loopcore import SOURCES, LoopCore, TickResult
from .passivity import PASSIVITY_FIELDS
from .plant import PlantState

REQUIRED = (
    "t", "x_err", "xd_err", "K_d", "D_d", "K_ref", "tau", "q", "F_ext", "F_ext_hat",
    "solve_t", "solve_wall_s", "solve_found",
)


def check_trace(trace: dict[str, np.ndarray]) -> None:
    """Raise ValueError if a trace lacks a required array or its lengths disagree."""
    missing = [k for k in REQUIRED if k not in trace]
    if missing:
        raise ValueError(f"trace is missing {missing}")
    ticks = len(trace["t"])
    for key in REQUIRED[:10]:
        if len(trace[key]) != ticks:
            raise ValueError(f"trace array {key} has {len(trace[key])} rows for {ticks} ticks")


#: Per-tick arrays of a trace, in the order the loop produces them.
TICK_FIELDS = (
    "t", "x_err", "xd_err", "K_d", "D_d", "K_ref", "tau", "q", "qd", "F_ext", "F_ext_hat",
    "wrench", "v", "xi", "v_ref", "ee_position", "gain_source", "safety", *PASSIVITY_FIELDS,
)
#: Per-tick arrays of small integer codes (the rest are float).
_CODES = ("gain_source", "safety")
#: Per-solve arrays of a trace.
SOLVE_FIELDS = (
    "solve_t", "solve_wall_s", "solve_found", "solve_cost", "solve_iterations", "solve_status",
)


class TraceBuilder:
    """Collects ticks and solves, in-process or from state and gains samples."""

    def __init__(self):
        self.ticks: dict[str, list] = {k: [] for k in TICK_FIELDS}
        self.solves: dict[str, list] = {k: [] for k in SOLVE_FIELDS}

    def __len__(self) -> int:
        return len(self.ticks["t"])

    def add_tick(self, fields: dict) -> None:
        """Append one tick; ``fields`` holds every name of :data:`TICK_FIELDS`."""
        for name in TICK_FIELDS:
            self.ticks[name].append(fields[name])

    def add_solve(self, t0: float, wall_s: float, found: bool, cost: float, iterations: int,
                  status: str) -> None:
        for name, value in zip(SOLVE_FIELDS, (t0, wall_s, found, cost, iterations, status),
                               strict=True):
            self.solves[name].append(value)

    def arrays(self) -> dict[str, np.ndarray]:
        """The trace as arrays (see the module docstring)."""
        out = {}
        for name, values in self.ticks.items():
            out[name] = np.asarray(values, dtype=np.int8 if name in _CODES else float)
        for name, values in self.solves.items():
            out[name] = np.asarray(values, dtype=str if name == "solve_status" else None)
        if not self.solves["solve_t"]:
            out["solve_t"] = np.zeros(0)
            out["solve_wall_s"] = np.zeros(0)
            out["solve_found"] = np.zeros(0, dtype=bool)
            out["solve_cost"] = np.zeros(0)
            out["solve_iterations"] = np.zeros(0, dtype=int)
        return out


def tick_fields(core: LoopCore, plant: PlantState, tick: TickResult, wrench: np.ndarray) -> dict:
    """One tick's trace fields (:data:`TICK_FIELDS`), as the in-process
    simulator records them and the loop service publishes them in its state samples."""
    task = core.state
    F_ext = core.external_wrench(wrench)
    return {
        "t": plant.t, "x_err": task.x_err, "xd_err": task.xd_err, "K_d": tick.gains.K,
        "D_d": tick.gains.D, "K_ref": tick.K_ref, "tau": tick.tau, "q": plant.q, "qd": plant.qd,
        "F_ext": F_ext, "F_ext_hat": tick.F_ext_hat, "wrench": wrench, "v": tick.gains.v,
        "xi": tick.gains.xi, "v_ref": tick.v_ref, "ee_position": task.position,
        "gain_source": SOURCES.index(tick.gains.source), **core.monitor.fields(),
        "safety": 0,  # no safety stop (the loop service's own ticks say otherwise)
    }
