"""Figures of merit computed from a trace (pure functions; see :mod:`.trace` for the arrays)."""

from __future__ import annotations

from typing import Any

import numpy as np


def _window(trace: dict, t_from: float, t_to: float | None = None) -> np.ndarray:
    t = trace["t"]
    t_to = t[-1] if t_to is None else t_to
    return (t >= t_from - 1e-9) & (t <= t_to + 1e-9)


def _translation_count(m: int) -> int:
    return 3 if m == 6 else m


def error_summary(trace: dict, t_from: float, t_to: float | None = None) -> dict[str, float]:
    """RMS and max of the position error norm ‖x̃_p‖ [m] (and rotation [rad]) in a window."""
    sel = _window(trace, t_from, t_to)
    x = trace["x_err"][sel]
    if len(x) == 0:
        return {}
    k = _translation_count(x.shape[1])
    pos = np.linalg.norm(x[:, :k], axis=1)
    out = {"position_rms": float(np.sqrt(np.mean(pos**2))), "position_max": float(pos.max())}
    if x.shape[1] > k:
        rot = np.linalg.norm(x[:, k:], axis=1)
        out |= {"rotation_rms": float(np.sqrt(np.mean(rot**2))), "rotation_max": float(rot.max())}
    return out


def envelope(trace: dict, window: float) -> list[float]:
    """max ‖x̃_p‖ over consecutive windows of ``window`` seconds (the error envelope)."""
    t = trace["t"]
    out = []
    start = t[0]
    while start < t[-1] - 1e-9:
        sel = (t >= start) & (t < start + window)
        k = _translation_count(trace["x_err"].shape[1])
        out.append(float(np.linalg.norm(trace["x_err"][sel, :k], axis=1).max()))
        start += window
    return out


def stiffness_deviation(trace: dict, t_from: float, t_to: float | None = None) -> dict[str, float]:
    """|K_d,ii − K_ref,ii| / K_ref,ii (mean, max, per axis) and the largest off-diagonal
    entry of K_d relative to its largest diagonal entry, in a window."""
    sel = _window(trace, t_from, t_to)
    K, K_ref = trace["K_d"][sel], trace["K_ref"][sel]
    if len(K) == 0:
        return {}
    diag, diag_ref = np.diagonal(K, axis1=1, axis2=2), np.diagonal(K_ref, axis1=1, axis2=2)
    rel = np.abs(diag - diag_ref) / diag_ref
    m = K.shape[1]
    off = np.abs(K * (1.0 - np.eye(m)))
    off_ratio = off.max(axis=(1, 2)) / np.abs(diag).max(axis=1)
    return {
        "rel_diag_mean": float(rel.mean()),
        "rel_diag_max": float(rel.max()),
        "rel_diag_mean_per_axis": rel.mean(axis=0).tolist(),
        "rel_diag_max_per_axis": rel.max(axis=0).tolist(),
        "offdiag_over_diag_max": float(off_ratio.max()),
    }


def torque_summary(trace: dict, tau_max: np.ndarray, rate_max: float, dt: float) -> dict:
    """Peak |τ| and |τ̇| relative to the limits (≤ 1 means within)."""
    tau = trace["tau"]
    peak = np.abs(tau).max(axis=0)
    rate = np.abs(np.diff(tau, axis=0)).max(axis=0) / dt if len(tau) > 1 else np.zeros_like(peak)
    tau_max = np.asarray(tau_max, dtype=float)
    return {
        "tau_peak": peak.tolist(),
        "tau_peak_over_limit": float(np.max(peak / tau_max)),
        "tau_rate_peak": float(rate.max()),
        "tau_rate_peak_over_limit": float(rate.max() / rate_max) if np.isfinite(rate_max) else 0.0,
    }


def solve_summary(trace: dict) -> dict[str, Any]:
    """Solve-time percentiles in [ms] and the found fraction."""
    wall = np.asarray(trace.get("solve_wall_s", []), dtype=float)
    if wall.size == 0:
        return {"solves": 0}
    ms = 1000.0 * wall
    found = np.asarray(trace["solve_found"], dtype=bool)
    return {
        "solves": int(wall.size),
        "found_fraction": float(found.mean()),
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "max_ms": float(ms.max()),
        "iterations_median": float(np.median(trace["solve_iterations"]))
        if "solve_iterations" in trace else None,
    }


