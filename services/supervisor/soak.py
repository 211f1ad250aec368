"""``vicmpc soak --minutes M``: the realtime system for a while under random valid inputs.

Brings the three services up as ``vicmpc up --clock realtime`` does (each its own process) and
every ``--every`` seconds sends, at random, a valid schedule (``kref``: a constant or a
sinusoid around the scenario's stiffness, validated as ``vicmpc kref set`` validates) or a
push (``wrench``: up to :data:`PUSH_MAX` N for up to 3 s). Meanwhile it samples, every
``--sample`` seconds, each service's resident set size (``VmRSS`` of /proc/PID/status), and
reads every state sample (watchdog holds) and status sample (misses, rejections, faults).

The report (stdout, and ``--json FILE``) gives RSS over time per process, and its value at the
end of the warm-up (the first :data:`WARMUP` of the run, at least :data:`WARMUP_S`), at the end
and the growth between them, the loop's misses and ticks, the watchdog's holds (entries into
``hold``) and the time spent holding, the rejections of the loop and of the MPC, and what was
sent. The exit status is 1 on a fault — a
service gone, the loop stopped or faulted (its ``fault`` or safety stop) — or an RSS growth of
:data:`RSS_GROWTH_MAX` or more; else 0. The services are taken down at the end either way.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedule_validation import validate
from vicmpc.common.schedules import Constant, Sinusoid, evaluate, to_dict

from . import live
from .watch import read_status

#: The share of the run, and the least time [s], before RSS growth is measured (start-up
#: allocations settle: the first solves of each kind, the first pushes and schedules).
WARMUP, WARMUP_S = 0.25, 20.0
#: RSS growth (end over end of warm-up) that fails the soak.
RSS_GROWTH_MAX = 0.05
#: Largest push the soak sends [N].
PUSH_MAX = 15.0


def add_parser(sub, zenoh_flags) -> None:
    """``vicmpc soak`` on the CLI's sub-parsers; ``zenoh_flags`` adds the flags every live
    verb takes."""
    soak = zenoh_flags(sub.add_parser(
        "soak", help="run the realtime system under random schedules and pushes; report RSS, "
                     "misses, holds, rejections"))
    soak.add_argument("--minutes", type=float, required=True, help="how long to run")
    soak.add_argument("--json", help="write the report to this file as well")
    soak.add_argument("--every", type=float, default=2.0,
                      help="seconds between random schedules and pushes (default 2)")
    soak.add_argument("--sample", type=float, default=1.0,
                      help="seconds between RSS samples (default 1)")
    soak.add_argument("--seed", type=int, default=None, help="random seed (default: fresh)")
    soak.add_argument("--run-dir", help="pid file and logs (default runs/soak/ROBOT)")
    soak.add_argument("--rt-priority", type=int, default=None,
                      help="the loop's SCHED_FIFO priority, 0 = off (default: the loop's)")
    soak.set_defaults(func=cmd_soak, timeout=60.0)


def _check(args: argparse.Namespace) -> None:
    for flag, value in (("--minutes", args.minutes), ("--every", args.every),
                        ("--sample", args.sample)):
        if not (np.isfinite(value) and value > 0):
            raise VicmpcError(f"{flag} must be a finite number > 0, got {value}")
    if args.json and not Path(args.json).resolve().parent.is_dir():
        raise VicmpcError(f"--json {args.json}: its directory does not exist")


def _up_args(args: argparse.Namespace, run_dir: Path) -> argparse.Namespace:
    """The arguments of ``vicmpc up --clock realtime`` with the soak's zenoh flags."""
    from .cli import parser

    flags = ["up", "--clock", "realtime", "--run-dir", str(run_dir), "--robot", args.robot,
             "--timeout", str(args.timeout)]
    for name in ("config", "mode", "secure", "rt_priority"):
        value = getattr(args, name)
        if value is not None:
            flags += [f"--{name.replace('_', '-')}", str(value)]
    for endpoint in args.connect:
        flags += ["--connect", endpoint]
    for endpoint in args.listen:
        flags += ["--listen", endpoint]
    return parser().parse_args(flags)


