"""services/loop/realtime.py: the garbage collector between ticks, the hypervisor's steal, the
helper threads' scheduling, the CPUs' wake-up latency."""

import gc
import json
import os
import re
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from vicmpc.services.loop.realtime import (
    CPU_LATENCY_DEVICE,
    RingStats,
    SlackCollector,
    StealMeter,
    hold_cpu_latency,
)


def test_slack_collector_turns_automatic_collection_off_until_closed():
    collector = SlackCollector()
    try:
        assert not gc.isenabled()
        collector.collect()
        summary = collector.summary()
        assert summary["collections_between_ticks"] == 1 and summary["automatic"] is False
    finally:
        collector.close()
    assert gc.isenabled()


def _stat_file(path, steal_ticks: dict[int, int]) -> str:
    lines = [f"cpu  100 0 50 900 3 0 7 {sum(steal_ticks.values())} 0 0"]
    lines += [f"cpu{c} 50 0 25 450 1 0 3 {s} 0 0" for c, s in steal_ticks.items()]
    path.write_text("\n".join(lines + ["intr 12345", "ctxt 999"]) + "\n")
    return str(path)


def test_steal_meter_files_misses_by_whether_the_period_had_steal(tmp_path):
    stat = tmp_path / "stat"
    meter = StealMeter({1}, _stat_file(stat, {0: 5, 1: 10}))
    tick_ms = 1e3 / os.sysconf("SC_CLK_TCK")
    _stat_file(stat, {0: 9, 1: 10})  # steal on another CPU only: these misses are clean
    meter.period(3)
    _stat_file(stat, {0: 9, 1: 12})  # two ticks stolen from the loop's CPU
    meter.period(5)
    summary = meter.summary()
    assert summary["misses_in_periods_without"] == 3
    assert summary["misses_in_periods_with_steal"] == 2
    assert abs(summary["stolen_ms"] - 2 * tick_ms) < 1e-9
    meter.restart()  # a reset: the loop's missed slots count from 0 again
    _stat_file(stat, {0: 9, 1: 13})
    meter.period(1)
    summary = meter.summary()
    assert summary["misses_in_periods_with_steal"] == 1
    assert summary["misses_in_periods_without"] == 0
    assert abs(summary["stolen_ms"] - tick_ms) < 1e-9


def test_steal_meter_reads_the_steal_column_of_this_machine_s_cpus():
    cpus = os.sched_getaffinity(0)
    meter = StealMeter(cpus)
    with open("/proc/stat") as stat:
        rows = {r[0]: r for r in (line.split() for line in stat) if r[0].startswith("cpu")}
    expected = sum(int(rows[f"cpu{c}"][8]) for c in cpus) / os.sysconf("SC_CLK_TCK")
    assert abs(meter._read() - expected) <= 0.1  # steal may tick on between the two reads
    assert "cpu" not in meter.names  # the per-CPU rows, not the machine's total


def test_ring_percentiles_are_numpys_linear_ones_over_the_last_values():
    rng = np.random.default_rng(4)
    for size, count in ((4096, 100), (4096, 9000), (7, 7), (1, 1), (64, 1000)):
        ring = RingStats(size)
        values = rng.lognormal(-7.0, 1.0, count)
        for value in values:
            ring.add(value)
        kept = values[-size:] if count > size else values
        expected = np.percentile(kept * 1e6, [50, 99, 99.9])
        summary = ring.summary()
        assert summary["count"] == count
        assert [summary["p50"], summary["p99"], summary["p999"]] == list(expected), (size, count)
        assert summary["max"] == kept.max() * 1e6


def test_run_percentiles_cover_every_value_since_the_start_to_one_bin():
    rng = np.random.default_rng(5)
    ring = RingStats(64, resolution=1e-6, limit=5e-3)
    values = np.concatenate([rng.lognormal(-8.5, 0.7, 20000), [7e-3, 0.0]])  # one over the top
    for value in values:
        ring.add(float(value))
    run = ring.summary()["run"]
    assert run["count"] == len(values) and run["resolution"] == 1.0
    assert run["max"] == values.max() * 1e6
    for key, q in (("p50", 50), ("p99", 99), ("p999", 99.9)):
        exact = np.percentile(values * 1e6, q, method="inverted_cdf")
        assert exact <= run[key] < exact + 1.0, (key, exact, run[key])
    assert ring.summary()["p99"] == np.percentile(values[-64:] * 1e6, 99)  # the ring: recent


def test_run_percentiles_in_the_top_bin_read_as_the_maximum_and_nan_is_kept_out():
    ring = RingStats(8, resolution=1e-3, limit=0.01)
    for value in (0.002, 0.5, 0.7, float("nan")):
        ring.add(value)
    run = ring.run_summary(scale=1e3)
    assert run["p50"] == 700.0 and run["max"] == 700.0  # past the top: the exact maximum
    assert run["count"] == 3


def test_helpers_realtime_raises_the_other_threads_and_pins_them_not_the_caller():
    """In a process of its own: it changes every thread of the process it runs in."""
    script = textwrap.dedent("""
        import json, os, threading
        from vicmpc.services.loop.realtime import helpers_realtime
        stop = threading.Event()
        helper = threading.Thread(target=stop.wait)
        helper.start()
        cpu = max(os.sched_getaffinity(0))
        done = helpers_realtime(7, {cpu})
        tid = helper.native_id
        print(json.dumps({"done": done, "cpu": cpu,
                          "helper": [os.sched_getscheduler(tid), sorted(os.sched_getaffinity(tid))],
                          "caller": [os.sched_getscheduler(0), len(os.sched_getaffinity(0))],
                          "off": helpers_realtime(0, None)}))
        stop.set()
    """)
    out = json.loads(subprocess.run([sys.executable, "-c", script], capture_output=True,
                                    text=True, check=True).stdout)
    assert out["off"] == "normal scheduler"
    if out["done"].startswith("normal scheduler"):
        pytest.skip(f"SCHED_FIFO not permitted here: {out['done']}")
    assert re.fullmatch(rf"\d+ at SCHED_FIFO 7 on CPUs \[{out['cpu']}\]", out["done"])
    assert out["helper"] == [os.SCHED_FIFO, [out["cpu"]]]
    assert out["caller"] == [os.SCHED_OTHER, len(os.sched_getaffinity(0))]


def test_cpu_latency_writes_the_request_as_the_kernel_reads_it_and_says_what_happened(tmp_path):
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    fd, said = hold_cpu_latency(25, str(device))
    try:
        assert said == "at most 25 µs"
        assert device.read_bytes() == (25).to_bytes(4, sys.byteorder, signed=True)
    finally:
        os.close(fd)
    assert hold_cpu_latency(-1, str(device)) == (None, "the host's (--cpu-latency -1)")
    fd, said = hold_cpu_latency(0, str(tmp_path / "absent"))
    assert fd is None and "absent" in said and "No such file" in said


@pytest.mark.skipif(not os.access(CPU_LATENCY_DEVICE, os.W_OK),
                    reason=f"{CPU_LATENCY_DEVICE} is not writable here")
def test_the_kernel_holds_the_cpu_latency_while_the_descriptor_is_open():
    def current() -> int:
        with open(CPU_LATENCY_DEVICE, "rb") as device:
            return int.from_bytes(device.read(4), sys.byteorder, signed=True)

    fd, said = hold_cpu_latency(0)
    try:
        assert said == "at most 0 µs" and current() == 0
    finally:
        os.close(fd)
