"""The loop's tick and its safety stop (services/loop/ticks.py).

In one process (a real zenoh session, the MuJoCo emulator, the compiled tick): a real error
inside the tick, a non-finite torque and a joint past its velocity limit each latch the stop;
the loop keeps its period, publishes, never raises, and recovers on ``cmd/recover``. Then the
three services as separate processes on the sim clock: forged plans put from another session
are refused and counted, never applied; a push from ``vicmpc force`` spins a joint past its
limit, the stop latches, the loop keeps publishing and ``vicmpc recover`` clears it.
"""

import json
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.loopcore import SOURCES
from vicmpc.common.safety import REFLEXES
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import Constant
from vicmpc.services.supervisor.cli import parser as cli_parser
from vicmpc.services.supervisor.link import Link
from vicmpc.services.supervisor.recorder import Recorder

from .support.closed_loop import NonFiniteStrategy
from .support.loop import in_process_loop
from .support.system import System

RATE_STEP = 1.0  # the FR3's torque-rate limit × the period [Nm]


def _run(loop, ticks):
    """Tick ``ticks`` times; the commands sent (ticks, n)."""
    sent = []
    for _ in range(ticks):
        loop.tick()
        sent.append(loop.plant_state.tau)
    return np.array(sent)


def _bad_reference():
    return Constant(np.diag([600.0, 600.0, -600.0, 80.0, 80.0, 80.0]))


def test_an_error_inside_the_tick_latches_the_stop_and_the_loop_runs_on():
    with in_process_loop() as loop:
        before = _run(loop, 30)
        loop.kref.reset(_bad_reference())  # the initial schedule (never dropped) fails ...
        loop.kref.add(0.0, _bad_reference())  # ... after this one is dropped at run time
        t0, seq0 = loop.plant_state.t, loop.seq
        stopped = _run(loop, 400)
        assert loop.safety.reason.startswith("error: GainError")
        assert loop.safety.t == pytest.approx(t0) and loop.safety.counts == {"error": 1}
        assert loop.rejections["kref:not_spd_at_runtime"] == 1
        assert loop.plant_state.t == pytest.approx(t0 + 0.4)  # every period stepped
        assert loop.seq == seq0 + 400  # and published
        taus = np.vstack([before, stopped])
        assert np.abs(np.diff(taus, axis=0)).max() <= RATE_STEP + 1e-9
        assert np.abs(loop.plant_state.qd).max() < 0.05  # damped to rest
        status = loop._safety_status()
        assert status["safety"] == loop.safety.reason and status["safety_stops"] == {"error": 1}
        loop.kref.reset(loop.scenario.schedule)  # what failed is gone: recover
        answer = loop._command("recover", {})
        assert answer["ok"] and answer["recovered"].startswith("error: GainError")
        assert loop.safety.reason == "" and answer["safety"] == ""
        after = _run(loop, 200)
        assert loop.safety.reason == "" and loop.strategy.name == "naive"
        assert np.abs(np.diff(np.vstack([stopped, after]), axis=0)).max() <= RATE_STEP + 1e-9
        assert loop._command("recover", {})["message"] == "no fault to recover from"


def test_each_tick_puts_its_own_state_sample_once_the_plant_has_its_command():
    with in_process_loop() as loop:
        states = loop.session.declare_subscriber(P.key(loop.robot, "state"),
                                                 zenoh.handlers.FifoChannel(256))
        seq0, before = loop.seq, []
        for _ in range(50):
            before.append((loop.plant_state.t, loop.plant_state.q.copy()))
            loop.tick()
            assert loop._outgoing is None  # put within its own tick, after the plant step
        deadline, samples = time.monotonic() + 5.0, []
        while len(samples) < 50 and time.monotonic() < deadline:
            sample = states.try_recv()
            if sample is None:
                time.sleep(0.01)
                continue
            samples.append(P.decode("state", sample.payload.to_bytes(), {"m": loop.m, "n": 7}))
        assert [s["seq"] for s in samples] == list(range(seq0 + 1, seq0 + 51))
        # each carries its tick's time and measured state, not the stepped plant's
        assert [s["t"] for s in samples] == [t for t, _ in before]
        assert all(np.array_equal(s["q"], q) for s, (_, q) in zip(samples, before, strict=True))


