"""Whether what the loop applied (its state samples read back) stayed within its bounds."""

import numpy as np

from vicmpc.common.scenarios import Scenario


def limit_violations(a: dict[str, np.ndarray], scenario: Scenario) -> dict[str, int]:
    """Samples of :meth:`StateWatch.arrays` where what the loop applied left its bounds.

    - ``v``: a plan's v above the OCP's absolute v_max, or outside [v_min, v_max]·v_ref
      (allowing the drift of v_ref(t) within a plan, at most :data:`V_REF_DRIFT`) where the
      loop's K_ref did not jump within the horizon T before (a plan solved before a schedule
      took over is for the K_ref it was solved for; ``v_after_jump`` counts those samples);
      ``xi``: ξ outside [ξ_min, ξ_max];
    - ``K_d``, ``D_d``: not positive semi-definite, or not ≼ diag(K_max) (diag(D_max)), the
      loop's absolute bounds per task axis (eigenvalues of S K_d S, S = diag(K_max)^(−1/2));
    - ``tau``: |τ| above τ_max, ``tau_rate``: a step between consecutive samples of one loop
      above τ̇_max·Δt per tick.
    """
    b, robot = scenario.mpc.bounds, scenario.robot
    plan = a["source"] == "plan"
    steady = plan & ~_after_jump(a, scenario.mpc.T)
    v, ratio = a["v"][plan], a["v"][steady] / a["v_ref"][steady]
    xi = a["xi"][~np.isnan(a["xi"]).any(axis=1)]
    K_max, D_max = absolute_gain_bounds(scenario)
    tau = np.abs(a["tau"]) > robot.tau_max * (1 + 1e-9)
    same = (np.diff(a["seq"]) > 0) & (a["sender"][1:] == a["sender"][:-1])
    step = np.abs(np.diff(a["tau"], axis=0))[same]
    allowed = (robot.tau_rate_max * robot.dt * np.diff(a["seq"])[same])[:, None]
    return {
        "v": int((v > b.v_max * (1 + 1e-6)).any(axis=1).sum()
                 + ((ratio < b.v_min_ratio / V_REF_DRIFT)
                    | (ratio > b.v_max_ratio * V_REF_DRIFT)).any(axis=1).sum()),
        "v_after_jump": int((plan & ~steady).sum()),
        "xi": int(((xi < b.xi_min - 1e-6) | (xi > b.xi_max + 1e-6)).any(axis=1).sum()),
        "K_d": _outside(a["K_d"], K_max),
        "D_d": _outside(a["D_d"], D_max),
        "tau": int(tau.any(axis=1).sum()),
        "tau_rate": int((step > allowed * (1 + 1e-6) + 1e-9).any(axis=1).sum()),
    }


def _after_jump(a: dict[str, np.ndarray], T: float) -> np.ndarray:
    """Samples within T [s] after the loop's K_ref jumped (a diagonal entry changed by more
    than :data:`V_REF_DRIFT` from one sample to the next: a schedule taking over)."""
    diag = np.log(np.abs(np.diagonal(a["K_ref"], axis1=1, axis2=2)) + 1e-300)
    jumped = np.zeros(len(diag), dtype=bool)
    jumped[1:] = (np.abs(np.diff(diag, axis=0)) > np.log(V_REF_DRIFT)).any(axis=1)
    jumped[1:] |= a["sender"][1:] != a["sender"][:-1]  # a restarted loop
    last = np.maximum.accumulate(np.where(jumped, np.arange(len(diag)), -1))
    since = np.where(last >= 0, a["t"] - a["t"][np.maximum(last, 0)], np.inf)
    return since <= T


def _outside(A: np.ndarray, bound: np.ndarray) -> int:
    """How many of the matrices A (k, m, m) are not within 0 ≼ A ≼ diag(bound)."""
    if not len(A):
        return 0
    s = 1.0 / np.sqrt(bound)
    eig = np.linalg.eigvalsh(A * s[:, None] * s[None, :])
    return int(((eig < -1e-9) | (eig > 1.0 + 1e-9)).any(axis=1).sum())


#: How far v_ref(t) may drift from the instant a plan was checked to a tick that follows it
#: (Λ(q) and K_ref(t) change within a plan's span; scenario C: about 10 %).
V_REF_DRIFT = 1.25


def absolute_gain_bounds(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """K_max and D_max per task axis (m,): the loop's absolute bounds (its safety settings)."""
    safety = getattr(scenario, "safety", None)
    if safety is None:
        raise AssertionError("the loop's absolute gain bounds (Scenario.safety) are not on this "
                             "branch yet: issue 10, the loop's last line")
    task = scenario.task
    rotations, translations = (3 if task.orientation else 0), len(task.translation_axes)
    K = [safety.k_max_translation] * translations + [safety.k_max_rotation] * rotations
    D = [safety.d_max_translation] * translations + [safety.d_max_rotation] * rotations
    return np.array(K), np.array(D)
