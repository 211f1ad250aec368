"""``vicmpc compare SCENARIO… [--strategies …] [--duration S] --out DIR``: every strategy on
the same scenarios, in this process, on the simulated clock (deterministic: the runs of
:func:`vicmpc.common.simulator.run`), side by side.

Writes ``DIR/<scenario>/<strategy>/trace.npz`` (and its ``metrics.json``), ``DIR/report.json``
(``rows``: one per scenario and strategy with the keys of :data:`KEYS`; ``keys``: what each
means and its unit), ``DIR/report.md`` and ``DIR/report.html`` (self-contained, figures as
base64 PNG; :mod:`.compare_report`). A progress bar on stderr counts simulated seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from vicmpc.common.inputs import output_dir
from vicmpc.common.loopcore import STRATEGIES
from vicmpc.common.metrics import (
    error_summary,
    passivity_summary,
    solve_summary,
    stiffness_tracking,
    summarise,
)
from vicmpc.common.scenarios import SCENARIOS, make_scenario
from vicmpc.common.simulator import run

from .cli import _jsonable
from .tracefile import write_trace

#: The figures of a row: key → (unit, meaning).
KEYS: dict[str, tuple[str, str]] = {
    "scenario": ("", "scenario name"),
    "strategy": ("", "gain strategy"),
    "rms_error": ("m", "RMS of the position error ‖x̃_p‖ over the run (1-DoF: |x̃|)"),
    "max_error": ("m", "largest ‖x̃_p‖ over the run"),
    "rms_rotation_error": ("rad", "RMS of the orientation error ‖x̃_o‖ (None without)"),
    "energy_injected_by_stiffness_variation": (
        "J", "Σ of the positive ½ x̃ᵀΔK_d x̃ over the run (the passivity monitor)"),
    "net_stiffness_energy": ("J", "Σ ½ x̃ᵀΔK_d x̃, increases and decreases"),
    "max_torque": ("Nm", "largest |τ_i| commanded (after the guards)"),
    "max_torque_over_limit": ("1", "largest |τ_i| / τ_max,i"),
    "max_torque_rate": ("Nm/s", "largest |Δτ_i| / Δt"),
    "rate_limited_ticks": ("ticks", "ticks at which the torque-rate guard clipped τ"),
    "stiffness_tracking": ("1", "mean ‖K_d − K_ref‖_F / ‖K_ref‖_F over the run"),
    "tank_energy_left": ("J", "the tank's energy at the end (tank only, else None)"),
    "solve_p50_ms": ("ms", "median MPC solve wall time (mpc only, else None)"),
    "solve_p90_ms": ("ms", "90th percentile MPC solve wall time (mpc only)"),
    "solve_max_ms": ("ms", "largest MPC solve wall time (mpc only)"),
    "diverged": ("", "stopped by a fault, non-finite, or max ‖x̃_p‖ over the last fifth of "
                     "the run above twice that over the first fifth and above 1 mm"),
    "wall_s": ("s", "wall time of the run"),
}


def _diverged(trace: dict, info: dict) -> bool:
    if info.get("terminated") is not None or not np.isfinite(trace["x_err"]).all():
        return True
    m = trace["x_err"].shape[1]
    error = np.linalg.norm(trace["x_err"][:, :3 if m == 6 else m], axis=1)
    fifth = max(1, len(error) // 5)
    late = error[-fifth:].max()
    return bool(late > 2.0 * error[:fifth].max() and late > 1e-3)


def comparison_row(trace: dict, info: dict, wall_s: float) -> dict:
    """One row of report.json (the keys of :data:`KEYS`) for a run's trace and info."""
    errors = error_summary(trace, 0.0)
    tau, dt = trace["tau"], info["dt"]
    rate = np.abs(np.diff(tau, axis=0)).max() / dt if len(tau) > 1 else 0.0
    passivity = passivity_summary(trace)
    solves = solve_summary(trace) if info["strategy"] == "mpc" else {}
    tank = info.get("strategy_parameters", {}) if info["strategy"] == "tank" else {}
    return {
        "scenario": info["scenario"], "strategy": info["strategy"],
        "rms_error": errors["position_rms"], "max_error": errors["position_max"],
        "rms_rotation_error": errors.get("rotation_rms"),
        "energy_injected_by_stiffness_variation":
            passivity["energy_injected_by_stiffness_variation"],
        "net_stiffness_energy": passivity["net_stiffness_energy"],
        "max_torque": float(np.abs(tau).max()),
        "max_torque_over_limit": float((np.abs(tau).max(axis=0) / info["tau_max"]).max()),
        "max_torque_rate": float(rate),
        "rate_limited_ticks": info["guard"]["rate_limited"],
        "stiffness_tracking": stiffness_tracking(trace),
        "tank_energy_left": tank.get("energy_left"),
        "solve_p50_ms": solves.get("median_ms"), "solve_p90_ms": solves.get("p90_ms"),
        "solve_max_ms": solves.get("max_ms"),
        "diverged": _diverged(trace, info),
        "wall_s": wall_s,
    }


