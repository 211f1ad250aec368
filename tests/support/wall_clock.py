"""Wall-clock bounds judged only on a host that holds a 1 kHz deadline.

A test on the wall clock asserts only generous bounds, but a host whose CPUs stall for tens
of milliseconds (a virtual machine's hypervisor taking them) breaks any of them whatever the
code does. Where such a bound fails, the host is probed at once (``vicmpc bench host
--preempt``, at a priority above the loop's, so that the system under test is not what it
measures): on a host
that holds, the test fails; on one that stalls, it is skipped as not judged, with the figures.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

#: How long the probe runs [s], and at which SCHED_FIFO priority (above the loop's 80–85).
PROBE_S, PROBE_PRIORITY = 2.0, 95


def probe_host() -> dict:
    """``vicmpc bench host``'s figures, from a process of its own."""
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "host.json"
        run = subprocess.run([sys.executable, "-m", "vicmpc.services.supervisor.cli", "bench",
                              "host", "--seconds", str(PROBE_S), "--rt-priority",
                              str(PROBE_PRIORITY), "--preempt", "--json", str(out)],
                             capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, f"vicmpc bench host failed: {run.stderr}"
        return {**json.loads(out.read_text()), "line": run.stdout.strip()}


def judge_wall_clock(holds: bool, message: str) -> None:
    """Assert the wall-clock bound ``holds`` (``message`` saying what it was), or skip the
    test as not judged where the host stalls right then."""
    if holds:
        return
    host = probe_host()
    if host["verdict"] == "stalls":
        pytest.skip(f"not judged: {message}, on a host that stalls ({host['line']})")
    pytest.fail(f"{message} (the host holds: {host['line']})")
