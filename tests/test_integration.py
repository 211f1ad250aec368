"""Integration tests: the three services as separate OS processes over real zenoh sessions.

Each test brings the system up with ``vicmpc up`` on its own loopback port and takes it down
afterwards. Wall-clock figures are printed (run pytest with -s to see them) and only
generous bounds are asserted: the machines are shared.
"""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest

from vicmpc.common import protocol as P
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.simulator import run
from vicmpc.services.mpc.arguments import REST

from .support.system import System, free_port
from .support.wall_clock import judge_wall_clock

pytestmark = pytest.mark.integration


@contextlib.contextmanager
def running(tmp_path, clock, *up_flags):
    system = System(tmp_path, clock, *up_flags)
    system.up()
    try:
        yield system
    finally:
        system.down()


@pytest.fixture
def realtime(tmp_path):
    with running(tmp_path, "realtime") as system:
        yield system


@pytest.fixture
def simclock(tmp_path):
    with running(tmp_path, "sim") as system:
        yield system


def _loop(status):
    return status["status"].get("loop", {})


def test_sim_clock_over_zenoh_reproduces_the_in_process_run(simclock, tmp_path):
    out = tmp_path / "rec"
    duration = 2.0  # includes the first push (from 1 s)
    simclock.cli("scenario", "run", "paper-fr3-contact", "--duration", str(duration),
                 "--record", str(out), "--no-plots", "--quiet", "--timeout", "60",
                 *simclock.zenoh_flags())
    with np.load(out / "trace.npz") as data:
        recorded = {k: data[k] for k in data.files}
    local = run(make_scenario("paper-fr3-contact"), "mpc", duration=duration).trace
    assert len(recorded["t"]) == len(local["t"])
    for name in ("x_err", "xd_err", "K_d", "D_d", "tau", "F_ext", "F_ext_hat", "q"):
        assert np.abs(recorded[name] - local[name]).max() <= 1e-9, name
    assert np.array_equal(recorded["solve_t"], local["solve_t"])
    assert np.any(recorded["F_ext"][:, 0] > 10.0)  # the push arrived over zenoh
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["info"]["missing_samples"] == 0


def test_realtime_loop_with_mpc(realtime):
    # the watchdog is "plan" whenever a found plan is less than T old; on a loaded machine
    # many solves can be late (counted, not applied), so wait for a moment when it follows one
    status = realtime.wait_for(
        lambda s: _loop(s).get("t", 0) > 10.0 and _loop(s).get("watchdog") == "plan", 90,
        "10 s of loop time with the loop following a plan")
    loop, mpc = _loop(status), status["status"]["mpc"]
    miss_rate = loop["misses"] / max(loop["ticks"], 1)
    print(f"\nrealtime 10 s: ticks {loop['ticks']}, misses {loop['misses']} "
          f"({100 * miss_rate:.2f} %), overruns {loop['overruns']}, scheduling "
          f"{loop['scheduling']}\n tick µs {loop['tick_us']}\n period µs {loop['period_us']}\n"
          f" state→gains ms {loop['state_to_gains_ms']}\n solve ms {mpc['solve_ms']}, "
          f"counts {mpc['counts']}")
    assert all(status["alive"].values())
    assert loop["running"] and mpc["counts"]["found"] > 0
    assert loop["accepted"].get("gains", 0) > 10
    assert loop["state_to_gains_ms"]["p50"] < 1000.0
    # the whole run's percentiles cover more ticks than the recent ones, in order
    run, recent = loop["tick_us"]["run"], loop["tick_us"]
    assert run["count"] == recent["count"] > 4096
    assert 0 < run["p50"] <= run["p99"] <= run["p999"] <= run["max"]
    assert run["max"] >= recent["max"]
    # the command is reached within each tick (the state sample is put after it)
    command = loop["command_us"]["run"]
    assert command["count"] == run["count"] and 0 < command["p50"] <= run["p50"]
    assert command["max"] <= run["max"]
    assert loop["tau_peak_over_limit"] < 1.0  # the law never asked for a saturated torque
    assert loop["guard"]["saturated"] == 0 and loop["guard"]["non_finite"] == 0
    assert loop["rejections"].get("gains:replay", 0) == 0
    # solve starts at least --period apart (the default), so its CPU mostly rests
    assert mpc["period"] == REST > 0
    assert mpc["counts"]["solves"] <= (loop["t"] + 1.0) / REST
    assert loop["warm_caches"] is True  # the default --spin leaves room for warming the caches
    judge_wall_clock(miss_rate < 0.2, f"{100 * miss_rate:.1f} % of the slots missed (< 20 %)")


