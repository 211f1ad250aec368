"""Checks of the ``vicmpc`` command line's arguments and files, before anything runs.

argparse checks types; these check what it cannot: numbers of seconds that are NaN, infinite
or out of range, and files that are not what a verb reads. Each raises :class:`VicmpcError`
with the flag or the file and what to give instead.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from vicmpc.common.errors import VicmpcError
from vicmpc.common.inputs import read_json
from vicmpc.common.solvers import SOLVER_NAMES
from vicmpc.common.trace import check_trace

from ..affinity import chosen_cpus


def on_off(value: str) -> bool:
    """An ``on``/``off`` flag's value."""
    if value not in ("on", "off"):
        raise argparse.ArgumentTypeError("use 'on' or 'off'")
    return value == "on"


def load_run(directory: Path) -> tuple[dict[str, np.ndarray], dict]:
    """A run directory's trace.npz, checked, and the ``info`` of its metrics.json ({} without
    one); VicmpcError if either is not what ``vicmpc sim`` writes."""
    trace = _load_trace(directory / "trace.npz")
    path = directory / "metrics.json"
    metrics = read_json(str(path), "metrics") if path.exists() else {}
    info = metrics.get("info", {}) if isinstance(metrics, dict) else None
    if not isinstance(info, dict):
        raise VicmpcError(f"{path} is not what 'vicmpc sim' writes")
    return trace, info


def _load_trace(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise VicmpcError(f"{path}: no such file; give a run directory (vicmpc sim --out DIR)")
    try:
        with np.load(path, allow_pickle=False) as data:
            trace = {k: data[k] for k in data.files}
        check_trace(trace)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise VicmpcError(f"{path} is not a vicmpc trace: {exc}") from None
    return trace


#: Flags in seconds, by argparse destination: the least value each takes and whether it
#: takes that value itself (None: any finite number).
SECONDS: dict[str, tuple[float | None, bool]] = {
    "timeout": (0.0, False), "wait": (0.0, True), "duration": (0.0, False),
    "period": (0.0, False), "mpc_period": (0.0, False), "max_wall": (0.0, False),
    "check_span": (0.0, True), "at": (None, True), "in_": (None, True),
}


def check_seconds(args: argparse.Namespace) -> None:
    """Refuse a NaN, infinite or out-of-range value of any flag in :data:`SECONDS`."""
    for dest, (least, inclusive) in SECONDS.items():
        value = getattr(args, dest, None)
        if value is None:
            continue
        flag = "--" + dest.rstrip("_").replace("_", "-")
        in_range = least is None or value > least or (inclusive and value == least)
        if not (np.isfinite(value) and in_range):
            bound = "" if least is None else f" {'≥' if inclusive else '>'} {least:g}"
            raise VicmpcError(f"{flag} must be a finite number of seconds{bound}, got {value}")


def _check_problems_file(path: Path) -> None:
    """Refuse a --problems file that is not gzip-compressed JSON with a "problems" list."""
    try:
        with gzip.open(path, "rt", encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise VicmpcError(f"--problems {path} is not gzip-compressed JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("problems"), list):
        raise VicmpcError(f'--problems {path}: expected {{"problems": [PROBLEM, ...]}}')


def check_placement(args: argparse.Namespace) -> None:
    """``up``'s --cpus and --rt-priority, before any service is started with them."""
    if getattr(args, "cpus", None) is not None and hasattr(os, "sched_getaffinity"):
        try:
            chosen_cpus(args.cpus, "loop", os.sched_getaffinity(0))
        except ValueError as exc:
            raise VicmpcError(str(exc)) from None
    priority = getattr(args, "rt_priority", None)
    if priority is not None and not 0 <= priority <= 99:
        raise VicmpcError(f"--rt-priority must be 0 (off) to 99, got {priority}")


def check_bench_arguments(args: argparse.Namespace) -> None:
    """``vicmpc bench mpc``: known solvers, a readable --problems file, a --json directory."""
    named = {name.strip() for name in args.solvers.split(",") if name.strip()}
    unknown = sorted(named - set(SOLVER_NAMES))
    if unknown or not named:
        raise VicmpcError(f"--solvers {args.solvers!r}: give a comma-separated list of "
                          f"{', '.join(SOLVER_NAMES)}")
    if args.problems:
        _check_problems_file(Path(args.problems))
    if args.json and not Path(args.json).resolve().parent.is_dir():
        raise VicmpcError(f"--json {args.json}: its directory does not exist")