def rss_kb(pid: int) -> int | None:
    """The resident set size of process ``pid`` [kB] (None once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def random_schedule(rng: np.random.Generator, K0: np.ndarray):
    """A valid schedule around the stiffness K0 (m,): a constant within ±40 % of it, or a
    sinusoid of at most 20 % of it at 0.2–2 rad/s."""
    scale = rng.uniform(0.6, 1.4, size=K0.shape) * K0
    if rng.random() < 0.5:
        schedule = Constant(np.diag(scale))
    else:
        schedule = Sinusoid(offset=np.diag(scale),
                            amplitude=np.diag(rng.uniform(0.0, 0.2, size=K0.shape) * scale),
                            omega=np.full((len(K0), len(K0)), rng.uniform(0.2, 2.0)),
                            phase=np.zeros((len(K0), len(K0))))
    validate(schedule, 0.0, 600.0)
    return schedule


def random_push(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A force (6,) [N, Nm] of up to :data:`PUSH_MAX` N in a random direction, and its
    duration [s] (0.2–3 s)."""
    direction = rng.normal(size=3)
    force = direction / np.linalg.norm(direction) * rng.uniform(2.0, PUSH_MAX)
    wrench = np.concatenate([force, np.zeros(3)])
    duration = float(rng.uniform(0.2, 3.0))
    return live.check_wrench(wrench.tolist(), duration), duration


class Watch:
    """What the soak hears: every state sample's watchdog (holds) and the newest status of each
    service of the system (:func:`.watch.read_status`)."""

    def __init__(self, session: zenoh.Session, robot: str):
        ring = zenoh.handlers.RingChannel
        self.states = session.declare_subscriber(P.key(robot, "state"), ring(1 << 14))
        self.statuses = session.declare_subscriber(P.key(robot, "status/*"), ring(256))
        self.robot = robot
        self.t = 0.0
        self.watchdog = "initial"
        self.holds = 0
        self.hold_ticks = 0
        self.samples = 0
        self.status: dict[str, dict] = {}

    def poll(self) -> None:
        while (sample := self.states.try_recv()) is not None:
            try:
                body = P.unpack(sample.payload.to_bytes())
            except P.ProtocolError:
                continue
            watchdog = body.get("watchdog")
            self.samples += 1
            self.hold_ticks += watchdog == "hold"
            self.holds += watchdog == "hold" and self.watchdog != "hold"
            self.watchdog, self.t = watchdog, float(body.get("t", self.t))
        while (sample := self.statuses.try_recv()) is not None:
            try:
                service, data = read_status(self.robot, str(sample.key_expr),
                                            sample.payload.to_bytes())
            except P.ProtocolError:
                continue
            self.status[service] = data


def _faults(pids: dict[str, int], watch: Watch) -> list[str]:
    """What is wrong now: services gone, the loop stopped or faulted."""
    out = [f"{name} (pid {pid}) is gone" for name, pid in pids.items() if rss_kb(pid) is None]
    loop = watch.status.get("loop", {})
    if loop and not loop.get("running"):
        out.append("the loop is not running")
    if loop.get("fault"):
        out.append(f"the loop's fault: {loop['fault']}")
    if loop.get("safety"):
        out.append(f"the loop's safety stop: {loop['safety']}")
    return out


def _rss_span(samples: list[tuple[float, int | None]], minutes: float) -> dict | None:
    """RSS of one process at the end of the warm-up (its last sample within it) and at the
    end [kB], and the growth between them (samples are (seconds since the start, kB))."""
    warm = [kb for t, kb in samples if t <= max(WARMUP * 60.0 * minutes, WARMUP_S) and kb]
    after = [kb for t, kb in samples if kb]
    if not warm or not after:
        return None
    return {"baseline_kb": warm[-1], "end_kb": after[-1], "growth": after[-1] / warm[-1] - 1.0}


