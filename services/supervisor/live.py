"""Supervisor commands that talk to the running system over zenoh.

    vicmpc up / down               spawn / stop loop, MPC and the supervisor's watch process
                                   (all three, or those of --services, on this host)
    vicmpc status [--json]         services alive, rates, latencies, watchdog, rejections
    vicmpc fleet [--json]          the same for every robot on the network (see .fleet)
    vicmpc kref set|load           send a K_ref schedule (validated before anything is sent)
    vicmpc force apply             send an external wrench to the emulator
    vicmpc scenario run NAME       drive a paper scenario: reset, schedule, pushes, start
    vicmpc recover                 clear the loop's fault (a robot's reflex) and run again
    vicmpc record --out DIR        write trace.npz (the Foundation's format) from samples
    vicmpc watch                   the long-running health watcher (started by ``up``)
    vicmpc router                  a zenoh router (a session in router mode) for multi-host
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError
from vicmpc.common.inputs import output_dir, parse_json, read_json
from vicmpc.common.loopcore import SOURCES
from vicmpc.common.metrics import summarise
from vicmpc.common.safety import reflex_index
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import from_dict, to_dict, validate
from vicmpc.common.trace import TraceBuilder, check_trace

from ..security import credentials
from ..transport import open_session, publisher, wait_for_peers
from .fleet import SERVICES, collect, report, rows
from .tracefile import write_trace


class Link:
    """A short-lived supervisor session: one sender id, its seq, helpers."""

    def __init__(self, args: argparse.Namespace, require_peers: bool = True):
        self.robot = args.robot
        self.session = open_session(args)
        self.sender = f"cli-{os.getpid()}-{time.time_ns() % 10**9}"
        self.hint = "" if not args.secure or args.identity == "supervisor" else \
            f" (as {args.identity} you may only read: cmd/* takes the supervisor's credentials)"
        self.seq = 0
        if require_peers and not wait_for_peers(self.session, args.timeout):
            self.close()
            raise VicmpcError(
                "no vicmpc service reachable over zenoh: start them with 'vicmpc up' "
                "(or check --connect/--config)")

    def close(self) -> None:
        self.session.close()

    def query(self, verb: str, args: dict | None = None, timeout: float = 5.0) -> list[dict]:
        """Ask every queryable of cmd/<verb>; returns the decoded replies."""
        payload = msgpack.packb(args or {}, use_bin_type=True)
        replies = self.session.get(P.key(self.robot, f"cmd/{verb}"), payload=payload,
                                   timeout=timeout, target=zenoh.QueryTarget.ALL,
                                   consolidation=zenoh.ConsolidationMode.NONE)
        out = []
        for reply in replies:
            if reply.ok is not None:
                out.append(msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False))
        return out

    def loop_reply(self, verb: str, args: dict | None = None) -> dict:
        for reply in self.query(verb, args):
            if "clock" in reply and reply.get("service") != "mpc":
                if not reply.get("ok"):
                    raise VicmpcError(f"the loop refused {verb}: {reply.get('message')}")
                return reply
        raise VicmpcError(f"the loop did not answer cmd/{verb}: is vicmpc-loop running?"
                          f"{self.hint}")

    def put(self, kind: str, t: float, **fields) -> None:
        """Publish one message and make sure it leaves before the session closes."""
        self.seq += 1
        pub = publisher(self.session, self.robot, kind, blocking=True)  # the CLI may wait
        deadline = time.monotonic() + 2.0
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        pub.put(P.encode(kind, seq=self.seq, t=t, sender=self.sender, **fields))
        time.sleep(0.05)
        pub.undeclare()


def _run_path(args) -> Path:
    """``--run-dir``, by default runs/live/<robot>."""
    return Path(args.run_dir or f"runs/live/{args.robot}")


def _run_dir(args) -> Path:
    return output_dir(str(_run_path(args)), "--run-dir")


def _read_pids(path: Path) -> dict[str, int]:
    """``pids.json`` as 'vicmpc up' wrote it ({service: pid}); VicmpcError if it is not."""
    pids = read_json(str(path), "pid file")
    if not (isinstance(pids, dict) and all(type(p) is int and p > 1 for p in pids.values())):
        raise VicmpcError(f"{path} is not what 'vicmpc up' writes ({{service: pid}}); stop the "
                          "services by hand and remove it")
    return pids


def parse_services(value: str) -> tuple[str, ...]:
    """The ``--services`` list: a comma-separated subset of loop, mpc, supervisor."""
    names = tuple(dict.fromkeys(n.strip() for n in value.split(",") if n.strip()))
    unknown = [n for n in names if n not in SERVICES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"give a comma-separated subset of {','.join(SERVICES)} (not {value!r})")
    return names


def _zenoh_flags(args) -> list[str]:
    """The zenoh flags of ``up``, given alike to every service it starts."""
    flags = ["--robot", args.robot]
    if args.config:
        flags += ["--config", args.config]
    if args.mode:
        flags += ["--mode", args.mode]
    for endpoint in args.connect:
        flags += ["--connect", endpoint]
    for endpoint in args.listen:
        flags += ["--listen", endpoint]
    return flags


def _service_commands(args: argparse.Namespace) -> dict[str, list[str]]:
    py = sys.executable
    common = ["--clock", args.clock, *_zenoh_flags(args)]  # the MPC asks the loop the rest
    if args.cpus is not None:
        common += ["--cpus", args.cpus]
    loop_only = ["--friction", args.friction] if args.friction else []
    if args.rt_priority is not None:
        loop_only += ["--rt-priority", str(args.rt_priority)]
    if args.spin is not None:
        loop_only += ["--spin", str(args.spin)]
    return {
        "loop": [py, "-m", "vicmpc.services.loop.main", "--scenario", args.scenario, *common,
                 "--strategy", args.strategy, *loop_only, *_plant_flags(args)],
        "mpc": [py, "-m", "vicmpc.services.mpc.main", *common, "--solver", args.solver],
        "supervisor": [py, "-m", "vicmpc.services.supervisor.cli", "watch", *_zenoh_flags(args)],
    }


def _running(pids_file: Path) -> dict[str, int]:
    """The services of a pid file that are still running."""
    if not pids_file.exists():
        return {}
    return {name: pid for name, pid in _read_pids(pids_file).items() if _alive(pid)}


def _spawn(commands: dict[str, list[str]], run_dir: Path) -> dict[str, int]:
    pids = {}
    for name, command in commands.items():
        log = open(run_dir / f"{name}.log", "ab")  # noqa: SIM115 (the child owns it)
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL, start_new_session=True)
        pids[name] = process.pid
        if name == "loop":
            time.sleep(0.5)  # let the loop listen before the others connect
    return pids


def _wait_alive(args: argparse.Namespace, wanted: set[str]) -> set[str]:
    """The services of ``wanted`` whose tokens appeared within ``args.timeout`` seconds."""
    link = Link(args, require_peers=False)
    try:
        deadline = time.monotonic() + args.timeout
        seen: set[str] = set()
        while time.monotonic() < deadline and not wanted <= seen:
            seen = _alive_services(link)
            time.sleep(0.2)
    finally:
        link.close()
    return seen & wanted


def cmd_up(args: argparse.Namespace) -> int:
    run_dir = _run_dir(args)
    pids_file = run_dir / "pids.json"
    running = _running(pids_file)
    wanted = set(args.services)
    if wanted & set(running):
        raise VicmpcError(f"{sorted(wanted & set(running))} already running from {run_dir} "
                          f"(pids {running}); 'vicmpc down' first")
    commands = _service_commands(args)
    pids = _spawn({name: commands[name] + _secure_flags(args, name)  # this host's credentials
                   for name in SERVICES if name in wanted}, run_dir)
    pids_file.write_text(json.dumps({**running, **pids}))
    seen = _wait_alive(args, wanted)
    print(json.dumps({"pids": pids, "logs": str(run_dir), "alive": sorted(seen)}))
    if wanted - seen:
        print(f"vicmpc: {sorted(wanted - seen)} did not come up within {args.timeout} s; "
              f"stopping {sorted(pids)}. See {run_dir}/*.log", file=sys.stderr)
        _stop(pids)
        pids_file.write_text(json.dumps(running))
        return 1
    return 0


def _secure_flags(args: argparse.Namespace, service: str) -> list[str]:
    """``--secure DIR`` for a service (which uses its own identity), checked before spawning."""
    if not args.secure:
        return []
    credentials(Path(args.secure), service)  # raises, naming the missing file
    return ["--secure", str(Path(args.secure).resolve())]


def _plant_flags(args: argparse.Namespace) -> list[str]:
    """The loop's plant flags of ``vicmpc up`` (none for the emulator)."""
    if getattr(args, "plant", "mujoco") == "mujoco":
        return []
    return ["--plant", args.plant, "--robot-ip", args.robot_ip,
            "--realtime-config", args.realtime_config]