class Progress:
    """A one-line bar on stderr over the simulated seconds of all runs."""

    def __init__(self, total_s: float, quiet: bool = False, width: int = 30):
        self.total, self.done, self.quiet, self.width = total_s, 0.0, quiet, width
        self.label = ""

    def show(self, t: float = 0.0) -> None:
        if self.quiet:
            return
        share = min(1.0, (self.done + t) / self.total) if self.total > 0 else 1.0
        filled = int(round(share * self.width))
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] {100 * share:5.1f} %"
                         f"  {self.label:<34} t = {t:5.1f} s")
        sys.stderr.flush()

    def finish_run(self, seconds: float) -> None:
        self.done += seconds
        self.show()

    def close(self) -> None:
        if not self.quiet:
            sys.stderr.write("\n")


def parse_strategies(text: str) -> list[str]:
    """A comma-separated list of strategies, each known (argparse type)."""
    names = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in STRATEGIES]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown strategies {unknown}: give a comma-separated subset of "
            f"{','.join(STRATEGIES)}" if unknown else "give at least one strategy")
    return list(dict.fromkeys(names))


def compare(scenarios: list[str], strategies: list[str], out: Path,
            duration: float | None = None, quiet: bool = False) -> list[dict]:
    """Run every strategy on every scenario; write the traces and the reports; the rows."""
    built = [make_scenario(name) for name in scenarios]
    lengths = [s.duration if duration is None else duration for s in built]
    progress = Progress(sum(lengths) * len(strategies), quiet)
    rows = []
    for scenario, length in zip(built, lengths, strict=True):
        for strategy in strategies:
            progress.label = f"{scenario.name}/{strategy}"
            started = time.perf_counter()
            result = run(scenario, strategy, length, progress=progress.show)
            wall = time.perf_counter() - started
            run_dir = out / scenario.name / strategy
            run_dir.mkdir(parents=True, exist_ok=True)
            write_trace(run_dir / "trace.npz", result.trace)
            metrics = summarise(result.trace, result.info) | {"wall_s": wall,
                                                              "info": result.info}
            (run_dir / "metrics.json").write_text(json.dumps(_jsonable(metrics), indent=2))
            rows.append(_jsonable(comparison_row(result.trace, result.info, wall)))
            progress.finish_run(length)
    progress.close()
    from .compare_report import write_reports  # matplotlib loads only now

    write_reports(rows, KEYS, out)
    return rows


def cmd_compare(args: argparse.Namespace) -> int:
    out = output_dir(args.out, "--out")
    rows = compare(args.scenarios, args.strategies, out, args.duration, args.quiet)
    print(json.dumps({"out": str(out), "runs": len(rows),
                      "diverged": [f"{r['scenario']}/{r['strategy']}" for r in rows
                                   if r["diverged"]]}))
    return 0


def add_parser(sub) -> None:
    """Register ``vicmpc compare`` on the command line's subparsers."""
    p = sub.add_parser("compare", help="every strategy on the same scenarios, side by side")
    p.add_argument("scenarios", nargs="+", choices=SCENARIOS, metavar="SCENARIO",
                   help=f"one or more of {', '.join(SCENARIOS)}")
    p.add_argument("--strategies", type=parse_strategies, default=list(STRATEGIES),
                   help=f"comma-separated (default all: {','.join(STRATEGIES)})")
    p.add_argument("--duration", type=float, help="seconds per run (default: each scenario's)")
    p.add_argument("--out", required=True, help="directory for the traces and the reports")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_compare)