def test_a_non_finite_torque_for_k_ticks_latches_and_is_not_held_forever():
    with in_process_loop() as loop:
        _run(loop, 30)
        loop.plant.data.qvel[0] = 1.0  # moving: the stop's damping differs from what is held
        loop.plant_state = loop.plant.state()
        k = loop.scenario.safety.non_finite_ticks
        loop.core.strategy = NonFiniteStrategy()  # what the guard must not hold forever
        held = _run(loop, k)
        assert np.all(held == held[0])  # the guard held the last finite command...
        assert loop.safety.reason == f"non_finite_torque: {k} ticks in a row"
        stopped = _run(loop, 100)
        assert np.isfinite(stopped).all() and np.abs(stopped - held[0]).max() > 1.0
        assert np.abs(np.diff(stopped, axis=0)).max() <= RATE_STEP + 1e-9  # ...then the stop


def test_a_reset_while_a_sim_tick_waits_for_its_plan_ends_that_tick_only():
    """Sim clock, no MPC: the tick at a sample instant asks for its plan and answers commands
    while it waits. A cmd/reset among them starts a new run at once; the old run's tick
    neither waits out ``--sim-wait`` nor steps the new plant with the old state (which
    latched an error stop), nor counts a time-out in the new run."""
    with in_process_loop("--sim-wait", "20", clock="sim", strategy="mpc") as loop:
        replies = []

        def reset_soon():
            time.sleep(0.3)
            payload = msgpack.packb({"start": True}, use_bin_type=True)
            for answer in loop.session.get(P.key(loop.robot, "cmd/reset"), payload=payload,
                                           timeout=5.0):
                if answer.ok is not None:
                    replies.append(msgpack.unpackb(answer.ok.payload.to_bytes(), raw=False))

        asker = threading.Thread(target=reset_soon)
        asker.start()
        started = time.monotonic()
        loop.tick()
        waited = time.monotonic() - started
        asker.join()
        assert [r["ok"] for r in replies] == [True]
        assert waited < 5.0  # not the 20 s wait for a plan that the reset made moot
        assert loop.safety.reason == "" and loop.sim_timeouts == 0
        assert loop.k == 0 and loop.plant_state.t == 0.0  # the new run, not stepped yet


def test_the_tick_a_reset_cut_short_is_not_counted_in_the_new_run():
    """The same reset under ``run()``: the cut tick's time (its wait) is neither a tick nor an
    overrun nor a period of the new run, which is stopped and ticks no more."""
    with in_process_loop("--sim-wait", "20", clock="sim", strategy="mpc") as loop:

        def reset_then_shut_down():
            time.sleep(0.3)
            payload = msgpack.packb({"strategy": "naive"}, use_bin_type=True)
            list(loop.session.get(P.key(loop.robot, "cmd/reset"), payload=payload, timeout=5.0))
            time.sleep(0.3)
            loop.shutdown = True

        asker = threading.Thread(target=reset_then_shut_down)
        asker.start()
        loop.run()
        asker.join()
        assert loop.strategy_name == "naive" and not loop.running
        assert loop.tick_times.count == 0 and loop.periods.count == 0 and loop.overruns == 0


def test_a_joint_past_its_velocity_limit_stops_at_that_tick():
    with in_process_loop() as loop:
        _run(loop, 30)
        last = loop.plant_state.tau
        loop.plant.data.qvel[6] = 5.0  # over 0.9 × 5.26 rad/s
        loop.plant_state = loop.plant.state()
        loop.tick()
        assert loop.safety.reason.startswith("joint_velocity: joint 7")
        assert loop.safety.t == pytest.approx(loop.plant_state.t - 0.001)
        assert np.abs(loop.plant_state.tau - last).max() <= RATE_STEP + 1e-9


