"""What the loop process needs of its host to hold 1 kHz deadlines: percentiles kept without
allocation, memory locked, a realtime scheduler, the garbage collector kept between ticks."""

from __future__ import annotations

import ctypes
import gc
import os
import sys
import time

import numpy as np

from ..affinity import other_threads

#: Bin width and top of the whole-run histogram [s] for the loop's latencies (state to gains)
#: and for the optimiser's durations (a summary sums the bins up to the largest value's).
LATENCY_BINS = {"resolution": 1e-5, "limit": 0.1}
SLOW_BINS = {"resolution": 1e-5, "limit": 1.0}


class RingStats:
    """The last ``size`` values of a quantity, for percentiles in status samples, and a
    histogram of every value since the start (the whole run's percentiles, to one bin).

    Args:
        size: values kept for the recent percentiles.
        resolution: the histogram's bin width [s]; a whole-run percentile is the upper edge
            of its bin, so it errs high by less than one bin.
        limit: values at or above this [s] (rounded to whole bins) share the last bin, whose
            percentiles read as the maximum (exact).
    """

    def __init__(self, size: int = 4096, resolution: float = 1e-6, limit: float = 5e-3):
        self.values = np.zeros(size)
        self.count = 0
        self.resolution = resolution
        self.per_bin = 1.0 / resolution
        self.bins = np.zeros(int(round(limit / resolution)) + 1, dtype=np.int64)
        self.last_bin = len(self.bins) - 1
        self.limit = self.last_bin * resolution
        self.largest = 0.0

    def add(self, value: float) -> None:
        self.values[self.count % len(self.values)] = value
        self.count += 1
        if value > self.largest:
            self.largest = value
        if value >= self.limit:
            self.bins[self.last_bin] += 1
        elif value > 0.0:
            self.bins[int(value * self.per_bin)] += 1
        elif value == value:  # zero or below (NaN, never a duration, stays out)
            self.bins[0] += 1

    def summary(self, scale: float = 1e6) -> dict:
        """The last values' percentiles (numpy's linear ones) and ``run``: every value's since
        the start (bin upper edges, capped at the maximum), in units of 1/``scale`` s."""
        n = min(self.count, len(self.values))
        if n == 0:
            return {"count": 0}
        v = np.sort(self.values[:n]) * scale
        p50, p99, p999 = (_linear_quantile(v, p / 100.0) for p in (50.0, 99.0, 99.9))
        return {"count": self.count, "p50": p50, "p99": p99, "p999": p999, "max": float(v[-1]),
                "run": self.run_summary(scale)}

    def run_summary(self, scale: float = 1e6) -> dict:
        """The whole run's p50, p99, p99.9 and maximum, and the bin width, scaled."""
        top = min(int(self.largest * self.per_bin), self.last_bin)  # bins above it are empty
        cumulative = np.cumsum(self.bins[:top + 1])
        total = int(cumulative[-1])
        if total == 0:
            return {"count": 0}
        ranks = np.ceil(np.array([0.5, 0.99, 0.999]) * total).astype(np.int64)
        found = np.searchsorted(cumulative, np.maximum(ranks, 1))
        largest = float(self.largest) * scale
        p50, p99, p999 = (largest if index >= self.last_bin else
                          min(round((int(index) + 1) * self.resolution * scale, 9), largest)
                          for index in found)
        return {"count": total, "p50": p50, "p99": p99, "p999": p999, "max": largest,
                "resolution": self.resolution * scale}


def _linear_quantile(ordered: np.ndarray, q: float) -> float:
    """numpy's default ("linear") quantile ``q`` of sorted values, interpolated as numpy does:
    one sort serves all of a status sample's quantiles (they run in the loop's slack), where
    each ``np.percentile`` call partitions again."""
    position = q * (len(ordered) - 1)
    below = int(position)
    if below + 1 >= len(ordered):
        return float(ordered[-1])
    a, b, t = ordered[below], ordered[below + 1], position - below
    return float(b - (b - a) * (1.0 - t) if t >= 0.5 else a + (b - a) * t)


def lock_memory() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE): what happened, for status/loop."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        if libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
            return f"mlockall failed (errno {ctypes.get_errno()})"
        return "locked"
    except OSError as exc:
        return f"mlockall unavailable ({exc})"


#: The kernel's PM QoS request for the CPUs' wake-up latency, held while it is open.
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"


