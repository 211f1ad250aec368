"""The loop's pacing (services/loop/pacing.py): the slack checks the plans that arrive, the
sim clock asks for the CPUs' wake-up latency only while it runs.

In one process: a real zenoh session and the MuJoCo emulator; a plan is handed to the inbox
as zenoh's thread hands it.
"""

import os
import sys
import threading
import time

import pytest

from vicmpc.services.loop import pacing
from vicmpc.services.loop.realtime import CPU_LATENCY_DEVICE

from .support.loop import in_process_loop
from .support.zenoh_io import PayloadSample


def _current_latency() -> int:
    with open(CPU_LATENCY_DEVICE, "rb") as device:
        return int.from_bytes(device.read(4), sys.byteorder, signed=True)


def test_a_plan_arriving_while_the_loop_waits_is_checked_before_the_deadline():
    with in_process_loop() as loop:
        deadline = time.perf_counter() + 0.02
        threading.Timer(0.005, loop.inbox, args=(PayloadSample(b"\x93\x01\x02"),)).start()
        # a period of 1 s: a wake-up late by a VM stall is not a skipped slot here
        assert loop._wait_until(deadline, 1.0) == deadline
        assert time.perf_counter() >= deadline
        assert loop.inbox.drain() == 0  # checked in the slack, not left for a tick
        assert loop.inbox.refused() == {"gains:malformed": 1}


def test_the_wait_warms_the_caches_at_the_spin_s_start_unless_told_not_to(monkeypatch):
    # a long spin: this process's wake-ups, at the normal scheduler, come up to 0.1 ms late
    wide = ("--spin", "0.0005")
    for flags, warms in ((wide, 1), ((*wide, "--warm-caches", "off"), 0),
                         (("--spin", "0.00005"), 0)):
        with in_process_loop(*flags) as loop:
            calls: list[float] = []
            monkeypatch.setattr(loop.core, "warm_caches", lambda calls=calls: calls.append(
                time.perf_counter()))
            deadline = time.perf_counter() + 0.01
            loop._wait_until(deadline, 1.0)
            # warmed, or skipped and counted if a loaded machine woke the wait too late
            assert len(calls) + loop.warm_skipped == warms, flags
            assert all(c >= deadline - loop.args.spin for c in calls)  # after the sleep
            assert loop.warming == bool(warms)
    with in_process_loop(clock="sim") as loop:  # no deadlines to wait for: nothing to warm
        assert not loop.warming


def test_a_warm_without_room_before_the_deadline_is_skipped_and_an_error_counted():
    with in_process_loop() as loop:
        late = time.perf_counter() + 0.5 * pacing.WARM_BUDGET  # this close: straight on
        loop._warm(late)
        assert loop.warm_skipped == 1 and loop.warm_times.summary()["count"] == 0

        def failing():
            raise FloatingPointError("warming failed")

        loop.core.warm_caches = failing
        loop._warm(time.perf_counter() + 1.0)  # never raised: counted like a stopped tick's
        assert loop.safety.errors == {"FloatingPointError": 1} and loop.warm_skipped == 1


@pytest.mark.skipif(not os.access(CPU_LATENCY_DEVICE, os.W_OK),
                    reason=f"{CPU_LATENCY_DEVICE} is not writable here")
def test_the_sim_clock_holds_the_wake_up_latency_only_while_it_runs():
    with in_process_loop(clock="sim") as loop:
        loop._hold_cpu_latency(True)
        assert loop.cpu_latency == "at most 0 µs" and _current_latency() == 0
        fd = loop._cpu_latency_fd
        loop._hold_cpu_latency(False)
        assert loop.cpu_latency == "at most 0 µs while running" and loop._cpu_latency_fd is None
        with pytest.raises(OSError):
            os.fstat(fd)  # the request ended with its descriptor


def test_a_refused_request_is_asked_once_per_run(monkeypatch, tmp_path):
    asked, real = [], pacing.hold_cpu_latency

    def refusing(microseconds):  # the real request, to a device that is not there
        asked.append(microseconds)
        return real(microseconds, str(tmp_path / "absent"))

    monkeypatch.setattr(pacing, "hold_cpu_latency", refusing)
    with in_process_loop("--cpu-latency", "25", clock="sim") as loop:
        for _ in range(3):
            loop._hold_cpu_latency(True)
        assert asked == [25] and loop._cpu_latency_fd is None
        assert loop.cpu_latency.startswith("the host's (") and "absent" in loop.cpu_latency
        loop._hold_cpu_latency(False)
        loop._hold_cpu_latency(True)  # the next run asks again
        assert asked == [25, 25]
