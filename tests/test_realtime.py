"""services/loop/realtime.py: the loop's helper threads raised to SCHED_FIFO, the GC between
ticks."""

import gc
import os
import threading

import pytest

from vicmpc.services.loop.realtime import HelperThreads, SlackCollector, StealMeter


def _fifo_permitted() -> bool:
    try:
        before = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, before[0], before[1])
        return True
    except (PermissionError, OSError):
        return False


def _parked_thread() -> tuple[threading.Thread, threading.Event, list[int]]:
    release, tid = threading.Event(), []
    started = threading.Event()

    def body():
        tid.append(threading.get_native_id())
        started.set()
        release.wait(10)

    thread = threading.Thread(target=body, daemon=True)
    thread.start()
    started.wait(5)
    return thread, release, tid


@pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO is not permitted here")
def test_helper_threads_are_raised_including_those_started_later_but_not_the_caller():
    helpers = HelperThreads(3)
    first, release_first, (first_tid,) = _parked_thread()
    try:
        assert helpers.apply().endswith("at SCHED_FIFO 3")
        assert os.sched_getscheduler(first_tid) == os.SCHED_FIFO
        assert os.sched_getscheduler(0) != os.SCHED_FIFO  # the loop thread sets its own
        later, release_later, (later_tid,) = _parked_thread()
        try:
            assert os.sched_getscheduler(later_tid) != os.SCHED_FIFO
            helpers.apply()
            assert os.sched_getscheduler(later_tid) == os.SCHED_FIFO
            assert os.sched_getparam(later_tid).sched_priority == 3
        finally:
            release_later.set()
            later.join()
    finally:
        release_first.set()
        first.join()


def test_priority_zero_leaves_the_scheduler_alone():
    thread, release, (tid,) = _parked_thread()
    try:
        assert HelperThreads(0).apply() == "normal scheduler"
        assert os.sched_getscheduler(tid) == os.SCHED_OTHER
    finally:
        release.set()
        thread.join()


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


def test_steal_meter_reads_this_machine_s_proc_stat():
    meter = StealMeter(os.sched_getaffinity(0))
    assert meter._read() >= 0.0
    meter.period(0)
    assert meter.summary()["stolen_ms"] >= 0.0