def push_summary(trace: dict, pushes: list[dict], settle: float = 4.0) -> list[dict]:
    """Per held push: displacement along each pushed task axis against K_ref⁻¹F̂ and K_ref⁻¹F.

    The window runs from ``settle`` seconds after the push starts to its end. Pushed axes are
    the task coordinates where the true task wrench is non-negligible.
    """
    out = []
    for push in pushes:
        sel = _window(trace, push["start"] + settle, push["start"] + push["duration"] - 1e-3)
        if not np.any(sel):
            continue
        F, F_hat = trace["F_ext"][sel], trace["F_ext_hat"][sel]
        K_ref, x = trace["K_ref"][sel], trace["x_err"][sel]
        expected_true = np.linalg.solve(K_ref, F[..., None])[..., 0].mean(axis=0)
        expected_hat = np.linalg.solve(K_ref, F_hat[..., None])[..., 0].mean(axis=0)
        displacement = x.mean(axis=0)
        F_mean, F_hat_mean = F.mean(axis=0), F_hat.mean(axis=0)
        axes = np.flatnonzero(np.abs(F_mean) > 1e-3 * np.abs(F_mean).max())
        rows = []
        for a in axes:
            rows.append({
                "axis": int(a),
                "F": float(F_mean[a]),
                "F_hat": float(F_hat_mean[a]),
                "F_hat_over_F": float(F_hat_mean[a] / F_mean[a]),
                "displacement": float(displacement[a]),
                "expected_from_F": float(expected_true[a]),
                "expected_from_F_hat": float(expected_hat[a]),
                "displacement_over_expected_F": float(displacement[a] / expected_true[a]),
                "displacement_over_expected_F_hat": float(displacement[a] / expected_hat[a]),
            })
        out.append({"start": push["start"], "duration": push["duration"], "axes": rows})
    return out


def passivity_summary(trace: dict) -> dict[str, float]:
    """The passivity monitor's totals over a run [J] (:mod:`.passivity`): the headline
    ``energy_injected_by_stiffness_variation`` (Σ of the positive steps ½ x̃ᵀΔK_d x̃), the
    net stiffness term, switches, damping, port, the storage's change and what the balance
    V(T) − V(0) = stiffness + port − dissipated leaves over (``balance_residual``)."""
    if "storage" not in trace or len(trace["t"]) == 0:
        return {}
    last = {k: float(trace[k][-1]) for k in (
        "stiffness_energy_injected", "stiffness_energy", "switch_energy", "dissipated_energy",
        "port_energy")}
    change = float(trace["storage"][-1] - trace["storage"][0])
    explained = last["stiffness_energy"] + last["port_energy"] - last["dissipated_energy"]
    return {
        "energy_injected_by_stiffness_variation": last["stiffness_energy_injected"],
        "net_stiffness_energy": last["stiffness_energy"],
        "switch_energy": last["switch_energy"],
        "dissipated_energy": last["dissipated_energy"],
        "port_energy": last["port_energy"],
        "storage_change": change,
        "balance_residual": change - explained,
    }


def stiffness_tracking(trace: dict, t_from: float = 0.0) -> float:
    """mean over ticks of ‖K_d − K_ref‖_F / ‖K_ref‖_F from ``t_from`` [s] (0 = follows K_ref)."""
    sel = _window(trace, t_from)
    K, K_ref = trace["K_d"][sel], trace["K_ref"][sel]
    if len(K) == 0:
        return float("nan")
    return float(np.mean(np.linalg.norm(K - K_ref, axis=(1, 2))
                         / np.linalg.norm(K_ref, axis=(1, 2))))


def summarise(trace: dict, info: dict) -> dict[str, Any]:
    """The metrics.json of a run: generic figures plus the scenario's own windows."""
    t_end = float(trace["t"][-1]) if len(trace["t"]) else 0.0
    out: dict[str, Any] = {
        "scenario": info.get("scenario"),
        "strategy": info.get("strategy"),
        "t_end": t_end,
        "terminated": info.get("terminated"),
        "friction": info.get("friction"),
        "guard": info.get("guard"),
        "error_last_5s": error_summary(trace, max(0.0, t_end - 5.0)),
        "error_last_20s": error_summary(trace, max(0.0, t_end - 20.0)),
        "torque": torque_summary(trace, info["tau_max"], info["tau_rate_max"], info["dt"]),
        "solve": solve_summary(trace),
        "passivity": passivity_summary(trace),
    }
    scenario = info.get("scenario")
    if scenario == "paper-1dof":
        out["envelope_per_10s"] = envelope(trace, 10.0)
        out["stiffness_40_60s"] = stiffness_deviation(trace, 40.0, 60.0)
    elif scenario == "paper-fr3":
        out["stiffness_5s_on"] = stiffness_deviation(trace, 5.0)
        out["envelope_per_5s"] = envelope(trace, 5.0)
    elif scenario == "paper-fr3-contact":
        out["stiffness_1s_on"] = stiffness_deviation(trace, 1.0)
        out["pushes"] = push_summary(trace, info.get("pushes", []))
    return out
