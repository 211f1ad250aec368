"""``vicmpc fleet`` and ``vicmpc up --services`` over real zenoh sessions: several robots on one
router, on loopback and on two "hosts" (two network namespaces joined by a veth pair).

The two-host test needs root and iproute2 (``ip netns``); it is skipped, with the reason,
where namespaces are not permitted. Its figures are printed (pytest -s).
"""

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.scenarios import make_scenario
from vicmpc.services.supervisor.lifecycle import cmd_down
from vicmpc.services.transport import open_session, wait_for_peers

from .support import REPO
from .support.hosts import HUB_ADDRESS
from .support.system import ended, free_port, wait_json

pytestmark = pytest.mark.integration

CLIENT_CONFIG = REPO / "deploy" / "zenoh" / "zenoh-multihost-client.json5"
ROUTER_CONFIG = REPO / "deploy" / "zenoh" / "zenoh-router.json5"
CLI = [sys.executable, "-m", "vicmpc.services.supervisor.cli"]
#: A fixed port is safe here: nothing else can listen inside a namespace just created.
ROUTER = f"tcp/{HUB_ADDRESS}:7447"
CUT_S = 2.0


def _lease_s() -> float:
    """The transport lease of the multi-host configuration [s]."""
    config = zenoh.Config.from_file(str(CLIENT_CONFIG))
    return json.loads(config.get_json("transport/link/tx/lease")) / 1000.0


def _logs(*run_dirs: Path) -> str:
    out = []
    for run_dir in run_dirs:
        for path in sorted(run_dir.glob("*.log")):
            out.append(f"--- {path}\n{path.read_text()[-2000:]}")
    return "\n".join(out)


def _run(command: list[str], timeout: float = 120, check: bool = True, logs=()):
    done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    if check and done.returncode != 0:
        raise AssertionError(f"{command} failed ({done.returncode}): {done.stderr}\n"
                             f"{_logs(*logs)}")
    return done


def _fleet(prefix: list[str], flags: list[str], wait: float = 0.8) -> dict:
    done = _run([*prefix, *CLI, "fleet", "--json", "--wait", str(wait), *flags])
    return json.loads(done.stdout)["robots"]


def _wait_fleet(prefix, flags, predicate, timeout: float, what: str, logs=()) -> dict:
    deadline = time.monotonic() + timeout
    robots: dict = {}
    while time.monotonic() < deadline:
        robots = _fleet(prefix, flags)
        if predicate(robots):
            return robots
    raise AssertionError(f"timed out waiting for {what}; last fleet {robots}\n{_logs(*logs)}")


def _loop(robots: dict, robot: str) -> dict:
    return robots.get(robot, {}).get("status", {}).get("loop", {})


