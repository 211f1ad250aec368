"""``vicmpc bench host``: the stalls of a thread run as the loop, the verdict, the command."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from vicmpc.services.supervisor.bench_host import (
    BUSY_S,
    EARLY_S,
    EXIT_STALLS,
    GAP_S,
    LONGEST_S,
    LOST_FRACTION,
    PERIOD_S,
    loop_gaps,
    stall_figures,
)


def test_a_host_without_stalls_holds():
    figures = stall_figures([], 3.0)
    assert figures["verdict"] == "holds"
    assert figures["stalls"] == figures["over_1ms"] == 0
    assert figures["lost_ms"] == figures["longest_ms"] == 0.0


def test_the_longest_stall_decides_at_its_limit():
    assert stall_figures([LONGEST_S * 0.999], 10.0)["verdict"] == "holds"
    figures = stall_figures([LONGEST_S, 1e-4], 10.0)
    assert figures["verdict"] == "stalls"
    assert figures["longest_ms"] == pytest.approx(LONGEST_S * 1e3)
    assert figures["stalls"] == 2 and figures["over_1ms"] == 1


def test_the_time_lost_decides_past_its_share():
    seconds = 2.0
    many = [1e-3] * round(LOST_FRACTION * seconds / 1e-3 - 1)  # a stall short of the share
    assert stall_figures(many, seconds)["verdict"] == "holds"
    figures = stall_figures([*many, 2e-3], seconds)  # a stall past it
    assert figures["verdict"] == "stalls"
    assert figures["lost_fraction"] == pytest.approx(LOST_FRACTION + 1e-3 / seconds)
    assert figures["lost_ms"] == pytest.approx(sum(many) * 1e3 + 2.0)


@pytest.mark.parametrize("seconds", [0.0, -1.0, float("nan")])
def test_no_time_spun_is_refused(seconds):
    with pytest.raises(ValueError, match="seconds must be > 0"):
        stall_figures([], seconds)


def test_the_probe_is_busy_for_less_than_the_kernel_s_realtime_share():
    """A realtime thread busy past ``sched_rt_runtime_us`` of each ``sched_rt_period_us`` is
    throttled for the rest of the period: stalls of the probe's own making."""
    proc = Path("/proc/sys/kernel")
    runtime, period = ((int((proc / f"sched_rt_{k}_us").read_text()) for k in ("runtime", "period"))
                       if (proc / "sched_rt_runtime_us").exists() else (950_000, 1_000_000))
    share = 1.0 if runtime < 0 else runtime / period  # -1: no limit
    assert (EARLY_S + BUSY_S) / PERIOD_S < share - 0.05


def test_a_thread_that_takes_the_interpreter_shows_as_stalls():
    """Another thread holding the GIL takes it for the switch interval at a time: the probing
    thread sees gaps of about that length, and its gaps fit in the time it spun."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.002)
    stop = threading.Event()

    def hog():
        while not stop.is_set():
            sum(range(1000))

    other = threading.Thread(target=hog)
    try:
        quiet = loop_gaps(0.05)
        other.start()
        gaps = loop_gaps(0.3)
    finally:
        stop.set()
        sys.setswitchinterval(interval)
        other.join()
    assert all(g > GAP_S for g in gaps + quiet)
    assert max(gaps) >= 1e-3, f"no gap of the other thread's turn: longest {max(gaps):.2e} s"
    assert sum(gaps) < 0.3 + 0.1  # the last gap may end past the spin's end
    assert len(quiet) < len(gaps)


def _bench_host(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vicmpc.services.supervisor.cli", "bench", "host",
                           *args],
                          capture_output=True, text=True, timeout=60)


def test_the_command_prints_and_writes_the_figures_and_requires_a_host_that_holds(tmp_path):
    out = tmp_path / "host.json"
    run = _bench_host("--seconds", "0.2", "--cpus", "none", "--rt-priority", "0",
                      "--json", str(out), "--require")
    figures = json.loads(out.read_text())
    assert run.returncode == (EXIT_STALLS if figures["verdict"] == "stalls" else 0), run.stderr
    assert run.stdout.startswith(f"host: {figures['verdict']}: {figures['stalls']} stalls")
    assert figures["seconds"] == 0.2 and figures["scheduling"].startswith("normal scheduler")
    assert 0 <= figures["longest_ms"] <= figures["lost_ms"] <= 0.2e3 + 100
    assert figures["limits"] == {"longest_ms": LONGEST_S * 1e3, "lost_fraction": LOST_FRACTION,
                                 "gap_us": GAP_S * 1e6}


@pytest.mark.parametrize("value", ["nan", "0", "601"])
def test_a_spin_of_no_sensible_length_is_refused(value):
    run = _bench_host("--seconds", value)
    assert run.returncode == 2 and "--seconds" in run.stderr and "0.05 to 600" in run.stderr


def test_cpus_this_process_may_not_use_are_refused():
    run = _bench_host("--seconds", "0.1", "--cpus", "4096")
    assert run.returncode == 2 and "--cpus '4096'" in run.stderr and "may use CPUs" in run.stderr


def test_a_probe_beside_a_realtime_process_is_refused_unless_it_may_preempt(realtime_sleeper,
                                                                             tmp_path):
    refused = _bench_host("--seconds", "0.1", "--cpus", "none", "--rt-priority", "5")
    assert refused.returncode == 2 and f"{realtime_sleeper}/{realtime_sleeper}" in refused.stderr
    assert "--preempt" in refused.stderr and "starve" in refused.stderr
    out = tmp_path / "host.json"
    run = _bench_host("--seconds", "0.1", "--cpus", "none", "--rt-priority", "5", "--preempt",
                      "--json", str(out))
    assert run.returncode == 0 and json.loads(out.read_text())["scheduling"] == "SCHED_FIFO 5"
    calm = _bench_host("--seconds", "0.1", "--cpus", "none", "--rt-priority", "0")
    assert calm.returncode == 0, calm.stderr  # the normal scheduler starves no one
