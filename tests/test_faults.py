"""Process faults of the running system, and a network partition, as an operator meets them.

One realtime system (``vicmpc up --clock realtime``, three processes on a loopback port of its
own) takes, in order: the MPC stopped (SIGSTOP) for 3 s and continued; the supervisor killed
(SIGKILL) and restarted; a schedule change, then the MPC killed and restarted; the loop killed
and restarted. Restarts are ``vicmpc up --services NAME`` on the same run directory, as an operator
(or systemd) would. A read-back of every state sample (:class:`support.zenoh_io.StateWatch`)
times the watchdog: time to hold after the fault, time to follow plans again. The partition
test puts the loop in one network namespace and the MPC in another and takes their veth down
for 2 s.

Times are printed (pytest -s); what is asserted is what the design promises in loop time (the
watchdog holds once the newest plan is older than the plan age) and generous wall-clock bounds.
"""

import collections
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import evaluate

from .support import REPO
from .support.hosts import CELL_ADDRESS
from .support.system import System, ended, wait_json
from .support.zenoh_io import StateWatch

pytestmark = pytest.mark.integration

SCENARIO = make_scenario("paper-fr3-contact")
T = SCENARIO.mpc.T  # the default plan age
STOP_S = 3.0
#: Longest the test's zenoh links may lag the loop's [s] (seen: 7 ms): a state sample heard
#: this long after a moment was sent after it.
LINK_LAG = 0.02
#: How much newer [s] than the newest plan this test heard the loop's may be after a SIGKILL:
#: a plan put as the kill lands can reach the loop and not this session (its fan-out cut),
#: one solve later (the MPC rests 5 ms between solve starts by default).
KILL_RACE = 0.01
#: How close to 1 the median v/v_ref of the first plans followed after a restart must be
#: (plans solved for another K_ref than the loop's give the ratio of the two: 1/1.5 here).
RATIO_TOLERANCE = 0.15


