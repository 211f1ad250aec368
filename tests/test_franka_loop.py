"""The loop on a real FR3's protocol (services/loop/robot.py): ``vicmpc up --plant franka``.

The integration tests spawn the franka-sim server (its reflexes on, loopback) and then the
whole system with ``vicmpc up --plant franka --robot-ip <its address>``: loop, MPC and
supervisor as separate processes over zenoh on a free port, the loop driving the simulator
through pylibfranka at the robot's clock. Figures are printed (run pytest with -s); bounds
are generous, the machines are shared.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest

from vicmpc.common import protocol as P
from vicmpc.common.franka_types import FRANKA_TORQUE_RATE
from vicmpc.services.plant_flags import choose_clock

from .support.franka_sim import realtime_neighbours
from .support.system import System
from .support.zenoh_io import wait_matching

#: The most one command may differ from the robot's last at libfranka's rate target [Nm].
STEP_MAX = FRANKA_TORQUE_RATE * 1e-3


@pytest.mark.parametrize(("plant", "clock", "ip", "expected"), [
    ("mujoco", None, None, "realtime"), ("mujoco", "sim", None, "sim"),
    ("franka", None, "127.0.0.1", "robot"), ("franka", "realtime", "127.0.0.1", "robot"),
])
def test_the_plant_chooses_the_clock(plant, clock, ip, expected):
    assert choose_clock(plant, clock, ip) == expected


@pytest.mark.parametrize(("plant", "clock", "ip", "message"), [
    ("mujoco", "robot", None, "needs --plant franka"),
    ("franka", "sim", "127.0.0.1", "not --clock sim"),
    ("franka", None, None, "needs --robot-ip"),
])
def test_a_clock_the_plant_cannot_run_is_a_clear_error(plant, clock, ip, message):
    with pytest.raises(ValueError, match=message):
        choose_clock(plant, clock, ip)


def test_up_without_the_robots_address_says_what_to_add(tmp_path):
    done = subprocess.run([sys.executable, "-m", "vicmpc.services.supervisor.cli", "up",
                           "--plant", "franka", "--run-dir", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "needs --robot-ip" in done.stderr
    assert "Traceback" not in done.stderr


# -- against the simulator ------------------------------------------------------------------
class FrankaSystem(System):
    """``vicmpc up --plant franka`` on the simulator at ``host``.

    The loop runs at SCHED_FIFO 85 (where permitted): a robot's loop is its host's most
    urgent task, above the emulator loops' 80 that other suites run on a shared machine, below
    the simulator's 90 (it stands in for the robot's own controller).
    """

    def __init__(self, tmp_path, host):
        super().__init__(tmp_path, "realtime")
        self.host = host

    def up(self):
        try:
            self.cli("up", "--plant", "franka", "--robot-ip", self.host, "--realtime-config",
                     "ignore", "--rt-priority", "85", "--run-dir", str(self.run_dir),
                     "--listen", self.endpoint, *self.zenoh_flags())
        except BaseException:
            self.down()
            raise

    def loop(self, wait=0.8):
        return self.status(wait).get("status", {}).get("loop", {})

    def command(self, verb, args=None):
        """The loop's answer to cmd/<verb>."""
        with self.session() as session:
            for r in session.get(P.key("fr3", f"cmd/{verb}"),
                                 payload=msgpack.packb(args or {}), timeout=5.0):
                if r.ok is not None:
                    answer = msgpack.unpackb(r.ok.payload.to_bytes(), raw=False)
                    if "clock" in answer and answer.get("service") != "mpc":
                        return answer
        raise AssertionError(f"the loop did not answer cmd/{verb}\n{self.logs()}")

    def recover(self):
        """``vicmpc recover``'s output."""
        return json.loads(self.cli("recover", *self.zenoh_flags()).stdout)


class States:
    """State samples as they arrive: (wall time, t, fault, max |K_d|, seq), and the last."""

    def __init__(self, session):
        self.rows: list[tuple[float, float, str, float, int]] = []
        self.last: dict = {}
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(P.key("fr3", "state"), self._on)

    def _on(self, sample):
        msg = P.decode("state", sample.payload.to_bytes())
        with self._lock:
            self.rows.append((time.monotonic(), msg["t"], msg["fault"],
                              float(np.abs(msg["K_d"]).max()), msg["seq"]))
            self.last = msg

    def since(self, wall: float):
        with self._lock:
            return [r for r in self.rows if r[0] >= wall]


