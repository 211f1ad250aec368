"""Figures of a run, like the paper's: error norm, K_d diagonal vs K_ref, v* − v_ref, torques,
and (when a wrench was applied) F_ext against its estimate. PNG files, no display needed."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _names(m: int, info: dict) -> list[str]:
    return info.get("axis_names") or [f"x{k}" for k in range(m)]


def write_figures(trace: dict, info: dict, out_dir: Path) -> list[Path]:
    """Write the run's figures into ``out_dir``; returns the files written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t = trace["t"]
    m = trace["x_err"].shape[1]
    names = _names(m, info)
    k = 3 if m == 6 else m
    title = f"{info.get('scenario')} — {info.get('strategy')}"
    written = []

    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    unit, scale = ("mm", 1e3) if m == 6 else ("", 1.0)
    for a in range(k):
        axes[0].plot(t, scale * trace["x_err"][:, a], label=names[a])
    axes[0].set_ylabel(f"x̃ position [{unit}]" if unit else "x̃")
    axes[0].legend(loc="upper right", ncol=k)
    axes[1].semilogy(t, np.maximum(np.linalg.norm(trace["x_err"][:, :k], axis=1), 1e-12),
                     label="‖position‖ [m]" if m == 6 else "|x̃|")
    if m > k:
        axes[1].semilogy(t, np.maximum(np.linalg.norm(trace["x_err"][:, k:], axis=1), 1e-12),
                         label="‖orientation‖ [rad]")
    axes[1].legend(loc="upper right")
    axes[1].set_xlabel("t [s]")
    axes[0].set_title(title + ": error")
    written.append(_save(fig, out_dir / "error.png"))

    fig, axes = plt.subplots(m, 1, figsize=(8, 1.6 * m + 1), sharex=True, squeeze=False)
    for a in range(m):
        axes[a, 0].plot(t, trace["K_ref"][:, a, a], "--", label="K_ref")
        axes[a, 0].plot(t, trace["K_d"][:, a, a], label="K_d")
        axes[a, 0].set_ylabel(f"K[{names[a]}]")
    axes[0, 0].legend(loc="upper right")
    axes[0, 0].set_title(title + ": stiffness diagonal")
    axes[-1, 0].set_xlabel("t [s]")
    written.append(_save(fig, out_dir / "stiffness.png"))

    if np.any(np.isfinite(trace["v"])):
        fig, ax = plt.subplots(figsize=(8, 3.5))
        for a in range(m):
            rel = (trace["v"][:, a] - trace["v_ref"][:, a]) / trace["v_ref"][:, a]
            ax.plot(t, 100.0 * rel, label=f"slot {names[a]}")
        ax.set_ylabel("(v* − v_ref) / v_ref [%]")
        ax.set_xlabel("t [s]")
        ax.legend(loc="upper right", ncol=min(m, 6), fontsize=8)
        ax.set_title(title + ": transformed eigenvalues")
        written.append(_save(fig, out_dir / "eigenvalues.png"))

    fig, ax = plt.subplots(figsize=(8, 3.5))
    for j in range(trace["tau"].shape[1]):
        ax.plot(t, trace["tau"][:, j], label=f"τ{j + 1}")
    ax.set_ylabel("τ_c [Nm]")
    ax.set_xlabel("t [s]")
    ax.legend(loc="upper right", ncol=7, fontsize=8)
    ax.set_title(title + ": joint torques")
    written.append(_save(fig, out_dir / "torques.png"))

    if np.any(trace["F_ext"]):
        fig, axes = plt.subplots(m, 1, figsize=(8, 1.6 * m + 1), sharex=True, squeeze=False)
        for a in range(m):
            axes[a, 0].plot(t, trace["F_ext"][:, a], "--", label="applied")
            axes[a, 0].plot(t, trace["F_ext_hat"][:, a], label="estimate")
            axes[a, 0].set_ylabel(f"F[{names[a]}]")
        axes[0, 0].legend(loc="upper right")
        axes[0, 0].set_title(title + ": external wrench (task coordinates)")
        axes[-1, 0].set_xlabel("t [s]")
        written.append(_save(fig, out_dir / "wrench.png"))
    return written


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
