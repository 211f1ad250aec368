"""K_ref has one owner, the loop: over real processes, the MPC solves for the loop's schedules.

The three services run as ``vicmpc up`` starts them (realtime clock, own loopback port). The
test reads the loop's ``state`` and the MPC's ``gains`` with a zenoh session of its own. A plan
solved for a K_ref other than the loop's shows in the applied eigenvalues: near rest the
optimiser keeps v close to v_ref (eq. 12's tracking term), so v / v_ref is about 1 when the MPC
solves for the loop's K_ref and about 1/1.5 when the loop asks 1.5 × the K_ref the MPC used.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from vicmpc.common import protocol as P
from vicmpc.common.kref import MAX_SCHEDULES
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import evaluate

from .support.system import System
from .support.wall_clock import judge_wall_clock

pytestmark = pytest.mark.integration

#: 1.5 × scenario C's K_ref offset on every axis [N/m, Nm/rad].
COMMANDED = 1.5 * np.diag(evaluate(make_scenario("paper-fr3-contact").schedule, 0.0))


class Tap:
    """The loop's state samples and the MPC's plans as they arrive (wall time, payload)."""

    def __init__(self, system: System):
        self.session = system.session()
        self.lock = threading.Lock()
        self.states: list[tuple[float, bytes]] = []
        self.plans: list[tuple[float, bytes]] = []
        self.subs = [self.session.declare_subscriber(P.key("fr3", "state"), self._state),
                     self.session.declare_subscriber(P.key("fr3", "gains"), self._plan)]

    def _state(self, sample) -> None:
        with self.lock:
            self.states.append((time.monotonic(), sample.payload.to_bytes()))

    def _plan(self, sample) -> None:
        with self.lock:
            self.plans.append((time.monotonic(), sample.payload.to_bytes()))

    def states_since(self, since: float, every: int = 1) -> list[tuple[float, dict]]:
        with self.lock:
            recent = [s for s in self.states if s[0] >= since][::every]
        return [(at, P.decode("state", payload)) for at, payload in recent]

    def following(self, since: float, count: int, timeout: float) -> list[dict]:
        """Every fifth state sample since ``since`` that followed a plan, once ``count`` of
        them have arrived or ``timeout`` [s] has passed (a stalling host delays them)."""
        deadline = time.monotonic() + timeout
        while True:
            states = [s for _, s in self.states_since(since, every=5)
                      if s["gain_source"] == "plan"]
            if len(states) >= count or time.monotonic() > deadline:
                return states
            time.sleep(0.2)

    def wait_state(self, predicate, since: float, timeout: float, what: str):
        """(arrival, sample) of the first state sample since ``since`` meeting ``predicate``."""
        deadline = time.monotonic() + timeout
        checked = since
        while time.monotonic() < deadline:
            for at, state in self.states_since(checked):
                checked = at
                if predicate(state):
                    return at, state
            time.sleep(0.02)
        raise AssertionError(f"no state sample with {what} within {timeout} s")

    def first_plan_from(self, sender: str, timeout: float = 5.0) -> float:
        """Arrival of the first plan from ``sender`` (waits for it up to ``timeout`` [s])."""
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                plans = list(self.plans)
            arrivals = [at for at, p in plans if P.unpack(p)["sender"] == sender]
            if arrivals or time.monotonic() > deadline:
                assert arrivals, f"no plan from {sender}"
                return arrivals[0]
            time.sleep(0.02)

    def plans_from(self, sender: str) -> list[dict]:
        with self.lock:
            plans = list(self.plans)
        decoded = (P.decode("gains", payload) for _, payload in plans)
        return [p for p in decoded if p["sender"] == sender]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


@pytest.fixture
def system(tmp_path):
    system = System(tmp_path, "realtime")
    system.up()
    tap = Tap(system)
    try:
        yield system, tap
    finally:
        tap.close()
        system.down()


def _ratio(following: list[dict]) -> np.ndarray:
    """Median over samples following a plan of the applied v / the loop's v_ref, per slot."""
    assert len(following) > 100, f"only {len(following)} samples followed a plan"
    return np.median([s["v"] / s["v_ref"] for s in following], axis=0)


def _kref_set(system: System, *flags: str) -> None:
    system.cli("kref", "set", *flags, "--in", "0.2", *system.zenoh_flags())