def cmd_recover(args: argparse.Namespace) -> int:
    """Ask the loop to clear its fault (on a robot: libfranka's error recovery) and run."""
    link = Link(args)
    try:
        answer = link.loop_reply("recover")
    finally:
        link.close()
    print(json.dumps({k: answer.get(k) for k in ("message", "recovered", "recovery_s",
                                                  "running", "t", "plant", "safety")}))
    return 0


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie does not: a killed service's, until its new
    parent reaps it, must not keep ``up`` from starting it again)."""
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True  # no /proc: what kill(pid, 0) said


def _stop(pids: dict[str, int]) -> None:
    """SIGTERM, then SIGKILL after 10 s."""
    for pid in pids.values():
        if _alive(pid):
            os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and any(_alive(p) for p in pids.values()):
        time.sleep(0.1)
    for pid in pids.values():
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def cmd_down(args: argparse.Namespace) -> int:
    pids_file = _run_path(args) / "pids.json"
    if not pids_file.exists():
        print("vicmpc: nothing to stop (no pids.json)", file=sys.stderr)
        return 0
    pids = _read_pids(pids_file)
    _stop(pids)
    pids_file.unlink()
    print(json.dumps({"stopped": pids}))
    return 0


def _alive_services(link: Link) -> set[str]:
    replies = link.session.liveliness().get(P.key(link.robot, "alive/*"), timeout=1.0)
    names = set()
    for reply in replies:
        if reply.ok is not None:
            names.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
    return names


def collect_status(link: Link, wait: float) -> tuple[set[str], dict[str, dict]]:
    """Services alive (liveliness tokens) and the newest status sample of each, listening
    for ``wait`` seconds."""
    return collect(link.session, link.robot, wait).get(link.robot, (set(), {}))


def cmd_status(args: argparse.Namespace) -> int:
    link = Link(args, require_peers=False)
    try:
        wait_for_peers(link.session, 1.0)
        alive, status = collect_status(link, args.wait)
    finally:
        link.close()
    robot_report = report(alive, status)
    if args.json:
        print(json.dumps(robot_report, default=str))
        return 0
    print(f"{'service':<11}{'alive':<7}summary")
    for name, up, summary in rows(robot_report):
        print(f"{name:<11}{up:<7}{summary}")
    return 0


#: Seconds ``kref set`` and ``force apply`` wait for the loop to count what they sent.
CONFIRM_S = 2.0


def _start_time(config: dict, args) -> float:
    return float(args.at) if args.at is not None else float(config["t"]) + float(args.in_)


def _send_confirmed(link: Link, kind: str, config: dict, start: float,
                    **fields) -> dict | None:
    """Put one ``kref`` or ``wrench`` and return the loop's configuration once it has counted
    it: a message the loop refused (or never received) is an error naming the reason, not a
    silent loss. None where the loop is not ticking (stopped, or on the sim clock between
    steps): it reads the message at its next tick."""
    accepted, rejected = int(config[f"{kind}_accepted"]), dict(config[f"{kind}_rejected"])
    link.put(kind, t=start, start=start, **fields)
    if config["clock"] == "sim" or not config["running"]:
        return None  # read at the loop's next tick, which whoever drives the clock makes
    deadline = time.monotonic() + CONFIRM_S
    while True:
        config = link.loop_reply("config")
        if int(config[f"{kind}_accepted"]) > accepted:
            return config
        refused = sorted(reason for reason, n in config[f"{kind}_rejected"].items()
                         if n > rejected.get(reason, 0))
        if refused:
            raise VicmpcError(f"the loop refused the {kind}: {', '.join(refused)} (its "
                              "rejection counts; 'vicmpc status' shows them all)")
        if time.monotonic() > deadline:
            raise VicmpcError(f"the loop did not take the {kind} within {CONFIRM_S:g} s: "
                              "is another supervisor sending, or the network dropping it?")
        time.sleep(0.05)


def _schedule_from_args(args, m: int):
    if getattr(args, "file", None):
        data = read_json(args.file, "schedule")
    elif args.diag is not None:
        data = {"kind": "constant", "K": args.diag}
    elif args.matrix is not None:
        data = {"kind": "constant", "K": parse_json(args.matrix, "--matrix")}
    elif args.schedule is not None:
        data = parse_json(args.schedule, "--schedule")
    else:
        raise VicmpcError("give --diag, --matrix or --schedule")
    schedule = from_dict(data, m=m)
    validate(schedule, 0.0, args.check_span)
    return schedule


def cmd_kref(args: argparse.Namespace) -> int:
    m = make_scenario(args.scenario).task.m
    schedule = _schedule_from_args(args, m)  # refuses invalid input before any I/O
    link = Link(args)
    try:
        config = link.loop_reply("config")
        start = _start_time(config, args)
        taken = _send_confirmed(link, "kref", config, start, schedule=to_dict(schedule))
    finally:
        link.close()
    confirmed = {} if taken is None else {"kref_version": taken["kref_version"],
                                          "kref_ids": taken["kref_ids"]}
    print(json.dumps({"sent": "kref", "start": start, "schedule": to_dict(schedule),
                      "taken": taken is not None, **confirmed}))
    return 0


def check_wrench(values: list[float], duration: float) -> np.ndarray:
    """Refuse a wrench the emulator would reject, with the reason."""
    wrench = np.asarray(values, dtype=float)
    if wrench.shape != (6,):
        raise VicmpcError(f"--wrench takes 6 numbers fx fy fz tx ty tz, got {len(values)}")
    if not np.all(np.isfinite(wrench)):
        raise VicmpcError("--wrench has non-finite entries")
    if np.linalg.norm(wrench[:3]) > 200.0 or np.linalg.norm(wrench[3:]) > 30.0:
        raise VicmpcError("--wrench is above the emulator's limits (200 N, 30 Nm)")
    if not (np.isfinite(duration) and 0.0 < duration <= 3600.0):
        raise VicmpcError("--duration must be in (0, 3600] seconds")
    return wrench


def cmd_force(args: argparse.Namespace) -> int:
    wrench = check_wrench(args.wrench, args.duration)
    link = Link(args)
    try:
        config = link.loop_reply("config")
        start = _start_time(config, args)
        taken = _send_confirmed(link, "wrench", config, start, wrench=wrench, frame="world",
                                duration=float(args.duration))
    finally:
        link.close()
    print(json.dumps({"sent": "wrench", "start": start, "duration": args.duration,
                      "wrench": wrench.tolist(), "taken": taken is not None}))
    return 0


class Recorder:
    """Collects state and gains samples into a trace (never back-pressures the loop)."""

    def __init__(self, link: Link):
        ring = zenoh.handlers.RingChannel
        self.state = link.session.declare_subscriber(P.key(link.robot, "state"), ring(1 << 20))
        self.gains = link.session.declare_subscriber(P.key(link.robot, "gains"), ring(1 << 16))
        self.trace = TraceBuilder()
        self.t = -np.inf
        self.last_seq: int | None = None
        self.missing = 0
        self.rejected = 0
        self.received = 0

    def _drain(self, subscriber, name: str):
        """Decoded messages that arrived on ``subscriber`` (a bad one is counted, skipped)."""
        while (sample := subscriber.try_recv()) is not None:
            self.received += 1
            try:
                msg = P.decode(name, sample.payload.to_bytes())
            except P.ProtocolError:
                self.rejected += 1
                continue
            yield msg

    def poll(self) -> int:
        """Drain what arrived; returns the number of samples read."""
        before = self.received
        for msg in self._drain(self.state, "state"):
            if self.last_seq is not None and msg["seq"] > self.last_seq + 1:
                self.missing += msg["seq"] - self.last_seq - 1
            self.last_seq = msg["seq"]
            if msg["solve"] or msg["fault"]:  # a fault's sample repeats the last tick
                continue
            if msg["F_ext"] is None:
                msg["F_ext"] = np.zeros(msg["m"])
            if msg["wrench"] is None:
                msg["wrench"] = np.zeros(6)
            msg["gain_source"] = SOURCES.index(msg["gain_source"]) \
                if msg["gain_source"] in SOURCES else 0
            msg["safety"] = reflex_index(msg["safety"] or "")
            self.trace.add_tick(msg)
            self.t = msg["t"]
        for msg in self._drain(self.gains, "gains"):
            self.trace.add_solve(msg["t0"], msg["wall_s"], msg["found"], msg["cost"],
                                 msg["iterations"], msg["status"])
        return self.received - before


def write_run(trace: dict, info: dict, out: Path, plots: bool = True) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    check_trace(trace)
    write_trace(out / "trace.npz", trace)
    metrics = summarise(trace, info)
    metrics["info"] = info
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=_json_default))
    if plots:
        from .plots import write_figures

        write_figures(trace, info, out)
    return metrics


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _info(scenario_name: str, strategy: str, clock: str, friction: bool | None,
          recorder: Recorder) -> dict:
    scenario = make_scenario(scenario_name, friction=friction)
    return {
        "scenario": scenario.name, "strategy": strategy, "clock": clock, "dt": scenario.robot.dt,
        "friction": scenario.friction, "terminated": None, "guard": None,
        "tau_max": scenario.robot.tau_max.tolist(), "tau_rate_max": scenario.robot.tau_rate_max,
        "axis_names": scenario.task.axis_names(),
        "pushes": [{"start": p.start, "duration": p.duration, "wrench": p.wrench.tolist()}
                   for p in scenario.pushes],
        "recorded_over_zenoh": True, "missing_samples": recorder.missing,
        "rejected_samples": recorder.rejected,
    }


def cmd_record(args: argparse.Namespace) -> int:
    if args.format == "mcap":
        from .export import require

        require()  # before recording, not after
    output_dir(args.out, "--out")
    link = Link(args)
    try:
        config = link.loop_reply("config")
        recorder = Recorder(link)
        deadline = time.monotonic() + args.duration
        while time.monotonic() < deadline:
            if recorder.poll() == 0:
                time.sleep(0.005)
        recorder.poll()
    finally:
        link.close()
    if len(recorder.trace) == 0:
        raise VicmpcError("no state samples arrived: is the loop running ('vicmpc status')?")
    info = _info(config["scenario"], config["strategy"], config["clock"], config["friction"],
                 recorder)
    trace = recorder.trace.arrays()
    metrics = write_run(trace, info, Path(args.out), plots=not args.no_plots)
    summary = {"out": args.out, "ticks": len(recorder.trace), "missing": recorder.missing,
               "t_end": metrics["t_end"]}
    if args.format == "mcap":
        from .export import write_mcap

        summary["mcap"] = write_mcap(trace, info, Path(args.out) / "trace.mcap")["out"]
    print(json.dumps(summary))
    return 0


def cmd_scenario_run(args: argparse.Namespace) -> int:
    scenario = make_scenario(args.scenario, friction=args.friction)
    duration = scenario.duration if args.duration is None else args.duration
    if args.record:
        output_dir(args.record, "--record")  # before the run, not after
    link = Link(args)
    try:
        replies = link.query("reset", {"scenario": scenario.name, "strategy": args.strategy,
                                       "friction": scenario.friction, "start": False})
        loop = [r for r in replies if "clock" in r and r.get("service") != "mpc"]
        if not loop or not loop[0].get("ok"):
            raise VicmpcError(f"the loop did not reset: {replies}")
        clock = loop[0]["clock"]
        link.put("kref", t=0.0, start=0.0, schedule=to_dict(scenario.schedule))
        for push in scenario.pushes:
            if push.start < duration:
                link.put("wrench", t=0.0, wrench=push.wrench, frame="world", start=push.start,
                         duration=push.duration)
        recorder = Recorder(link) if args.record else None
        time.sleep(0.3)  # the schedule and the pushes reach the loop before it starts
        link.loop_reply("start", {"until": duration})  # the loop stops itself there
        last_report = last_progress = time.monotonic()
        t = previous = 0.0
        while t < duration - 1e-6:  # the loop's clock sums 1 ms steps: allow its round-off
            if recorder is not None:
                if recorder.poll() == 0:
                    time.sleep(0.002)
                t = max(recorder.t, 0.0)
            else:
                time.sleep(0.2)
                t = float(link.loop_reply("config")["t"])
            if t > previous:
                previous, last_progress = t, time.monotonic()
            elif time.monotonic() - last_progress > args.timeout:
                raise VicmpcError(f"the loop made no progress for {args.timeout} s at t = {t}: "
                                  "see 'vicmpc status' and the service logs")
            if time.monotonic() - last_report > 5.0 and not args.quiet:
                print(f"  t = {t:6.2f} s", file=sys.stderr)
                last_report = time.monotonic()
        link.loop_reply("stop")
        if recorder is not None:
            time.sleep(0.3)
            recorder.poll()
    finally:
        link.close()
    result = {"scenario": scenario.name, "clock": clock, "t_end": t}
    if recorder is not None:
        trace = recorder.trace.arrays()
        keep = trace["t"] <= duration + 1e-9
        solves = trace["solve_t"] <= duration + 1e-9
        for name in list(trace):
            trace[name] = trace[name][solves if name.startswith("solve_") else keep]
        info = _info(scenario.name, args.strategy, clock, scenario.friction, recorder)
        metrics = write_run(trace, info, Path(args.record), plots=not args.no_plots)
        result |= {"out": args.record, "ticks": int(keep.sum()), "missing": recorder.missing,
                   "error_last_5s": metrics["error_last_5s"], "solve": metrics["solve"]}
    print(json.dumps(result, default=_json_default))
    return 0


def cmd_watch(args: argparse.Namespace) -> int:
    """The supervisor's long-running process: liveliness, health log, status/supervisor."""
    session = open_session(args)
    token = session.liveliness().declare_token(P.key(args.robot, "alive/supervisor"))
    status_pub = publisher(session, args.robot, "status/supervisor")
    sub = session.declare_subscriber(P.key(args.robot, "status/*"),
                                     zenoh.handlers.RingChannel(64))
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
    seen: dict[str, float] = {}
    seq = 0
    next_report = time.monotonic()
    sender = f"supervisor-{os.getpid()}"
    while not stop["now"]:
        sample = sub.try_recv()
        if sample is not None:
            try:
                msg = P.decode("status", sample.payload.to_bytes())
                if msg["service"] != "supervisor":
                    seen[msg["service"]] = time.monotonic()
            except P.ProtocolError:
                pass
            continue
        now = time.monotonic()
        if now >= next_report:
            seq += 1
            health = {name: round(now - at, 2) for name, at in seen.items()}
            status_pub.put(P.encode("status", seq=seq, t=0.0, sender=sender,
                                   service="supervisor", data={"last_status_age_s": health}))
            print(f"vicmpc watch: status ages {health}", flush=True)
            next_report = now + args.period
        time.sleep(0.01)
    token.undeclare()
    session.close()
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """A zenoh router: a zenoh-python session in router mode (there is no zenohd here)."""
    if args.mode is None:
        args.mode = "router"
    if not args.listen and not args.config:
        args.listen = ["tcp/0.0.0.0:7447"]
    session = open_session(args, listens_by_default=True)
    print(f"vicmpc router: zid {session.info.zid()}", file=sys.stderr, flush=True)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
    while not stop["now"]:
        time.sleep(0.2)
    session.close()
    return 0