@pytest.fixture(scope="module")
def franka_up(franka_sim, tmp_path_factory):
    """The system up and running on the simulator.

    This process and the CLI it runs stay free to use the loop's CPU: at the normal scheduler
    they only take the time the loop (and its zenoh threads, SCHED_FIFO) leaves. Kept off it,
    the recorder shared one CPU with the simulator and the optimiser, and any other load made
    it drop a third of the state samples.

    A reflex before the loop's first command cannot be the loop's doing (nothing was sent):
    that one is recovered, once, and reported. Any reflex after a command fails the test.
    """
    system = FrankaSystem(tmp_path_factory.mktemp("franka-up"), franka_sim.host)
    system.up()
    try:
        loop = system.wait_for(lambda s: s["status"].get("loop", {}).get("running")
                               or s["status"].get("loop", {}).get("fault"), 60,
                               "the loop running on the simulator (or faulted)")["status"]["loop"]
        if loop["fault"] and loop["plant_guard"]["ticks"] == 0:
            print(f"\nreflex before the first command, recovered once: {loop['fault']}")
            system.recover()
            loop = system.wait_for(lambda s: s["status"].get("loop", {}).get("running"), 30,
                                   "the loop running after one recovery")["status"]["loop"]
        assert loop["fault"] is None, (f"a reflex at start-up: {loop}\nother realtime "
                                       f"processes: {realtime_neighbours()}\n{system.logs()}")
        # under a cold build cache the optimiser compiles its kernels first, gcc on both CPUs
        # for tens of seconds: the tests time the robot's cycles once it solves
        system.wait_for(lambda s: s["status"].get("mpc", {}).get("counts", {}).get("solves"),
                        300, "the MPC solving")
        _clear(system, "while the MPC built its kernels")
        yield system
    finally:
        system.down()


def _pushes(franka_sim, stop: threading.Event, started: float) -> None:
    """Scenario C's first two pushes (15 N along x from 1 s, −15 N along y from 19 s, 9 s
    each), on the simulated arm, timed from the run's start."""
    for at, force in ((1.0, (15, 0, 0)), (10.0, (0, 0, 0)), (19.0, (0, -15, 0)),
                      (28.0, (0, 0, 0))):
        if stop.wait(max(0.0, started + at - time.monotonic())):
            break
        franka_sim.push(force)
    franka_sim.push((0, 0, 0))