def _growth(samples: list[tuple[float, int | None]], minutes: float) -> float | None:
    """RSS growth of one process from the end of the warm-up to the end (:func:`_rss_span`)."""
    span = _rss_span(samples, minutes)
    return None if span is None else span["growth"]


def _run(args: argparse.Namespace, link: live.Link, pids: dict[str, int]) -> dict:
    """The soak proper: random inputs, RSS samples, until ``--minutes`` have passed."""
    rng = np.random.default_rng(args.seed)
    scenario = make_scenario("paper-fr3-contact")
    K0 = np.diag(evaluate(scenario.schedule, 0.0))
    watch = Watch(link.session, link.robot)
    rss: dict[str, list[tuple[float, int | None]]] = {name: [] for name in pids}
    sent = {"kref": 0, "wrench": 0}
    faults: list[str] = []
    start = time.monotonic()
    next_event = start + args.every
    next_sample = start
    while (now := time.monotonic()) < start + 60.0 * args.minutes and not faults:
        watch.poll()
        if now >= next_sample:
            for name, pid in pids.items():
                rss[name].append((round(now - start, 2), rss_kb(pid)))
            faults = _faults(pids, watch)
            next_sample = now + args.sample
        if now >= next_event:
            if rng.random() < 0.5:
                schedule = random_schedule(rng, K0)
                link.put("kref", t=watch.t, start=watch.t + 0.2, schedule=to_dict(schedule))
                sent["kref"] += 1
            else:
                wrench, duration = random_push(rng)
                link.put("wrench", t=watch.t, wrench=wrench, frame="world",
                         start=watch.t + 0.1, duration=duration)
                sent["wrench"] += 1
            next_event = now + args.every
        time.sleep(0.02)
    time.sleep(1.0)  # a status period or two: the counters include the last inputs
    watch.poll()
    loop, mpc = watch.status.get("loop", {}), watch.status.get("mpc", {})
    spans = {name: _rss_span(samples, args.minutes) for name, samples in rss.items()}
    growth = {name: span and span["growth"] for name, span in spans.items()}
    return {
        "minutes": args.minutes, "seconds": round(time.monotonic() - start, 1), "pids": pids,
        "rss_kb": rss, "rss": spans, "rss_growth": growth, "faults": faults, "sent": sent,
        "loop": {"t": loop.get("t"), "ticks": loop.get("ticks"), "misses": loop.get("misses"),
                 "overruns": loop.get("overruns"), "tick_us": loop.get("tick_us"),
                 "rejections": loop.get("rejections"), "accepted": loop.get("accepted")},
        "mpc": {"counts": mpc.get("counts"), "solve_ms": mpc.get("solve_ms"),
                "rejections": mpc.get("rejections")},
        "holds": watch.holds, "hold_s": watch.hold_ticks * scenario.robot.dt,
        "state_samples": watch.samples,
    }


def cmd_soak(args: argparse.Namespace) -> int:
    _check(args)
    run_dir = Path(args.run_dir or f"runs/soak/{args.robot}")
    up = _up_args(args, run_dir)
    load = {"start": os.getloadavg()}
    with contextlib.redirect_stdout(sys.stderr):  # up's own report is not the soak's
        if up.func(up) != 0:
            raise VicmpcError(f"the services did not come up: see {run_dir}/*.log")
    try:
        pids = json.loads((run_dir / "pids.json").read_text())  # as 'up' just wrote it
        link = live.Link(args)
        try:
            report = _run(args, link, pids)
        finally:
            link.close()
    finally:
        with contextlib.redirect_stdout(sys.stderr):
            live.cmd_down(argparse.Namespace(run_dir=str(run_dir), robot=args.robot))
    load["end"] = os.getloadavg()
    growth = [g for g in report["rss_growth"].values() if g is not None]
    report |= {"load": load, "rss_growth_max": RSS_GROWTH_MAX,
               "ok": not report["faults"] and all(g < RSS_GROWTH_MAX for g in growth)}
    text = json.dumps(report, default=str)
    if args.json:
        Path(args.json).write_text(text)
    print(text)
    return 0 if report["ok"] else 1
