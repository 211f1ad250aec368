"""CPU choice of the loop and the MPC (services/affinity.py)."""

import os
import threading

import pytest

from vicmpc.services.affinity import chosen_cpus, pin_other_threads, realtime_threads_on


def test_auto_puts_the_loop_alone_on_the_last_cpu_and_the_mpc_on_the_others():
    assert chosen_cpus("auto", "loop", {0, 1, 2, 3}) == {3}
    assert chosen_cpus("auto", "mpc", {0, 1, 2, 3}) == {0, 1, 2}
    assert chosen_cpus("auto", "loop", {4, 6}) == {6} and chosen_cpus("auto", "mpc", {4, 6}) == {4}


def test_auto_on_one_cpu_and_none_leave_the_scheduler_free():
    assert chosen_cpus("auto", "loop", {0}) is None
    assert chosen_cpus("none", "mpc", {0, 1}) is None


def test_an_explicit_list_must_name_available_cpus():
    assert chosen_cpus("0,1", "mpc", {0, 1, 2}) == {0, 1}
    with pytest.raises(ValueError, match="may use CPUs"):
        chosen_cpus("5", "loop", {0, 1})
    with pytest.raises(ValueError, match="CPU numbers"):
        chosen_cpus("first", "loop", {0, 1})


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs per-thread affinity and two CPUs")
def test_other_threads_are_pinned_and_the_caller_is_not():
    before = os.sched_getaffinity(0)
    target = {min(before)}
    ready, done = threading.Event(), threading.Event()
    ids = []

    def worker():
        ids.append(threading.get_native_id())
        ready.set()
        done.wait(5)

    thread = threading.Thread(target=worker)
    thread.start()
    ready.wait(5)
    try:
        pin_other_threads(target)
        assert os.sched_getaffinity(ids[0]) == target
        assert os.sched_getaffinity(0) == before
        pin_other_threads(None)  # leaves them
        assert os.sched_getaffinity(ids[0]) == target
    finally:
        pin_other_threads(before)  # this process's other threads as they were
        done.set()
        thread.join()


def test_a_realtime_process_on_the_cpus_is_found_with_its_priority(realtime_sleeper):
    cpus = os.sched_getaffinity(0)
    found = [t for t in realtime_threads_on(cpus) if t.startswith(f"{realtime_sleeper}/")]
    assert found == [f"{realtime_sleeper}/{realtime_sleeper} ({_command(realtime_sleeper)}) at 1"]
    os.sched_setaffinity(realtime_sleeper, {min(cpus)})
    others = cpus - {min(cpus)}
    assert not any(t.startswith(f"{realtime_sleeper}/") for t in realtime_threads_on(others))


def test_this_process_and_threads_at_the_normal_scheduler_are_not_realtime_neighbours():
    assert not any(t.startswith(f"{os.getpid()}/")
                   for t in realtime_threads_on(os.sched_getaffinity(0)))


def _command(pid: int) -> str:
    with open(f"/proc/{pid}/cmdline", "rb") as cmdline:
        return cmdline.read().replace(b"\0", b" ").decode().strip()[:60]