# -- the services as processes --------------------------------------------------------------
class _Supervisor:
    """The test's own zenoh session, as the CLI's: cmd/* replies, puts, and the recorder of
    ``vicmpc record`` collecting the loop's state samples into a trace."""

    def __init__(self, system, out):
        args = cli_parser().parse_args(["record", "--out", str(out), *system.zenoh_flags()])
        self.link = Link(args)
        self.recorder = Recorder(self.link)

    def run_until(self, t_end, timeout=180.0):
        """Run the loop to loop time ``t_end`` [s] (it stops itself there), recording."""
        self.link.loop_reply("start", {"until": t_end})
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.recorder.poll() == 0:
                config = self.link.loop_reply("config")
                if not config["running"] and config["t"] >= t_end:
                    break
                time.sleep(0.05)
        time.sleep(0.3)
        self.recorder.poll()
        return self.recorder.trace.arrays()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    system = System(tmp_path_factory.mktemp("ticks"), "sim")
    system.up()
    supervisor = None
    try:
        supervisor = _Supervisor(system, tmp_path_factory.mktemp("record"))
        yield system, supervisor
    finally:
        if supervisor is not None:
            supervisor.link.close()
        system.down()


def _loop(system):
    return system.status(wait=1.0)["status"]["loop"]


def _forgeries(t0, state_seq, v_ref, settings):
    """(reason expected, gains fields) of plans no optimiser of these settings returns."""
    N, m = settings.N, len(v_ref)
    plan = {"t0": t0, "dt": settings.T / N, "N": N, "m": m, "v": np.tile(v_ref, (N, 1)),
            "xi": np.full((N, m), 0.7), "found": True, "status": "Solve_Succeeded",
            "solver": "fast", "wall_s": 0.001, "iterations": 3, "cost": 0.0,
            "state_seq": state_seq}
    stiff = plan["v"].copy()
    stiff[:, :3] *= 150.0  # stable at 1 kHz, over 100 × v_ref
    return [
        ("dt", {**plan, "v": np.full((N, m), 1e9), "xi": np.full((N, m), 10.0), "dt": 1e6}),
        ("unstable", {**plan, "v": np.full((N, m), 1e9)}),
        ("v_bounds", {**plan, "v": stiff}),
        ("xi_bounds", {**plan, "xi": np.full((N, m), 10.0)}),
        ("horizon", {**plan, "N": 10, "v": plan["v"][:10], "xi": plan["xi"][:10]}),
        ("unknown_state", {**plan, "state_seq": state_seq + 10**6}),
    ]


def test_forged_plans_are_refused_counted_and_never_applied(live):
    system, supervisor = live
    settings = make_scenario("paper-fr3-contact").mpc
    before = supervisor.run_until(0.5)
    loop = _loop(system)
    assert loop["accepted"].get("gains", 0) > 0
    assert not [k for k in loop["rejections"] if k.startswith("gains:")]  # the MPC's all pass
    # the loop is stopped at its last sample: forge plans for it, from this session
    t0, seq, v_ref = float(before["t"][-1]), supervisor.recorder.last_seq, before["v_ref"][-1]
    for _, fields in _forgeries(t0, seq, v_ref, settings):
        supervisor.link.put("gains", t=t0, **fields)
    deadline = time.monotonic() + 20.0
    expected = {f"gains:{reason}": 1 for reason, _ in _forgeries(t0, seq, v_ref, settings)}
    while time.monotonic() < deadline:
        loop = _loop(system)
        if {k: v for k, v in loop["rejections"].items() if k.startswith("gains:")} == expected:
            break
    assert {k: v for k, v in loop["rejections"].items() if k.startswith("gains:")} == expected
    print("rejections:", json.dumps(loop["rejections"]))
    trace = supervisor.run_until(1.0)
    v, K = trace["v"], trace["K_d"]
    assert np.nanmax(v) <= settings.bounds.v_max and np.nanmax(trace["xi"]) <= 3.0
    assert np.linalg.eigvalsh(K).max() < 2000.0  # what the MPC applies: ≈ 700 N/m
    assert (trace["gain_source"][trace["t"] > 0.6] == SOURCES.index("plan")).any()
    assert not trace["safety"].any()