def test_a_multistart_mpc_hands_on_each_solves_first_plan_then_a_cheaper_one(tmp_path):
    """``fast-multistart`` on the realtime clock, in scenario B's transient (its solves
    iterate): a solve's first plan goes to the loop at once, the solve's own only where it is
    cheaper, and the loop refuses none of them. How many are cheaper varies from run to run
    (a few, or none), and the two services' counts start at a reset each gets in either
    order (and the last plan may follow the last status): no count is asserted equal here;
    ``tests/test_mpc_solving.py``, ``test_inbox.py`` and ``test_strategies.py`` pin those
    rules."""
    with running(tmp_path, "realtime", "--solver", "fast-multistart") as system:
        system.cli("scenario", "run", "paper-fr3", "--duration", "2", "--quiet", "--timeout",
                   "60", *system.zenoh_flags())
        status = system.status()
    loop, mpc = _loop(status), status["status"]["mpc"]
    counts = mpc["counts"]
    print(f"\nmulti-start: counts {counts}\n first plan ms {mpc['first_plan_ms']['run']}\n "
          f"solve ms {mpc['solve_ms']['run']}\n state→gains ms {loop['state_to_gains_ms']}")
    assert mpc["solver"] == "fast-multistart"
    # solves that went on handed their first plan on before their end (an early plan); that
    # one comes at once is test_mpc_solving's (a comparison of p99s here was one solve's: the
    # slowest, 56–59 ms, a single start whose first plan is its end)
    assert counts["early_plans"] > 0
    # a stall of the machine can cost a solve its deadline (counted, published not found)
    assert counts["found"] >= 0.9 * counts["solves"]
    # a replacement for an instant (held or followed) is a cheaper plan; none is refused
    assert loop["accepted"].get("gains_same_instant", 0) <= counts.get("improved_plans", 0)
    assert loop["rejections"].get("gains:older", 0) == 0
    assert loop["rejections"].get("gains:other_sender", 0) == 0
    # the reset before the run renumbers no plan: none is refused as a replay
    assert loop["rejections"].get("gains:replay", 0) == 0


