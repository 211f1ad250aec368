"""Payloads as the services send them."""

import numpy as np

from vicmpc.common import protocol as P


def state_payload(seq: int, m: int = 6, n: int = 7, rng: np.random.Generator | None = None,
                  **fields) -> bytes:
    """A ``state`` sample as the loop sends one (random values of the right kinds; ``fields``
    override or, given None, drop the passivity terms or the optional arrays)."""
    rng = rng or np.random.default_rng(seq)
    a = rng.normal(size=(m, m))
    body = dict(m=m, n=n, q=rng.normal(size=n), qd=rng.normal(size=n),
                x_err=rng.normal(size=m), xd_err=rng.normal(size=m),
                Lambda=a @ a.T + m * np.eye(m), F_ext_hat=rng.normal(size=m),
                K_d=np.diag(rng.uniform(100, 900, m)), D_d=np.diag(rng.uniform(10, 50, m)),
                K_ref=np.diag(rng.uniform(100, 900, m)), H=np.eye(m),
                v=rng.uniform(1, 2, m), xi=np.full(m, np.nan), v_ref=rng.uniform(1, 2, m),
                tau=rng.normal(size=n), ee_position=rng.normal(size=3), gain_source="plan",
                watchdog="plan", strategy="mpc", solve=False, kref_count=1, plant="mujoco",
                fault="", kref_version=1, safety="", F_ext=rng.normal(size=m),
                wrench=rng.normal(size=6), storage=float(rng.uniform()),
                dissipation_power=float(rng.uniform()), port_power=float(rng.normal()),
                stiffness_power=0.0, dissipated_energy=1.0, port_energy=0.5,
                stiffness_energy=0.1, stiffness_energy_injected=0.2, switch_energy=0.0)
    body.update(fields)
    body = {k: v for k, v in body.items() if v is not None}
    return P.encode("state", seq=seq, t=1e-3 * seq, sender="loop-1", **body)