class Faults:
    """The system under test, its read-back, and the plans and tokens heard."""

    def __init__(self, system: System):
        self.system = system
        self.session = system.session()
        self.watch = StateWatch(self.session)
        self.plans: list[tuple[float, float, str, float]] = []  # wall, t0, sender, loop t
        self.tokens: list[tuple[float, str, bool]] = []  # wall, service, put
        self._subs = [
            self.session.declare_subscriber(P.key("fr3", "gains"), self._on_plan),
            self.session.liveliness().declare_subscriber(P.key("fr3", "alive/*"),
                                                         self._on_token),
        ]

    def _on_plan(self, sample) -> None:
        body = P.unpack(sample.payload.to_bytes())
        latest = self.watch.latest
        self.plans.append((time.monotonic(), body["t0"], body["sender"],
                           latest["t"] if latest else 0.0))

    def _on_token(self, sample) -> None:
        self.tokens.append((time.monotonic(), str(sample.key_expr).rsplit("/", 1)[-1],
                            sample.kind == zenoh.SampleKind.PUT))

    def token(self, service: str, since: float, timeout: float = 60.0) -> float:
        """The wall time the service's liveliness token appeared after ``since``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for wall, name, put in list(self.tokens):
                if name == service and put and wall > since:
                    return wall
            time.sleep(0.02)
        raise AssertionError(f"no {service} token after {since}: {self.tokens[-5:]}\n"
                             f"{self.system.logs()}")

    def last_t0(self, sender: str, before: float) -> float:
        """The newest t_j [s] of the plans from ``sender`` heard before wall time ``before``."""
        return max(t0 for wall, t0, who, _ in self.plans if who == sender and wall < before)

    def newest_t0_for(self, sender: str, t: float) -> float:
        """The newest t_j [s] of the plans from ``sender`` solved for a state at or before
        loop time ``t``, heard at any time (a plan in flight at a SIGSTOP arrives after the
        SIGCONT, and may have reached the loop before it)."""
        return max(t0 for _, t0, who, _ in self.plans if who == sender and t0 <= t + 1e-9)

    def loop_time_after(self, wall: float) -> float:
        """The loop time [s] of the first state sample heard after wall time ``wall``."""
        return self.watch.wait(lambda row: True, 10.0, "a state sample", since=wall)[2]

    def kill(self, service: str) -> float:
        """SIGKILL the service; returns the wall time of the kill once the process has ended
        (a loop's locked memory takes a while to go)."""
        pid, killed_at = self.system.pids()[service], time.monotonic()
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 30.0
        while not ended(pid) and time.monotonic() < deadline:
            time.sleep(0.02)
        return killed_at

    def restart(self, service: str) -> None:
        """``vicmpc up --services SERVICE`` on the system's run directory."""
        s = self.system
        s.cli("up", "--clock", s.clock, "--run-dir", str(s.run_dir), "--services", service,
              "--listen", s.endpoint, *s.zenoh_flags())

    def following(self, since: float, timeout: float = 60.0, sender: str | None = None):
        """The first state row after wall time ``since`` whose watchdog follows a plan."""
        return self.watch.wait(lambda r: r[3] == "plan" and (sender is None or r[6] == sender),
                               timeout, "the loop following a plan", since=since)

    def holding(self, since: float, timeout: float = 30.0):
        """The first state row after wall time ``since`` whose watchdog holds."""
        return self.watch.wait(lambda r: r[3] == "hold", timeout, "the watchdog holding",
                               since=since)

    def ratio(self, since: float, samples: int = 200) -> float:
        """The median v/v_ref of the first ``samples`` plan samples followed after wall time
        ``since`` (waiting up to 30 s for them: on a busy machine plans come late)."""
        deadline = time.monotonic() + 30.0
        while True:
            a = self.watch.arrays(SCENARIO.task.m, SCENARIO.robot.n, since=since)
            plan = np.flatnonzero(a["source"] == "plan")[:samples]
            if len(plan) == samples or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert len(plan) > 10, f"{len(plan)} plan samples heard: too few to compare with v_ref"
        return float(np.median(a["v"][plan] / a["v_ref"][plan]))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.watch.close()
        self.session.close()


@pytest.fixture(scope="module")
def faults(tmp_path_factory):
    system = System(tmp_path_factory.mktemp("faults"), "realtime")
    system.up()
    f = Faults(system)
    try:
        f.following(0.0, timeout=90)
        yield f
    finally:
        f.close()
        system.down()


def _status(system: System) -> dict:
    return system.wait_for(lambda s: "loop" in s["status"], 20, "the loop's status")["status"]


def test_a_stopped_mpc_s_late_plans_are_not_applied_and_it_resumes(faults):
    system, mpc = faults.system, faults.system.pids()["mpc"]
    before = _status(system)["loop"]["rejections"]
    stopped_at = time.monotonic()
    os.kill(mpc, signal.SIGSTOP)
    try:
        hold = faults.holding(stopped_at)
        time.sleep(max(0.0, stopped_at + STOP_S - time.monotonic()))
    finally:
        os.kill(mpc, signal.SIGCONT)
    continued = time.monotonic()
    resumed = faults.following(continued)
    time.sleep(1.0)  # the late plans have arrived
    # The loop held once its newest plan ran out, at hold[2] = its t_j + T: plans the test heard
    # late but up to that t_j reached the loop in time (each link flushes on its own).
    held_t0 = hold[2] - T
    late = [p for p in faults.plans
            if p[0] > continued and p[1] > held_t0 + 5e-4 and p[3] - p[1] > T + 0.2]
    after = _status(system)["loop"]
    while late and after["t"] < late[-1][3] + 0.1 and time.monotonic() < continued + 10.0:
        after = _status(system)["loop"]  # one published after the last late plan came
    heard = faults.watch.arrays(SCENARIO.task.m, SCENARIO.robot.n, since=stopped_at)
    stopped = heard["wall"] <= continued
    stale = after["rejections"].get("gains:stale", 0) - before.get("gains:stale", 0)
    refused = {k: n - before.get(k, 0) for k, n in after["rejections"].items()
               if k.startswith("gains:") and n > before.get(k, 0)}
    replay = refused.get("gains:replay", 0)
    # its newest plan solved before the stop: for a state no later than the stop's loop time
    # (a state heard LINK_LAG after the stop was sent after it)
    t0 = faults.newest_t0_for(f"mpc-{mpc}", faults.loop_time_after(stopped_at + LINK_LAG))
    followed = heard["t"][stopped & (heard["watchdog"] == "plan")]
    print(f"\nSIGSTOP {STOP_S} s: hold {hold[0] - stopped_at:.2f} s wall after the stop, "
          f"{hold[2] - t0:.3f} s loop time after the newest t_j of a plan for a state up to "
          f"{LINK_LAG} s after it; plans again "
          f"{resumed[0] - continued:.2f} s after SIGCONT; late plans heard {len(late)}, "
          f"gains refused {refused}")
    ran_out = t0 + T + 0.002 + 1e-9  # the loop's clock sums 1 ms steps: allow their round-off
    assert hold[2] <= ran_out  # once the newest plan, solved before the stop, ran out
    # while stopped, only plans solved before the stop, within their age (a busy machine
    # delivers some late), and then the hold
    assert (followed <= ran_out).all() and heard["watchdog"][stopped][-1] == "hold"
    # each late plan refused and counted: as stale, or as a replay (the sender's sequence is
    # checked before the age)
    assert stale > 0 and stale + replay >= len(late), refused
    assert after["running"] and after["fault"] is None


def test_killing_the_supervisor_leaves_the_loop_following(faults):
    system = faults.system
    time.sleep(2.0)
    killed_at = faults.kill("supervisor")
    time.sleep(max(0.0, killed_at + 2.0 - time.monotonic()))
    status = system.status()
    heard = faults.watch.arrays(SCENARIO.task.m, SCENARIO.robot.n, since=killed_at - 2.0)
    before, after = heard["wall"] < killed_at, heard["wall"] <= killed_at + 2.0
    after &= ~before
    share = {name: float(np.mean(heard["watchdog"][when] == "plan"))
             for name, when in (("before", before), ("after", after))}
    print(f"\nsupervisor killed: state samples 2 s before / after {before.sum()} / "
          f"{after.sum()}, share following a plan {share}")
    assert not status["alive"]["supervisor"] and status["alive"]["loop"]
    assert after.sum() >= 0.8 * before.sum() > 0  # the loop runs on, and follows plans
    faults.following(killed_at)  # (how much of the time varies with the machine's load)
    faults.restart("supervisor")
    assert system.status()["alive"]["supervisor"]


def test_a_restarted_mpc_follows_the_loop_s_schedule_within_3_s(faults):
    system = faults.system
    K = 1.5 * np.diag(evaluate(SCENARIO.schedule, 0.0))
    system.cli("kref", "set", "--diag", *map(str, K), "--in", "0", *system.zenoh_flags())
    changed = time.monotonic()
    faults.watch.wait(lambda r: r[0] > changed, 10, "a state sample")
    time.sleep(1.5)  # the MPC solves for the new schedule
    killed = f"mpc-{system.pids()['mpc']}"
    killed_at = faults.kill("mpc")
    hold = faults.holding(killed_at)
    t0 = faults.last_t0(killed, hold[0])
    faults.restart("mpc")
    up = faults.token("mpc", killed_at)
    resumed = faults.following(up, timeout=30)
    ratio = faults.ratio(resumed[0])
    K_ref = np.diagonal(faults.watch.arrays(SCENARIO.task.m, SCENARIO.robot.n,
                                            since=resumed[0])["K_ref"][0])
    print(f"\nMPC killed after kref set: hold {hold[0] - killed_at:.2f} s wall after the "
          f"kill ({hold[2] - t0:.3f} s loop time after the newest plan's t_j); restarted MPC's "
          f"token → plans followed "
          f"{resumed[0] - up:.2f} s; median v/v_ref {ratio:.3f}; the loop's K_ref {K_ref}")
    assert hold[2] <= t0 + T + KILL_RACE + 0.002 + 1e-9
    assert np.allclose(K_ref, K)  # the schedule set before the kill is the loop's
    assert resumed[0] - up <= 3.0
    assert abs(ratio - 1.0) <= RATIO_TOLERANCE  # solved for the loop's K_ref


def test_a_restarted_loop_is_followed_by_the_mpc(faults):
    system = faults.system
    old = f"loop-{system.pids()['loop']}"
    killed_at = faults.kill("loop")
    faults.restart("loop")
    up = faults.token("loop", killed_at)
    new = f"loop-{system.pids()['loop']}"
    resumed = faults.following(up, timeout=60, sender=new)
    ratio = faults.ratio(resumed[0])
    status = _status(system)
    print(f"\nloop killed and restarted: token {up - killed_at:.2f} s after the kill, plans "
          f"followed {resumed[0] - up:.2f} s after the new loop's token; median v/v_ref "
          f"{ratio:.3f}")
    assert new != old and status["loop"]["running"] and status["loop"]["fault"] is None
    assert resumed[0] - up <= 15.0
    assert abs(ratio - 1.0) <= RATIO_TOLERANCE  # for the new loop's K_ref (the scenario's)


# -- a network partition between two namespaces ---------------------------------------------

CLI = [sys.executable, "-m", "vicmpc.services.supervisor.cli"]
LOOP_ENDPOINT = f"tcp/{CELL_ADDRESS}:7447"  # fixed ports: the namespaces are the test's own
OBSERVER_ENDPOINT = "tcp/127.0.0.1:7448"  # the cell's own loopback: heard through the cut
LEASE_MS = 1000
#: Every process is a peer with a 1 s lease (zenoh's default: 10 s) that retries its
#: connections every 0.2–1 s once the lease has run out.
PEER_CONFIG = ("{mode: 'peer', scouting: {multicast: {enabled: false}}, "
               f"transport: {{link: {{tx: {{lease: {LEASE_MS}}}}}}}, "
               "connect: {retry: {period_init_ms: 200, period_max_ms: 1000, "
               "period_increase_factor: 2}}}")


def record(out: str, endpoint: str) -> None:
    """Run in the loop's namespace: every state sample's (wall time, loop time, watchdog) and
    every status/loop sample's (wall time, misses, longest tick [µs]) until SIGTERM, into
    ``out`` as JSON; ``out``.now holds the newest row and the loop's speed."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    session = zenoh.open(config)
    ring = session.declare_subscriber(P.key("fr3", "state"), zenoh.handlers.RingChannel(1 << 16))
    status = session.declare_subscriber(P.key("fr3", "status/loop"),
                                        zenoh.handlers.RingChannel(256))
    rows: list[list] = []
    statuses: list[list] = []
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    next_progress = time.time()
    while not stop["now"]:
        while (sample := ring.try_recv()) is not None:
            body = P.unpack(sample.payload.to_bytes())
            rows.append([time.time(), body["t"], body["watchdog"]])
        while (sample := status.try_recv()) is not None:
            data = P.unpack(sample.payload.to_bytes())["data"]
            statuses.append([time.time(), data["misses"], data["tick_us"].get("max")])
        if rows and time.time() >= next_progress:
            recent = [r for r in rows[-3000:] if r[0] > rows[-1][0] - 1.5]
            span = recent[-1][0] - recent[0][0]
            speed = (recent[-1][1] - recent[0][1]) / span if span > 0.5 else None
            Path(out + ".tmp").write_text(json.dumps({"row": rows[-1], "speed": speed}))
            os.replace(out + ".tmp", out + ".now")
            next_progress = time.time() + 0.2
        time.sleep(0.005)
    session.close()
    Path(out).write_text(json.dumps({"states": rows, "status": statuses}))


def test_a_partition_holds_within_the_lease_and_the_plan_age_then_resumes(two_hosts, tmp_path):
    hub, cell = two_hosts.prefix(two_hosts.hub), two_hosts.prefix(two_hosts.cell)
    config = tmp_path / "peer.json5"
    config.write_text(PEER_CONFIG)
    dirs = {"cell": tmp_path / "cell", "hub": tmp_path / "hub"}
    records = tmp_path / "states.json"

    def logs() -> str:
        return "\n".join(f"--- {p}\n{p.read_text()[-1500:]}" for d in dirs.values()
                         for p in sorted(d.glob("*.log")))

    def up(prefix, run_dir, *flags):
        done = subprocess.run([*prefix, *CLI, "up", "--config", str(config),
                               "--run-dir", str(run_dir), *flags],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, f"{done.stderr}\n{logs()}"

    observer = None
    try:
        up(cell, dirs["cell"], "--services", "loop", "--listen", LOOP_ENDPOINT,
           "--listen", OBSERVER_ENDPOINT)
        up(hub, dirs["hub"], "--services", "mpc,supervisor", "--connect", LOOP_ENDPOINT)
        observer = subprocess.Popen(
            [*cell, sys.executable, "-c", "import sys; from tests.test_faults import record; "
             "record(*sys.argv[1:])", str(records), OBSERVER_ENDPOINT], cwd=REPO)
        now_file = Path(f"{records}.now")
        now = wait_json(now_file, lambda n: n["row"][2] == "plan" and n["speed"], 90,
                        "the loop following plans", logs)
        cut_s = min(max(2.0, (T + 0.5) / now["speed"]), 15.0)  # the plan runs out in the cut
        asked = time.time()
        two_hosts.set_link(up=False)  # namespace operations can take a while on a busy host
        cut = time.time()
        time.sleep(cut_s)
        restoring = time.time()
        two_hosts.set_link(up=True)
        restored = time.time()
        wait_json(now_file, lambda n: n["row"][2] == "plan" and n["row"][0] > restored, 60,
                  "the loop following plans again", logs)
        observer.send_signal(signal.SIGTERM)
        observer.wait(30)
    finally:
        if observer is not None and observer.poll() is None:
            observer.kill()
        for run_dir in dirs.values():
            subprocess.run([*CLI, "down", "--run-dir", str(run_dir)], capture_output=True,
                           timeout=60)
    heard = json.loads(records.read_text())
    rows = heard["states"]
    before = [r for r in rows if r[0] < cut]
    seen = collections.Counter(r[2] for r in rows if cut <= r[0] <= restored)
    last_plan = max((i for i, r in enumerate(rows) if r[2] == "plan" and r[0] <= restoring),
                    default=-1)
    held = next((r for r in rows[last_plan + 1:] if r[0] >= cut and r[2] == "hold"), None)
    resumed = next((r for r in rows if r[0] > restored and r[2] == "plan"), None)
    assert held and resumed, (f"cut {cut_s:.1f} s at loop speed {now['speed']:.2f}: watchdog "
                              f"during the cut {dict(seen)}, held {held}, resumed {resumed}")
    lease = LEASE_MS / 1000.0
    in_cut = [r for r in rows if cut <= r[0] <= restored]
    silent = max(b[0] - a[0] for a, b in zip(in_cut, in_cut[1:], strict=False))
    misses = [m for w, m, _ in heard["status"] if w < cut][-1:] + \
        [m for w, m, _ in heard["status"] if w > restored][:1]
    longest = max(us for w, _, us in heard["status"] if cut <= w <= restored + 1.0)
    # the loop's time at the cut, from the samples of the 3 s before it: the observer hears
    # each one late (it may lag by a second, its samples dropped meanwhile), never early, so
    # the least lag seen gives wall time ↔ loop time at the loop's speed
    start = min(r[0] - r[1] / now["speed"] for r in before if r[0] >= cut - 3.0)
    t_cut = (cut - start) * now["speed"]
    print(f"\npartition {cut_s:.1f} s (lease {lease} s, plan age {T} s, loop speed "
          f"{now['speed']:.2f}): hold {held[0] - cut:.2f} s wall, {held[1] - t_cut:.2f} s "
          f"loop time after the cut; plans again {resumed[0] - restored:.2f} s after the link "
          f"came back; {len(rows)} state samples heard in the loop's namespace, none for "
          f"{silent:.2f} s during the cut; the loop's misses {misses}, longest tick "
          f"{longest / 1e3:.0f} ms; 'ip link set' took {cut - asked:.2f} s / "
          f"{restored - restoring:.2f} s")
    # from the hold it kept until the link came back: within the lease and the plan age
    assert held[1] - t_cut <= lease + T
    assert resumed[0] - restored <= 30.0