def test_fleet_lists_every_robot_and_up_starts_only_the_chosen_services(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    flags = ["--mode", "client", "--connect", endpoint]
    up_flags = ["--rt-priority", "0", *flags]  # two SCHED_FIFO loops would starve 2 cores
    dirs = {robot: tmp_path / robot for robot in ("a", "b")}
    router = subprocess.Popen([*CLI, "router", "--listen", endpoint],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        _run([*CLI, "up", "--robot", "a", *up_flags, "--run-dir", str(dirs["a"])],
             logs=[dirs["a"]])
        _run([*CLI, "up", "--robot", "b", "--services", "loop", *up_flags,
              "--run-dir", str(dirs["b"])], logs=[dirs["b"]])
        again = _run([*CLI, "up", "--robot", "b", "--services", "loop,supervisor", *flags,
                      "--run-dir", str(dirs["b"])], check=False)
        assert again.returncode == 2 and "['loop'] already running" in again.stderr
        assert json.loads((dirs["b"] / "pids.json").read_text()).keys() == {"loop"}
        _run([*CLI, "up", "--robot", "b", "--services", "supervisor", *flags,
              "--run-dir", str(dirs["b"])], logs=[dirs["b"]])
        robots = _wait_fleet([], flags, lambda r: _loop(r, "a").get("watchdog") == "plan"
                             and "loop" in r.get("b", {}).get("status", {}), 60,
                             "robot a following plans and robot b's loop status", dirs.values())
        assert set(robots) == {"a", "b"}
        assert robots["a"]["alive"] == {"loop": True, "mpc": True, "supervisor": True}
        assert robots["b"]["alive"] == {"loop": True, "mpc": False, "supervisor": True}
        assert _loop(robots, "b")["watchdog"] == "initial"  # no MPC for b: no plan ever
        assert _loop(robots, "a")["robot"] == "a" and _loop(robots, "b")["robot"] == "b"
        status = json.loads(_run([*CLI, "status", "--json", "--robot", "b", *flags]).stdout)
        assert status["alive"] == robots["b"]["alive"]
        text = _run([*CLI, "fleet", *flags]).stdout.splitlines()
        assert text[0].split() == ["robot", "service", "alive", "summary"]
        assert [line.split()[:3] for line in text[1:]] == [
            ["a", "loop", "yes"], ["a", "mpc", "yes"], ["a", "supervisor", "yes"],
            ["b", "loop", "yes"], ["b", "mpc", "NO"], ["b", "supervisor", "yes"]]
        b_pids = json.loads((dirs["b"] / "pids.json").read_text())
    finally:
        for run_dir in dirs.values():  # in this process: no imports to wait for
            cmd_down(argparse.Namespace(run_dir=str(run_dir), robot="-"))
        router.terminate()
        router.wait(15)
    assert b_pids.keys() == {"loop", "supervisor"}  # one pid file for both of b's 'up's ...
    assert all(ended(pid) for pid in b_pids.values())  # ... and 'down' stopped both


# -- two hosts: two network namespaces ---------------------------------------------------------


def observe(out: str, robots: str, decimate: str) -> None:
    """Run in the hub: record each robot's states (wall time, sender, seq, t, watchdog) and plans
    (wall time, sender, state_seq, t, found), and the liveliness tokens that come and go (wall
    time, key, put) until SIGTERM, then write them to ``out`` as JSON; meanwhile ``out``.now
    holds each robot's latest state (:func:`_progress`).

    First asks robot ``decimate``'s loop to publish every third state only, so that the robots'
    state sequences map to different loop times (a plan solved from the other robot's state
    would then name a state its robot never sent at that time).
    """
    session = open_session(argparse.Namespace(robot="-", config=str(CLIENT_CONFIG), mode=None,
                                              connect=[ROUTER], listen=[], secure=None))
    wait_for_peers(session, 10.0)
    payload = msgpack.packb({"set": {"decimation": 3}})
    replies = list(session.get(P.key(decimate, "cmd/config"), payload=payload, timeout=10.0))
    assert any(r.ok is not None and msgpack.unpackb(r.ok.payload.to_bytes()).get("ok")
               for r in replies), "the loop refused decimation"
    ring = zenoh.handlers.RingChannel
    subs = {(robot, kind): session.declare_subscriber(P.key(robot, kind), ring(1 << 16))
            for robot in robots.split(",") for kind in ("state", "gains")}
    records: dict = {f"{robot}/{kind}": [] for robot, kind in subs}
    tokens = session.liveliness().declare_subscriber(P.key("*", "alive/*"), ring(1024))
    records["tokens"] = []
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    next_progress = time.monotonic()
    while not stop["now"]:
        if time.monotonic() >= next_progress:
            Path(out + ".tmp").write_text(json.dumps(_progress(records)))
            os.replace(out + ".tmp", out + ".now")
            next_progress = time.monotonic() + 0.2
        while (token := tokens.try_recv()) is not None:
            records["tokens"].append([time.time(), str(token.key_expr),
                                      token.kind == zenoh.SampleKind.PUT])
        idle = True
        for (robot, kind), sub in subs.items():
            while (sample := sub.try_recv()) is not None:
                idle = False
                msg = P.unpack(sample.payload.to_bytes())
                row = ([msg["seq"], msg["t"], msg["watchdog"]] if kind == "state"
                       else [msg["state_seq"], msg["t"], msg["found"]])
                records[f"{robot}/{kind}"].append([time.time(), msg["sender"], *row])
        if idle:
            time.sleep(0.002)
    session.close()
    Path(out).write_text(json.dumps(records))


def _progress(records: dict) -> dict:
    """Per robot: the latest state's watchdog, loop time t [s] and wall time [s], and the loop's
    speed (loop seconds per wall second over the last 1.5 s)."""
    now = {}
    for name, rows in records.items():
        robot, _, kind = name.partition("/")
        if kind != "state" or not rows:
            continue
        recent = [r for r in rows[-3000:] if r[0] > rows[-1][0] - 1.5]
        span = recent[-1][0] - recent[0][0]
        now[robot] = {"watchdog": rows[-1][4], "t": rows[-1][3], "wall": rows[-1][0],
                      "speed": (recent[-1][3] - recent[0][3]) / span if span > 0.5 else None}
    return now


def _no_cross_talk(records: dict, robot: str, other: str) -> dict:
    """Each plan of ``robot`` names a state of ``robot`` with the plan's loop time; plans checked
    against the other robot's states mostly do not fit (the check can fail)."""
    own = {seq: t for _, _, seq, t, _ in records[f"{robot}/state"]}
    theirs = {seq: t for _, _, seq, t, _ in records[f"{other}/state"]}
    plans = [(seq, t) for _, _, seq, t, _ in records[f"{robot}/gains"]]
    fits = sum(own.get(seq) == t for seq, t in plans)
    wrong = sum(seq in own and own[seq] != t for seq, t in plans)
    fits_other = sum(theirs.get(seq) == t for seq, t in plans)
    senders = {row[1] for row in records[f"{robot}/gains"]}
    return {"plans": len(plans), "fits": fits, "wrong": wrong, "fits_other": fits_other,
            "senders": senders}


def _partition(records: dict, robot: str, cut: float, restored: float, T: float) -> dict:
    """What the hub heard of ``robot`` around the cut (wall times [s], loop times [s])."""
    states = records[f"{robot}/state"]
    before = [r for r in states if r[0] < cut]
    after = [r for r in states if r[0] > restored]
    plans_before = [r for r in records[f"{robot}/gains"] if r[0] < cut and r[4]]
    last_plan_t0 = plans_before[-1][3]
    resumed = next(r for r in after if r[4] == "plan")
    token = [(r[0], r[2]) for r in records["tokens"] if r[1] == P.key(robot, "alive/loop")]
    return {
        # the hub's router drops the loop's liveliness token once the lease has run out
        "token_gone_s": next(w for w, put in token if not put and w > cut) - cut,
        "token_back_s": next(w for w, put in token if put and w > restored) - restored,
        "heard_during_cut": sum(cut + 0.5 < r[0] < restored for r in states),
        "last_before": before[-1][4],
        "first_after": after[0][4],
        # the loop holds once its newest plan is T old; that plan's t_j is before the cut
        "hold_after_cut_s": last_plan_t0 + T - before[-1][3],
        "held_s": after[0][3] - (last_plan_t0 + T),
        "reconnect_s": after[0][0] - restored,
        "resume_s": resumed[0] - restored,
    }


@contextlib.contextmanager
def _processes():
    started: list[subprocess.Popen] = []
    try:
        yield started
    finally:
        for process in started:
            if process.poll() is None:
                process.terminate()
        for process in started:
            try:
                process.wait(15)
            except subprocess.TimeoutExpired:
                process.kill()


def test_two_hosts_router_and_mpcs_on_one_loops_on_the_other(two_hosts, tmp_path):
    hub, cell = two_hosts.prefix(two_hosts.hub), two_hosts.prefix(two_hosts.cell)
    flags = ["--config", str(CLIENT_CONFIG), "--connect", ROUTER]
    dirs = {(host, robot): tmp_path / f"{host}-{robot}" for host in ("hub", "cell")
            for robot in ("a", "b")}
    lease, T = _lease_s(), make_scenario("paper-fr3-contact").mpc.T
    records_file = tmp_path / "records.json"
    with _processes() as started:
        try:
            started.append(subprocess.Popen(
                [*hub, *CLI, "router", "--config", str(ROUTER_CONFIG), "--listen", ROUTER],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            time.sleep(1.0)
            ups = [subprocess.Popen([*(hub if host == "hub" else cell), *CLI, "up", "--robot",
                                     robot, "--services",
                                     "mpc,supervisor" if host == "hub" else "loop",
                                     "--rt-priority", "0", *flags,  # see above
                                     "--run-dir", str(run_dir)],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                   for (host, robot), run_dir in dirs.items()]
            for up in ups:
                _, err = up.communicate(timeout=90)
                assert up.returncode == 0, f"{err}\n{_logs(*dirs.values())}"
            started.append(subprocess.Popen(
                [*hub, sys.executable, "-c", "import sys; from tests.test_fleet import observe; "
                 "observe(*sys.argv[1:])", str(records_file), "a,b", "b"], cwd=REPO))

            now_file = Path(f"{records_file}.now")

            def following(now, since=0.0):
                return all(now.get(r, {}).get("watchdog") == "plan"
                           and now[r]["wall"] > since and now[r]["speed"] for r in ("a", "b"))

            now = wait_json(now_file, following, 60, "both loops following plans",
                            lambda: _logs(*dirs.values()))
            before = _fleet(hub, flags, wait=1.5)
            assert before["a"]["alive"] == before["b"]["alive"] == {
                "loop": True, "mpc": True, "supervisor": True}
            # cut for CUT_S, or longer if the shared machine slows the loops below real time:
            # long enough in loop time for the newest plan (T) to run out
            speed = min(now[r]["speed"] for r in ("a", "b"))
            cut_s = min(max(CUT_S, (T + 0.5) / speed), 4 * CUT_S)
            cut = time.time()
            two_hosts.set_link(up=False)
            time.sleep(cut_s)
            two_hosts.set_link(up=True)
            restored = time.time()
            wait_json(now_file, lambda n: following(n, since=restored), 30,
                      "both loops following plans again", lambda: _logs(*dirs.values()))
            after = _fleet(hub, flags, wait=1.5)
            started[-1].send_signal(signal.SIGTERM)
            started[-1].wait(30)
        finally:
            for run_dir in dirs.values():  # in this process: no imports to wait for
                cmd_down(argparse.Namespace(run_dir=str(run_dir), robot="-"))
    records = json.loads(records_file.read_text())
    senders = []
    for robot, other in (("a", "b"), ("b", "a")):
        talk = _no_cross_talk(records, robot, other)
        part = _partition(records, robot, cut, restored, T)
        latency = _loop(before, robot)["state_to_gains_ms"]
        print(f"\nrobot {robot}: state→gains across the link p50 {latency['p50']:.1f} ms, "
              f"p99 {latency['p99']:.1f} ms ({latency['count']} plans); {talk}\n"
              f"  lease {lease} s, T {T} s, cut {cut_s:.2f} s, loop speed {speed:.2f}: "
              f"{part}")
        assert talk["plans"] > 20 and talk["wrong"] == 0 and len(talk["senders"]) == 1
        senders += talk["senders"]
        assert talk["fits"] >= 0.8 * talk["plans"]
        assert talk["fits_other"] < 0.2 * talk["plans"]
        assert part["heard_during_cut"] == 0  # the link was really down
        assert part["token_gone_s"] < cut_s  # noticed during the cut (after the lease)
        assert part["first_after"] == "hold"  # the loop held through the partition ...
        assert part["hold_after_cut_s"] <= lease + T  # ... from at most lease + T after the cut
        assert part["held_s"] > 0
        loop_before, loop_after = _loop(before, robot), _loop(after, robot)
        assert loop_after["watchdog_transitions"] >= loop_before["watchdog_transitions"] + 2
        assert loop_after["t"] > loop_before["t"] and loop_after["fault"] is None
        assert loop_after["running"] and loop_after["accepted"]["gains"] > \
            loop_before["accepted"]["gains"]
    assert len(set(senders)) == 2  # each robot's plans come from its own MPC