def _restart_mpc(system: System, tap: Tap, victim: int) -> tuple[subprocess.Popen, float,
                                                                  float, float]:
    """kill -9 the MPC ``victim``, wait for the loop to hold, start a new one; (the new one,
    seconds from its start to the loop following a plan, seconds from its first plan to that,
    arrival of that state sample)."""
    os.kill(victim, signal.SIGKILL)
    tap.wait_state(lambda s: s["watchdog"] == "hold", time.monotonic(), 10.0, "a hold")
    started = time.monotonic()
    mpc = subprocess.Popen([sys.executable, "-m", "vicmpc.services.mpc.main",
                            *system.zenoh_flags()], stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    at, _ = tap.wait_state(lambda s: s["watchdog"] == "plan", started, 60.0, "a plan")
    first_plan = tap.first_plan_from(f"mpc-{mpc.pid}")
    return mpc, at - started, at - first_plan, at


def _statuses(system: System) -> tuple[dict, dict]:
    status = system.status(wait=1.2)["status"]
    return status["loop"], status["mpc"]


def test_a_restarted_mpc_solves_for_the_schedule_the_loop_was_given(system):
    system, tap = system
    tap.wait_state(lambda s: s["watchdog"] == "plan", 0.0, 60.0, "a first plan")
    sent = time.monotonic()
    _kref_set(system, "--diag", *map(str, COMMANDED))
    taken, _ = tap.wait_state(lambda s: s["K_ref"][0, 0] == COMMANDED[0], sent, 10.0,
                              "the commanded K_ref")
    ratio_before = _ratio(tap.following(taken + 0.2, 150, 10.0))
    victim, follow_s, after_plan_s, mpc = system.pids()["mpc"], [], [], None
    try:
        for _ in range(3):
            mpc, seconds, after_plan, at = _restart_mpc(system, tap, victim)
            victim = mpc.pid
            follow_s.append(seconds)
            after_plan_s.append(after_plan)
            ratio = _ratio(tap.following(at, 150, 10.0))
            plans = tap.plans_from(f"mpc-{mpc.pid}")
            loop, status = _statuses(system)
            # it controls from its first solve: found, for the loop's schedules at once
            assert plans and plans[0]["found"] and all(p["found"] for p in plans[-10:])
            assert status["counts"].get("stale_schedules", 0) == 0
            assert status["kref_version"] == loop["kref_version"]
            assert status["kref_ids"] == loop["kref_ids"] and len(loop["kref_ids"]) == 2
            assert status["counts"]["settings_fetched"] >= 1
            np.testing.assert_allclose(ratio, ratio_before, rtol=0.05)
    finally:
        if mpc is not None:
            mpc.terminate()
            mpc.wait(10)
    print(f"\nrestarted MPC → the loop follows its plans after {[round(s, 2) for s in follow_s]}"
          f" s ({[round(1e3 * s, 1) for s in after_plan_s]} ms after its first plan); v / v_ref "
          f"before {np.round(ratio_before, 3)}, after {np.round(ratio, 3)}; settings round trip "
          f"ms {status['settings_round_trip_ms']}")
    assert np.all(np.abs(ratio - 1.0) < 0.1)  # not 1/1.5: solved for the commanded K_ref
    # the first plan is followed: the MPC needs no second solve
    assert max(after_plan_s) < 1.0
    # mostly the new process's start-up (the interpreter and its imports), on a shared
    # machine: the typical trial within 3 s; a bound on the worst that only a fault breaks
    assert max(follow_s) < 30.0
    judge_wall_clock(np.median(follow_s) < 3.0,
                     f"the loop followed a restarted MPC after {np.median(follow_s):.2f} s at the "
                     "median (< 3 s)")


def test_a_schedule_the_loop_drops_is_gone_from_the_mpc_too(system):
    system, tap = system
    tap.wait_state(lambda s: s["watchdog"] == "plan", 0.0, 60.0, "a first plan")
    # SPD over the 1 s the CLI is told to check, not from 1.1 s on: the loop drops it there
    ramp = {"kind": "ramp", "start": 600.0, "end": -600.0, "t0": 0.0, "t1": 2.2}
    sent = time.monotonic()
    _kref_set(system, "--schedule", json.dumps(ramp), "--check-span", "1.0")
    at, _ = tap.wait_state(lambda s: s["K_ref"][0, 0] < 590.0, sent, 10.0, "the ramp")
    at, _ = tap.wait_state(lambda s: s["K_ref"][0, 0] == 600.0, at, 10.0, "the drop")
    _, after = tap.wait_state(lambda s: s["watchdog"] == "plan", at, 20.0, "a plan again")
    loop, mpc = _statuses(system)
    assert loop["rejections"].get("kref:not_spd_at_runtime") == 1
    assert loop["kref_ids"] == [0] and mpc["kref_ids"] == [0]  # gone everywhere
    assert mpc["kref_version"] == loop["kref_version"] and mpc["loop"] == after["sender"]
    # past the limit a schedule is refused; the MPC holds what the loop holds (the starts
    # are within the loop's lead, and far enough not to start during the test)
    K = [700.0] * 6
    for k in range(MAX_SCHEDULES + 1):
        tap.session.put(P.key("fr3", "kref"), P.encode(
            "kref", seq=k + 1, t=0.0, sender="cli-many", start=after["t"] + 300.0 + k,
            schedule={"kind": "constant", "K": K}))
    time.sleep(1.5)
    loop, mpc = _statuses(system)
    assert loop["rejections"].get("kref:too_many") == 1
    assert len(loop["kref_ids"]) == MAX_SCHEDULES + 1 and mpc["kref_ids"] == loop["kref_ids"]
    # a sample whose settings could not be fetched in time is skipped, never solved stale
    # (how many depends on the machine's load): the MPC ends on the loop's version
    assert mpc["kref_version"] == loop["kref_version"]
