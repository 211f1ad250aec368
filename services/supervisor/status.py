"""``vicmpc status``: the services alive on one robot and their newest status samples."""

from __future__ import annotations

import argparse
import json

from vicmpc.common import protocol as P

from ..transport import wait_for_peers
from .fleet import collect, report, rows
from .link import Link


def alive_services(link: Link) -> set[str]:
    """The services whose liveliness tokens answer for ``link.robot``."""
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
