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
gain_source        (T,)         index into SOURCES: initial, constant, reference, plan, hold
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