def test_a_push_past_the_velocity_limit_latches_the_stop_until_recover(live):
    system, supervisor = live
    scenario = make_scenario("paper-fr3-contact")
    t = float(supervisor.link.loop_reply("config")["t"])
    push_at = round(t + 0.2, 3)
    system.cli("force", "apply", "--wrench", "0", "0", "0", "0", "0", "30", "--duration", "0.3",
               "--at", str(push_at), *system.zenoh_flags())
    ticks = len(supervisor.recorder.trace)
    trace = supervisor.run_until(t + 1.5)
    loop = _loop(system)
    assert loop["safety"].startswith("joint_velocity: joint 7")
    assert loop["safety_stops"] == {"joint_velocity": 1} and loop["running"] is False
    new = {k: trace[k][ticks:] for k in ("t", "qd", "tau", "safety", "gain_source", "K_d")}
    limit = scenario.safety.velocity_fraction * scenario.robot.qd_max
    over = np.flatnonzero((np.abs(new["qd"]) > limit).any(axis=1))
    stopped = np.flatnonzero(new["safety"])
    assert len(over) and len(stopped) and stopped[0] == over[0]  # the tick that saw it stops
    assert np.all(new["safety"][stopped[0]:] == REFLEXES.index("joint_velocity"))
    assert np.all(new["gain_source"][stopped[0]:] == SOURCES.index("safety"))
    assert np.all(new["K_d"][stopped[0]:] == 0.0)
    assert new["t"][-1] == pytest.approx(t + 1.5)  # ran and published to the end, stopped
    assert np.abs(new["qd"][-1]).max() < 0.05  # damped to rest once the push ended
    steps = np.abs(np.diff(trace["tau"][ticks - 1:], axis=0)).max()
    assert steps <= RATE_STEP + 1e-9
    print(f"stop latched {1e3 * (new['t'][stopped[0]] - push_at):.0f} ms after the push at "
          f"the tick q̇ passed the limit; max |Δτ| per tick {steps:.3f} Nm")
    done = system.cli("recover", *system.zenoh_flags())
    answer = json.loads(done.stdout)
    assert answer["recovered"].startswith("joint_velocity") and answer["safety"] == ""
    assert _loop(system)["safety"] == ""
    ticks = len(supervisor.recorder.trace)
    after = supervisor.run_until(t + 2.0)
    assert not after["safety"][ticks:].any()
    assert not (after["gain_source"][ticks:] == SOURCES.index("safety")).any()
    assert np.abs(np.diff(after["tau"][ticks - 1:], axis=0)).max() <= RATE_STEP + 1e-9
    assert np.abs(after["qd"][ticks:]).max() < limit.min()


def test_a_baseline_that_reads_the_core_runs_on_after_a_recovery():
    """``cmd/recover`` makes the strategy afresh; the tank baseline reads the core's task
    state and passivity terms, so the new one is attached to the core (before, its first tick
    raised and latched an error stop)."""
    with in_process_loop(strategy="tank") as loop:
        _run(loop, 20)
        loop._latch("joint_velocity", "a stop for the test")
        _run(loop, 5)
        assert loop._command("recover", {})["ok"]
        _run(loop, 50)
        assert loop.safety.reason == ""
        assert dict(loop.safety.counts) == {"joint_velocity": 1}
        assert loop.core.gains.source == "tank"