@pytest.mark.integration
@pytest.mark.robot_timing
def test_scenario_c_with_the_mpc_on_the_robot_clock(franka_up, franka_sim, tmp_path):
    _clear(franka_up, "left by an earlier test")
    out = tmp_path / "rec"
    duration = 31.0
    stop = threading.Event()
    run = subprocess.Popen(
        [sys.executable, "-m", "vicmpc.services.supervisor.cli", "scenario", "run",
         "paper-fr3-contact", "--duration", str(duration), "--record", str(out), "--no-plots",
         "--quiet", "--timeout", "30", *franka_up.zenoh_flags()],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pusher = threading.Thread(target=_pushes, args=(franka_sim, stop, time.monotonic() + 0.8))
    pusher.start()
    try:
        stdout, stderr = run.communicate(timeout=120)
    finally:
        stop.set()
        pusher.join()
    assert run.returncode == 0, (f"{stderr}\nloop {_why(franka_up.loop())}\nother realtime "
                                 f"processes: {realtime_neighbours()}\n{franka_up.logs()}")
    result = json.loads(stdout)
    loop = franka_up.loop()
    with np.load(out / "trace.npz") as data:
        trace = {k: data[k] for k in ("t", "x_err", "F_ext_hat", "K_d", "tau")}
    metrics = json.loads((out / "metrics.json").read_text())
    gaps = np.diff(trace["t"])
    late_in_trace = int(np.sum(np.maximum(np.round(gaps / 1e-3) - 1, 0)))
    pushed = (trace["t"] > 4.0) & (trace["t"] < 9.5)
    yielded = np.mean(trace["x_err"][pushed, 0])
    estimate = np.mean(trace["F_ext_hat"][pushed, 0])
    print(f"\nscenario C on franka-sim: {result['ticks']} ticks to t = {result['t_end']:.2f} s; "
          f"robot cycles {loop['robot_cycles']}, late {loop['robot_late']} (trace: "
          f"{late_in_trace}), longest gap {loop['robot_longest_gap_ms']:.0f} ms, robot's "
          f"success rate {loop['robot_success_rate']:.2f}; fault {loop['fault']}; error last "
          f"5 s {metrics['error_last_5s']}; push 15 N: x yielded {yielded * 1e3:.1f} mm, "
          f"F̂ {estimate:.1f} N; peak rate sent {loop['plant_peak_rate']:.0f} Nm/s, "
          f"|τ|/τ_max {loop['tau_peak_over_limit']:.2f}; first command − tau_J_d "
          f"{loop['start_step']:.3f} Nm; tick without the wait {loop['command_us']} µs; "
          f"solves {franka_up.status()['status']['mpc']['counts']}; rejections "
          f"{loop['rejections']}")
    assert loop["fault"] is None, f"other realtime processes: {realtime_neighbours()}"
    assert result["t_end"] >= 30.0 - 1e-6
    assert trace["t"][0] < 0.05, "the plant's time restarts at the first start after a reset"
    assert trace["t"][-1] - trace["t"][0] >= 29.0
    assert loop["robot_late"] < 0.05 * loop["robot_cycles"] and late_in_trace < 0.05 * len(gaps)
    assert loop["plant_peak_rate"] <= FRANKA_TORQUE_RATE + 1e-6
    assert loop["tau_peak_over_limit"] < 1.0 and loop["plant_guard"]["saturated"] == 0
    assert loop["start_step"] <= STEP_MAX + 1e-9
    assert loop["accepted"].get("gains", 0) > 100 and loop["watchdog"] in ("plan", "hold")
    assert loop["rejections"].get("wrench:not_emulated", 0) >= 1  # only the emulator pushes
    assert all(np.isfinite(v) for v in metrics["error_last_5s"].values())
    assert yielded > 0.005 and 5.0 < estimate < 25.0  # the simulator's push, seen by us


def _clear(system, when: str) -> None:
    """Recover, once and reported, a reflex the loop holds from before the test (``when``)."""
    loop = system.loop()
    if loop.get("fault"):
        print(f"\nreflex {when}, recovered before the test: {loop['fault']}")
        system.recover()


def _start(system) -> None:
    _clear(system, "left by an earlier test")
    answer = system.command("start")
    assert answer["ok"] and answer["running"], (
        f"start: {answer.get('message')!r}; loop {_why(system.loop())}")


def _why(loop: dict) -> dict:
    """What a failure message needs of the loop's status: whether and why it stopped."""
    return {key: loop.get(key) for key in ("t", "running", "fault", "safety", "safety_t",
                                           "safety_stops", "safety_errors", "watchdog",
                                           "robot_cycles", "robot_late", "rejections")}


@pytest.mark.integration
@pytest.mark.robot_timing
def test_a_stall_is_a_named_fault_and_recover_runs_again(franka_up):
    _start(franka_up)
    with franka_up.session() as session:
        states = States(session)
        time.sleep(1.0)
        assert states.since(0.0) and not any(r[2] for r in states.since(0.0))
        loop_pid = franka_up.pids()["loop"]
        os.kill(loop_pid, signal.SIGSTOP)
        time.sleep(0.1)
        os.kill(loop_pid, signal.SIGCONT)
        resumed = time.monotonic()
        deadline = resumed + 3.0
        while time.monotonic() < deadline and not any(r[2] for r in states.since(resumed)):
            time.sleep(0.005)
        faults = [r for r in states.since(resumed) if r[2]]
        assert faults, f"no fault reported\n{franka_up.logs()}"
        named_after = faults[0][0] - resumed
        time.sleep(0.5)
        after = states.since(faults[0][0] + 1e-9)
        quiet = franka_up.loop()
        time.sleep(0.5)
        still = franka_up.loop()
        asked = time.monotonic()
        refused = franka_up.command("start")  # the robot holds its reflex until a recovery
        refused_in = time.monotonic() - asked
        started = time.monotonic()
        answer = franka_up.recover()
        recovered_in = time.monotonic() - started
        time.sleep(1.0)
        running = [r for r in states.since(started + recovered_in) if not r[2]]
        status = franka_up.loop()
    ran = status["t"] - answer["t"]  # the loop's time [s] since it recovered: robot cycles
    print(f"\nstall 100 ms: '{faults[0][2]}' named {named_after * 1e3:.0f} ms after SIGCONT; "
          f"{len(after)} states after it; vicmpc recover took {recovered_in:.2f} s "
          f"(the loop's recovery {answer['recovery_s']:.2f} s), then {ran:.2f} s of loop "
          f"time and {len(running)} state samples heard in the next 1 s; a start before it "
          f"refused in {refused_in * 1e3:.0f} ms")
    assert "communication_constraints_violation" in faults[0][2]
    assert named_after < 0.5
    assert not after  # no tick, hence no command, after the fault
    assert quiet["plant_guard"]["ticks"] == still["plant_guard"]["ticks"] and not still["running"]
    assert not refused["ok"] and not refused["running"] and refused_in < 2.0, refused
    assert "communication_constraints_violation" in refused["message"]
    assert "vicmpc recover" in refused["message"]
    assert "communication_constraints_violation" in answer["recovered"]
    assert ran >= 0.9, f"the loop's time after the recovery: {ran} s; loop {_why(status)}"
    assert running and running[-1][1] > running[0][1]
    assert status["running"] and status["fault"] is None


@pytest.mark.integration
@pytest.mark.robot_timing
def test_a_bad_gains_torque_step_reaches_the_robot_only_as_a_ramp(franka_up, franka_sim):
    if not franka_up.loop()["running"]:
        _start(franka_up)
    before = franka_up.loop()
    mpc_pid = franka_up.pids()["mpc"]
    with franka_up.session() as session:
        states = States(session)
        gains = session.declare_publisher(P.key("fr3", "gains"))
        franka_sim.push((20.0, 0.0, 0.0))  # an error for a stiffer gain to act on (~3 cm)
        time.sleep(1.0)
        os.kill(mpc_pid, signal.SIGSTOP)  # its plans would replace ours at once
        try:
            time.sleep(0.1)
            sender = f"bad-gain-{os.getpid()}"

            def bad_plan(seq: int, state_seq: int, t0: float, v: np.ndarray) -> bytes:
                return P.encode(
                    "gains", seq=seq, t=t0, sender=sender, t0=t0, dt=1 / 30, N=30, m=6,
                    v=np.tile(v, (30, 1)),
                    xi=np.full((30, 6), 0.7), found=True, status="bad", solver="test",
                    wall_s=0.0, iterations=0, cost=0.0, state_seq=state_seq)
            # solved for no state the loop sent: refused on arrival
            v = np.array([8e3, 8e3, 8e3, 400.0, 400.0, 400.0])  # ~13x scenario C's K
            wait_matching(gains)
            gains.put(bad_plan(1, 0, states.since(0.0)[-1][1], v))
            time.sleep(0.2)
            unbound_K = max(r[3] for r in states.since(0.0))
            # 4x the latest state's v_ref: inside the optimiser's box (up to 100x) and the
            # loop's K_max (5000 N/m, scenario C's K_ref 600 N/m), so followed, its step guarded
            for attempt in range(2, 7):  # a plan solved for a later state may be held
                last = states.last
                gains.put(bad_plan(attempt, last["seq"], last["t"], 4.0 * last["v_ref"]))
                time.sleep(0.1)
                if states.rows[-1][3] > 2 * unbound_K:
                    break
            time.sleep(0.3)
        finally:
            os.kill(mpc_pid, signal.SIGCONT)
            franka_sim.push((0.0, 0.0, 0.0))
        time.sleep(1.0)
        peak_K = max(r[3] for r in states.since(0.0))
    after = franka_up.loop()
    limited = after["guard"]["rate_limited"] - before["guard"]["rate_limited"]
    unknown = (after["rejections"].get("gains:unknown_state", 0)
               - before["rejections"].get("gains:unknown_state", 0))
    print(f"\nbad gain: unbound plan refused {unknown}x (K_d up to {unbound_K:.0f} meanwhile); "
          f"bound, sent {attempt - 1}x: K_d up to {peak_K:.0f}; accepted "
          f"{ {k: n - before['accepted'].get(k, 0) for k, n in after['accepted'].items()} }; "
          f"the loop's guard rate-limited {limited} ticks, "
          f"the plant's {after['plant_guard']['rate_limited']} in all; peak rate sent "
          f"{after['plant_peak_rate']:.0f} Nm/s; fault {after['fault']}; rejections "
          f"{ {k: n - before['rejections'].get(k, 0) for k, n in after['rejections'].items()} }")
    assert unknown >= 1 and unbound_K < 2e3, after["rejections"]  # never applied
    assert peak_K > 2 * unbound_K  # the bad plan was followed
    assert limited > 0  # it asked for a step, the guard ramped it
    assert after["fault"] is None and after["running"]  # no controller_torque_discontinuity
    assert after["plant_peak_rate"] <= FRANKA_TORQUE_RATE + 1e-6
