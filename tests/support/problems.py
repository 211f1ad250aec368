"""OCP problems the solver tests share."""

import numpy as np

from vicmpc.common.ocp import OcpBounds, OcpProblem


def fr3_like_problem(rng, N=26, F=None):
    """Λ with an FR3-like spread (a light tool axis) and scenario B's K_ref."""
    A = np.eye(6) + 0.2 * rng.normal(size=(6, 6))
    Lambda = A @ np.diag([4.0, 3.0, 2.5, 0.05, 0.04, 0.0035]) @ A.T
    t = np.arange(N + 1) / N
    K_ref = np.array([np.diag([100 + 75 * np.sin(2 * s), 200, 200, 50, 50, 50]) for s in t])
    return OcpProblem(
        Lambda=Lambda,
        z0=np.r_[0.01 * rng.normal(size=6), 0.1 * rng.normal(size=6)],
        F_ext=np.zeros(6) if F is None else F,
        K_ref=K_ref, T=1.0, w=[0.01, 0.1, 0.1, 1, 1, 1], eta=1400.0,
        xi_ref=np.sqrt(0.5), eps=1e-3 * np.ones(12),
    )


def scenario_a_problem():
    N, T = 100, 10.0
    t = np.arange(N + 1) * T / N
    return OcpProblem(
        Lambda=[[10.0]], z0=[4.0, 8.0], F_ext=[0.0], K_ref=(12 + 10 * np.sin(t)).reshape(-1, 1, 1),
        T=T, w=[1.0], eta=20.0, xi_ref=0.5 / np.sqrt(120.0), eps=[1e-3, 1e-3],
    )


def infeasible_box_problem(rng):
    """Gains pinned near the references cannot bring a large error into the box in 50 ms."""
    problem = fr3_like_problem(rng)
    pinned = OcpBounds(v_min_ratio=0.99, v_max_ratio=1.01, xi_min=0.70, xi_max=0.71)
    return OcpProblem(**{**problem.__dict__, "T": 0.05, "bounds": pinned,
                         "z0": np.r_[0.2 * np.ones(6), np.zeros(6)]})