def test_mpc_killed_loop_holds_then_resumes_with_a_restarted_mpc(realtime):
    realtime.wait_for(lambda s: _loop(s).get("watchdog") == "plan", 60, "a first plan")
    os.kill(realtime.pids()["mpc"], signal.SIGKILL)
    killed_at = _loop(realtime.status(wait=0.6))["t"]
    status = realtime.wait_for(lambda s: _loop(s).get("watchdog") == "hold", 10,
                               "the watchdog to hold")
    loop = _loop(status)
    # the plan covers T = 1 s from its t_j; the loop holds within that (plus a status period)
    assert loop["t"] - killed_at < 3.0
    assert not status["alive"]["mpc"] and loop["running"]
    # holding constant gains is gentle: no torque ever reached a limit, none was non-finite
    assert loop["tau_peak_over_limit"] < 1.0
    assert loop["guard"]["saturated"] == 0 and loop["guard"]["non_finite"] == 0
    accepted = loop["accepted"]["gains"]
    restarted = subprocess.Popen(
        [sys.executable, "-m", "vicmpc.services.mpc.main", *realtime.zenoh_flags()],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        status = realtime.wait_for(
            lambda s: _loop(s).get("watchdog") == "plan"
            and _loop(s)["accepted"]["gains"] > accepted, 60, "the restarted MPC's plan")
        assert _loop(status)["t"] > loop["t"]
    finally:
        restarted.terminate()
        restarted.wait(10)


def test_supervisor_processes_killed_do_not_affect_the_loop(realtime, tmp_path):
    realtime.wait_for(lambda s: _loop(s).get("watchdog") == "plan", 60, "a first plan")
    recorder = subprocess.Popen(
        [sys.executable, "-m", "vicmpc.services.supervisor.cli", "record", "--out",
         str(tmp_path / "rec"), "--duration", "30", *realtime.zenoh_flags()],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(2.0)
    before = _loop(realtime.status())
    recorder.send_signal(signal.SIGKILL)
    recorder.wait(10)
    os.kill(realtime.pids()["supervisor"], signal.SIGKILL)
    time.sleep(2.0)
    after = realtime.status()
    loop = _loop(after)
    assert not after["alive"]["supervisor"]
    assert loop["running"] and loop["t"] > before["t"] + 1.0
    assert loop["watchdog"] == "plan"
    misses, ticks = loop["misses"] - before["misses"], loop["ticks"] - before["ticks"]
    judge_wall_clock(misses < 0.2 * ticks, f"{misses} of {ticks} slots missed (< 20 %)")


def test_malformed_samples_are_rejected_and_counted(realtime):
    realtime.wait_for(lambda s: _loop(s).get("watchdog") == "plan", 60, "a first plan")
    session = realtime.session()
    try:
        time.sleep(1.0)
        good_gains = {"t0": 0.0, "dt": 1 / 30, "N": 30, "m": 6, "v": np.ones((30, 6)),
                      "xi": np.ones((30, 6)), "found": True, "status": "x", "solver": "x",
                      "wall_s": 0.0, "iterations": 1, "cost": 0.0, "state_seq": 0}
        bad = {
            "gains": [
                b"\xc1 not msgpack",
                msgpack.packb({"schema": 99, "seq": 1, "t": 0.0, "sender": "evil"}),
                P.encode("gains", seq=1, t=0.0, sender="evil",
                         **{**good_gains, "v": np.full((30, 6), np.nan)}),
                P.encode("gains", seq=2, t=0.0, sender="evil",
                         **{**good_gains, "v": np.ones((29, 6))}),
                P.encode("gains", seq=3, t=0.0, sender="evil",
                         **{**good_gains, "v": -np.ones((30, 6))}),
                P.encode("gains", seq=4, t=0.0, sender="evil", **{**good_gains, "t0": 1e9}),
            ],
            "kref": [
                b"\x00\x01",
                P.encode("kref", seq=1, t=0.0, sender="evil", start=0.0,
                         schedule={"kind": "constant", "K": [-1.0] * 6}),
                P.encode("kref", seq=2, t=0.0, sender="evil", start=0.0,
                         schedule={"kind": "constant", "K": [1.0] * 5}),
            ],
            "wrench": [
                b"",
                P.encode("wrench", seq=1, t=0.0, sender="evil", wrench=[1e6, 0, 0, 0, 0, 0],
                         frame="world", start=0.0, duration=1.0),
                P.encode("wrench", seq=2, t=0.0, sender="evil", wrench=[np.nan] * 6,
                         frame="world", start=0.0, duration=1.0),
            ],
        }
        # a replayed sample: the same valid wrench twice
        replay = P.encode("wrench", seq=10, t=0.0, sender="replayer", wrench=[0.1] + [0] * 5,
                          frame="world", start=0.0, duration=0.01)
        for name, payloads in bad.items():
            for payload in payloads:
                session.put(P.key("fr3", name), payload)
                time.sleep(0.05)
        session.put(P.key("fr3", "wrench"), replay)
        time.sleep(0.05)
        session.put(P.key("fr3", "wrench"), replay)
        replies = list(session.get(P.key("fr3", "cmd/strategy"), payload=b"\xc1",
                                   timeout=5.0))
        assert replies and replies[0].ok is not None
        assert msgpack.unpackb(replies[0].ok.payload.to_bytes())["ok"] is False
        # the MPC keeps only the newest state: pause the loop so the bad ones are the newest
        list(session.get(P.key("fr3", "cmd/stop"), timeout=5.0))
        time.sleep(0.3)
        for payload in (b"garbage", P.encode("state", seq=1, t=0.0, sender="evil", m=6, n=7)):
            session.put(P.key("fr3", "state"), payload)
            time.sleep(0.4)
        list(session.get(P.key("fr3", "cmd/start"), timeout=5.0))
    finally:
        session.close()
    time.sleep(1.5)
    status = realtime.status()
    loop, mpc = _loop(status), status["status"]["mpc"]
    rejected = loop["rejections"]
    print("\nloop rejections", rejected, "\nmpc rejections", mpc["rejections"])
    assert sum(v for k, v in rejected.items() if k.startswith("gains:")) >= 6
    assert sum(v for k, v in rejected.items() if k.startswith("kref:")) >= 3
    assert sum(v for k, v in rejected.items() if k.startswith("wrench:")) >= 4
    assert rejected.get("wrench:replay", 0) == 1
    assert sum(v for k, v in mpc["rejections"].items() if k.startswith("state:")) >= 2
    assert loop["running"] and loop["watchdog"] == "plan" and loop["fault"] is None


def test_multi_host_topology_through_a_router(tmp_path):
    """A router (a zenoh-python session in router mode) with every service as its client."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    flags = ["--mode", "client", "--connect", endpoint]
    py = sys.executable
    router = subprocess.Popen([py, "-m", "vicmpc.services.supervisor.cli", "router",
                               "--listen", endpoint], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    time.sleep(1.0)
    services = [subprocess.Popen([py, "-m", f"vicmpc.services.{name}.main", *flags],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                for name in ("loop", "mpc")]
    try:
        deadline = time.monotonic() + 60
        status = {}
        while time.monotonic() < deadline:
            done = subprocess.run([py, "-m", "vicmpc.services.supervisor.cli", "status",
                                   "--json", "--wait", "0.8", *flags],
                                  capture_output=True, text=True, timeout=60)
            status = json.loads(done.stdout)
            if status["status"].get("loop", {}).get("watchdog") == "plan":
                break
        assert status["alive"]["loop"] and status["alive"]["mpc"]
        assert status["status"]["loop"]["watchdog"] == "plan"
    finally:
        for process in [*services, router]:
            process.terminate()
        for process in [*services, router]:
            process.wait(15)