def hold_cpu_latency(microseconds: int, device: str = CPU_LATENCY_DEVICE
                     ) -> tuple[int | None, str]:
    """Ask for at most ``microseconds`` of CPU wake-up latency (negative: ask nothing) and
    keep asking while the returned file descriptor stays open: the descriptor (None if
    nothing is held) and what happened, for status/loop.

    At 0 an idle CPU polls instead of halting: the loop wakes to its deadline without the
    exit from a deep idle state (on a virtual machine, without handing its CPU back to the
    hypervisor), and its tick starts on warmer caches.
    """
    if microseconds < 0:
        return None, "the host's (--cpu-latency -1)"
    try:
        fd = os.open(device, os.O_WRONLY)
    except OSError as exc:
        return None, f"the host's ({device}: {exc.strerror})"
    try:
        os.write(fd, int(microseconds).to_bytes(4, sys.byteorder, signed=True))
    except OSError as exc:
        os.close(fd)
        return None, f"the host's ({device} refused {microseconds} µs: {exc.strerror})"
    return fd, f"at most {microseconds} µs"


def realtime_priority(priority: int) -> str:
    """SCHED_FIFO at ``priority`` (0: off) when permitted: what happened, for status/loop."""
    if priority <= 0:
        return "normal scheduler (--rt-priority 0)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (PermissionError, OSError, AttributeError) as exc:
        print(f"vicmpc-loop: warning: SCHED_FIFO {priority} not permitted ({exc}); "
              "running with the normal scheduler", file=sys.stderr)
        return "normal scheduler (SCHED_FIFO refused)"


def helpers_realtime(priority: int, cpus: set[int] | None) -> str:
    """The process's other threads (zenoh's) at SCHED_FIFO ``priority`` on the loop's CPUs
    (``cpus``, None: anywhere): what happened, for status/loop.

    One of them holding the GIL can then be preempted neither by ordinary processes (the
    optimiser, on the other CPU) nor by a realtime process on another CPU (a robot simulator)
    while the loop waits for it; on the loop's own CPU it runs whenever the loop waits.
    """
    if priority <= 0:
        return "normal scheduler"
    count = 0
    try:
        for tid in other_threads():
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
                if cpus is not None:
                    os.sched_setaffinity(tid, cpus)
            except ProcessLookupError:  # a thread that has ended since
                continue
            count += 1
    except (PermissionError, OSError) as exc:
        return f"normal scheduler ({exc})"
    where = f" on CPUs {sorted(cpus)}" if cpus is not None else ""
    return f"{count} at SCHED_FIFO {priority}{where}"


class StealMeter:
    """Time the hypervisor took from the loop's CPUs (``steal`` in /proc/stat), split by
    whether a status period lost slots: on a virtual machine a missed slot is often a stall
    of the VM, which no scheduling inside it can prevent. Resolution: one clock tick (10 ms).

    Args:
        cpus: the CPUs the loop runs on.
        stat: the kernel's CPU statistics file.
    """

    def __init__(self, cpus: set[int], stat: str = "/proc/stat"):
        self.names = {f"cpu{c}" for c in cpus}
        self.stat = stat
        self.tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
        self.restart()

    def restart(self) -> None:
        """Count from now on, from no missed slot (a reset: status/loop counts a run)."""
        self.start = self.last = self._read()
        self.last_misses = 0
        self.misses_stolen = self.misses_clean = 0

    def _read(self) -> float:
        """Seconds stolen from the CPUs so far (0 where /proc/stat is unreadable)."""
        try:
            with open(self.stat) as stat:
                rows = [line.split() for line in stat if line.startswith("cpu")]
        except OSError:
            return 0.0
        return sum(int(row[8]) for row in rows if row[0] in self.names) * self.tick_s

    def period(self, misses: int) -> None:
        """End of a status period with ``misses`` missed slots so far: file the new ones."""
        now = self._read()
        new = misses - self.last_misses
        if now > self.last:
            self.misses_stolen += new
        else:
            self.misses_clean += new
        self.last, self.last_misses = now, misses

    def summary(self) -> dict:
        return {"stolen_ms": (self.last - self.start) * 1e3,
                "misses_in_periods_with_steal": self.misses_stolen,
                "misses_in_periods_without": self.misses_clean}


class SlackCollector:
    """The garbage collector kept out of the ticks: everything alive at start frozen, automatic
    collection off, the young generation collected only where called (between ticks)."""

    def __init__(self):
        gc.collect()
        gc.freeze()
        gc.disable()
        self.frozen = gc.get_freeze_count()  # counted once: it walks every frozen object (ms)
        self.collections = 0
        self.longest_us = 0.0

    def collect(self) -> None:
        start = time.perf_counter()
        gc.collect(0)
        self.collections += 1
        self.longest_us = max(self.longest_us, (time.perf_counter() - start) * 1e6)

    def summary(self) -> dict:
        return {"automatic": gc.isenabled(), "frozen": self.frozen,
                "collections_between_ticks": self.collections, "longest_us": self.longest_us}

    def close(self) -> None:
        gc.enable()
