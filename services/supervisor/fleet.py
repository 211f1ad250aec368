"""What is alive on the network: ``vicmpc status`` for one robot, ``vicmpc fleet`` for all.

Services come from the liveliness tokens ``vicmpc/<robot>/alive/<service>``, their figures
from the newest status sample ``vicmpc/<robot>/status/<service>`` heard while listening.
"""

from __future__ import annotations

import argparse
import json
import time

import zenoh

from vicmpc.common import protocol as P

from ..transport import open_session, wait_for_peers

SERVICES = ("loop", "mpc", "supervisor")

#: Per robot: the services alive and the newest status sample of each service.
Heard = dict[str, tuple[set[str], dict[str, dict]]]


def _robot_and_service(key_expr) -> tuple[str, str]:
    """``vicmpc/<robot>/<kind>/<service>`` → (robot, service)."""
    parts = str(key_expr).split("/")
    return parts[1], parts[-1]


def collect(session: zenoh.Session, robot: str, wait: float) -> Heard:
    """Listen for ``wait`` seconds to the tokens and status samples of ``robot`` (an id, or
    ``*`` for every robot)."""
    ring = zenoh.handlers.RingChannel
    sub = session.declare_subscriber(P.key(robot, "status/*"), ring(256))
    tokens = session.liveliness().declare_subscriber(P.key(robot, "alive/*"), ring(256),
                                                     history=True)
    heard: Heard = {}
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline:
        token = tokens.try_recv()
        if token is not None:
            name, service = _robot_and_service(token.key_expr)
            alive = heard.setdefault(name, (set(), {}))[0]
            if token.kind == zenoh.SampleKind.PUT:
                alive.add(service)
            else:
                alive.discard(service)
            continue
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        try:
            msg = P.decode("status", sample.payload.to_bytes())
        except P.ProtocolError:
            continue
        name = _robot_and_service(sample.key_expr)[0]
        heard.setdefault(name, (set(), {}))[1][msg["service"]] = {"t": msg["t"], **msg["data"]}
    sub.undeclare()
    tokens.undeclare()
    return heard


def report(alive: set[str], status: dict[str, dict]) -> dict:
    """One robot's ``--json`` report: every service's liveliness and its status."""
    services = [*SERVICES, *sorted(alive - set(SERVICES))]
    return {"alive": {s: s in alive for s in services}, "status": status}


def _p(summary: dict | None, key: str) -> str:
    if not summary or key not in summary:
        return "-"
    return f"{summary[key]:.1f}"


def summaries(status: dict[str, dict]) -> dict[str, str]:
    """One line of figures per service, from its newest status sample."""
    loop, mpc = status.get("loop", {}), status.get("mpc", {})
    tick = loop.get("tick_us")
    return {
        "loop": (f"t={loop.get('t', 0):.3f}s rate={loop.get('rate_hz', 0):.0f}Hz "
                 f"running={loop.get('running')} "
                 f"watchdog={loop.get('watchdog')} misses={loop.get('misses')} "
                 f"tick p50/p99={_p(tick, 'p50')}/{_p(tick, 'p99')}µs "
                 f"state→gains p50={_p(loop.get('state_to_gains_ms'), 'p50')}ms "
                 f"rejections={loop.get('rejections')} plant={loop.get('plant')} "
                 f"fault={loop.get('fault')} safety={loop.get('safety') or None}")
        if loop else "no status",
        "mpc": (f"solves={mpc.get('counts', {}).get('solves', 0)} "
                f"found={mpc.get('counts', {}).get('found', 0)} "
                f"late={mpc.get('counts', {}).get('late', 0)} "
                f"solve p50={_p(mpc.get('solve_ms'), 'p50')}ms "
                f"last={mpc.get('last_status')} rejections={mpc.get('rejections')}")
        if mpc else "no status",
        "supervisor": "watching" if "supervisor" in status else "no status",
    }


def rows(robot_report: dict) -> list[tuple[str, str, str]]:
    """(service, alive, summary) per service of one robot's report."""
    lines = summaries(robot_report["status"])
    return [(name, "yes" if up else "NO", lines.get(name, "alive" if up else "gone"))
            for name, up in robot_report["alive"].items()]


def cmd_fleet(args: argparse.Namespace) -> int:
    """Every robot with a service alive on the network, and the figures of ``status``."""
    session = open_session(args)
    try:
        wait_for_peers(session, 1.0)
        heard = collect(session, "*", args.wait)
    finally:
        session.close()
    robots = {name: report(*heard[name]) for name in sorted(heard)}
    if args.json:
        print(json.dumps({"robots": robots}, default=str))
        return 0
    if not robots:
        print("no vicmpc service heard: none is running, or check --connect/--config")
        return 0
    width = max(len("robot"), *map(len, robots)) + 2
    print(f"{'robot':<{width}}{'service':<11}{'alive':<7}summary")
    for name, robot_report in robots.items():
        for service, up, summary in rows(robot_report):
            print(f"{name:<{width}}{service:<11}{up:<7}{summary}")
    return 0
