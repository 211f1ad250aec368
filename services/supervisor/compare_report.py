"""The reports of ``vicmpc compare``: ``report.json``, ``report.md`` (a table per scenario) and
a self-contained ``report.html`` (the tables and, per scenario, one figure embedded as a
base64 PNG: error norm, x stiffness against K_ref, energy injected by stiffness variation)."""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: The columns of the tables: row key, header, format.
COLUMNS = (
    ("strategy", "strategy", "{}"),
    ("rms_error", "RMS ‖x̃_p‖ [m]", "{:.3g}"),
    ("max_error", "max ‖x̃_p‖ [m]", "{:.3g}"),
    ("energy_injected_by_stiffness_variation", "injected by K̇ [J]", "{:.3g}"),
    ("max_torque", "max \\|τ\\| [Nm]", "{:.3g}"),
    ("max_torque_rate", "max \\|τ̇\\| [Nm/s]", "{:.3g}"),
    ("stiffness_tracking", "‖K_d − K_ref‖/‖K_ref‖", "{:.2%}"),
    ("tank_energy_left", "tank left [J]", "{:.3g}"),
    ("solve_p50_ms", "solve p50 [ms]", "{:.2f}"),
    ("solve_p90_ms", "solve p90 [ms]", "{:.2f}"),
    ("diverged", "diverged", "{}"),
)


def _cell(value, fmt: str) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return fmt.format(value)


def markdown_tables(rows: list[dict]) -> str:
    """One markdown table per scenario, in the order of the rows."""
    out = []
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        out += [f"### {scenario}", "",
                "| " + " | ".join(header for _, header, _ in COLUMNS) + " |",
                "|" + "---|" * len(COLUMNS)]
        for r in (r for r in rows if r["scenario"] == scenario):
            out.append("| " + " | ".join(_cell(r[k], f) for k, _, f in COLUMNS) + " |")
        out.append("")
    return "\n".join(out)


def _figure(scenario: str, strategies: list[str], out: Path) -> str:
    """The scenario's figure as base64 PNG."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for strategy in strategies:
        with np.load(out / scenario / strategy / "trace.npz") as data:
            t, x, K, K_ref = data["t"], data["x_err"], data["K_d"], data["K_ref"]
            injected = data["stiffness_energy_injected"]
        k = 3 if x.shape[1] == 6 else x.shape[1]
        axes[0].semilogy(t, np.maximum(np.linalg.norm(x[:, :k], axis=1), 1e-9), label=strategy)
        axes[1].plot(t, K[:, 0, 0], label=strategy)
        axes[2].plot(t, injected, label=strategy)
    axes[1].plot(t, K_ref[:, 0, 0], "k--", linewidth=0.8, label="K_ref")
    for ax, label in zip(axes, ("‖x̃_p‖ [m]", "K_d,xx [N/m]", "injected by K̇ [J]"),
                         strict=True):
        ax.set_xlabel("t [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.suptitle(scenario)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=80)
    plt.close(fig)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _html(rows: list[dict], keys: dict, out: Path) -> str:
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>vicmpc compare</title>",
             "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}</style></head><body>",
             "<h1>vicmpc compare</h1>"]
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        mine = [r for r in rows if r["scenario"] == scenario]
        parts.append(f"<h2>{html.escape(scenario)}</h2><table><tr>")
        parts += [f"<th>{html.escape(h.replace(chr(92), ''))}</th>" for _, h, _ in COLUMNS]
        parts.append("</tr>")
        for r in mine:
            cells = "".join(f"<td>{html.escape(_cell(r[k], f))}</td>" for k, _, f in COLUMNS)
            parts.append(f"<tr>{cells}</tr>")
        image = _figure(scenario, [r["strategy"] for r in mine], out)
        parts.append(f"</table><p><img alt='{html.escape(scenario)}' "
                     f"src='data:image/png;base64,{image}'></p>")
    parts.append("<h2>Keys</h2><dl>")
    for key, (unit, meaning) in keys.items():
        parts.append(f"<dt>{key} [{unit or '—'}]</dt><dd>{html.escape(meaning)}</dd>")
    parts.append("</dl></body></html>")
    return "\n".join(parts)


def write_reports(rows: list[dict], keys: dict, out: Path) -> list[Path]:
    """report.json, report.md and report.html in ``out``; returns their paths."""
    units = {k: {"unit": u, "meaning": m} for k, (u, m) in keys.items()}
    paths = [out / "report.json", out / "report.md", out / "report.html"]
    paths[0].write_text(json.dumps({"rows": rows, "keys": units}, indent=2))
    legend = "\n".join(f"- `{k}` [{u or '—'}]: {m}" for k, (u, m) in keys.items())
    paths[1].write_text(f"# vicmpc compare\n\n{markdown_tables(rows)}\n## Keys\n\n{legend}\n")
    paths[2].write_text(_html(rows, keys, out))
    return paths
